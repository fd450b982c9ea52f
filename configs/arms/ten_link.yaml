# A 10-link arm to show that any number of links works (test case, not from a paper).
name: ten_link
links: [0.12, 0.11, 0.1, 0.1, 0.09, 0.09, 0.08, 0.08, 0.07, 0.06]
joint_limits:
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
  - [-pi/2, pi/2]
base_frame: base
link_radius: 0.01
