# Thesis Table 4.1 three-link source arm: L = (0.4, 0.3, 0.3).
name: three_link_source
links: [0.4, 0.3, 0.3]
joint_limits:
  - [-pi/2, pi/2]
  - [0, pi/2]
  - [-pi/2, pi/2]
joint_names: [joint0, joint1, joint2]
base_frame: base
home: [0.0, pi/4, 0.0]
