# Thesis 4.1 two-link arm (Madula 2019): L = (0.7, 0.5), both joints in [-pi/2, pi/2].
name: two_link
links: [0.7, 0.5]
joint_limits:
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
joint_names: [joint0, joint1]
base_frame: base
home: [0.0, pi/4]
