# The README's main job: a short three_link_transfer.yaml with every node kind in play
# (two simulators, two learners, the transfer node, the evaluator) in a few minutes.
name: quick
description: Short three-link LPA transfer (README main job)
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 1500
eval_every: 100
runs: 2
seed: 0
source: {samples: 3000, model: wnn}
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
# LPA clusters in the joint (q, x) space here: on goal-babbling data it maps 72-82 % of the
# three-link points within 1 cm against 41-54 % for the paper's motor-space clustering
# (docs/results.md); the library default stays the paper's.
conditions:
  wnn_scratch: {model: wnn}
  nswnn_scratch: {model: nswnn}
  wnn_lpa: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 600}}
  nswnn_lpa: {model: nswnn, transfer: {method: lpa, params: {clustering: joint}, at: 600}}
