# Makondo & Rosman 2019 two-link target: L = (0.7, 0.4), same joint limits as the source.
name: makondo_target
links: [0.7, 0.4]
joint_limits:
  - [-pi/2, 0]
  - [0.4, 2.9]
joint_names: [joint0, joint1]
base_frame: base
