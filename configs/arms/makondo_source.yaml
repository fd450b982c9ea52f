# Makondo & Rosman 2019 two-link source: L = (0.5, 0.5), joint 1 in [-pi/2, 0], joint 2 in [0.4, 2.9].
name: makondo_source
links: [0.5, 0.5]
joint_limits:
  - [-pi/2, 0]
  - [0.4, 2.9]
joint_names: [joint0, joint1]
base_frame: base
