# Thesis 4.2.2 (Fig. 4.7) / Makondo & Rosman 2019: a source pre-trained on 5000 samples hands
# its database, mapped by LPA, to the three-link target after 900 target samples.
name: three_link_transfer
description: Thesis 4.2.2 / Makondo & Rosman 2019 - LPA transfer on the three-link pair
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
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
  wnn_scratch: {model: wnn}
  nswnn_scratch: {model: nswnn}
  wnn_lpa: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  nswnn_lpa: {model: nswnn, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  wnn_pa: {model: wnn, transfer: {method: pa, at: 900}, label: "wnn, global PA"}
  nswnn_lpa_horizon: {model: nswnn, params: {age: horizon, horizon: 1000, apply_to: transferred},
                      transfer: {method: lpa, params: {clustering: joint}, at: 900},
                      label: "nswnn, transferred points age out (weight 0 after 500 own samples: H = 1000, l = 0.5), LPA"}
  wnn_lpa_oracle: {model: wnn, transfer: {method: lpa, params: {clustering: joint}, at: 900, oracle_threshold_m: 0.005},
                   label: "wnn, LPA + oracle filter (< 5 mm)"}
