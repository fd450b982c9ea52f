# Source for the ten-link transfer (configs/experiments/ten_link.yaml): the same joints and
# limits as ten_link.yaml, other link lengths (reach 0.82 m against 0.90 m).
name: ten_link_source
links: [0.1, 0.1, 0.09, 0.09, 0.08, 0.08, 0.08, 0.07, 0.07, 0.06]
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
