# The thesis's central question: does age weighting (NSWNN) protect a learner against corrupt
# transferred points? Three-link pair, 0/10/30/50 % of the mapped points perturbed in task space.
name: corrupt_transfer
description: Corrupted LPA transfer on the three-link pair, WNN vs NSWNN
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 3000
eval_every: 100
runs: 10
seed: 0
source: {samples: 5000, model: wnn}
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
# LPA clusters in the joint (q, x) space here: on goal-babbling data it maps 72-82 % of the
# three-link points within 1 cm against 41-54 % for the paper's motor-space clustering
# (docs/results.md); the library default stays the paper's.
conditions:
  wnn_0: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  nswnn_0: {model: nswnn, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  wnn_10: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.1, kind: gaussian_x, size: 0.05}}}
  nswnn_10: {model: nswnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.1, kind: gaussian_x, size: 0.05}}}
  wnn_30: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  nswnn_30: {model: nswnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  wnn_50: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  nswnn_50: {model: nswnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  # nswnnh: only the transferred points age (a = own samples since the transfer / H, weight 0 at
  # a = l = 0.5, i.e. 500 own samples after the transfer); the robot's own points keep weight 1
  nswnnh_0: {model: nswnn, params: {age: horizon, horizon: 1000, apply_to: transferred}, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  nswnnh_30: {model: nswnn, params: {age: horizon, horizon: 1000, apply_to: transferred}, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  nswnnh_50: {model: nswnn, params: {age: horizon, horizon: 1000, apply_to: transferred}, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
