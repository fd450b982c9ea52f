# Makondo & Rosman 2019, two-link pair (0.5/0.5 -> 0.7/0.4): when to transfer.
name: two_link_transfer
description: Makondo & Rosman 2019 - LPA transfer on the two-link pair at 60, 120, 180 and 240 samples
target_arm: configs/arms/makondo_target.yaml
source_arm: configs/arms/makondo_source.yaml
samples: 1000
eval_every: 20
runs: 10
seed: 0
source: {samples: 2000, model: wnn}
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
# LPA clusters in the joint (q, x) space here: on goal-babbling data it maps 72-82 % of the
# three-link points within 1 cm against 41-54 % for the paper's motor-space clustering
# (docs/results.md); the library default stays the paper's.
conditions:
  scratch: {model: wnn}
  lpa_at_60: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 60}}
  lpa_at_120: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 120}}
  lpa_at_180: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 180}}
  lpa_at_240: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 240}}
