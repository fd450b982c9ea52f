# Thesis Table 4.1 three-link target arm: L = (0.5, 0.25, 0.5).
name: three_link_target
links: [0.5, 0.25, 0.5]
joint_limits:
  - [-pi/2, pi/2]
  - [0, pi/2]
  - [-pi/2, pi/2]
joint_names: [joint0, joint1, joint2]
base_frame: base
home: [0.0, pi/4, 0.0]
