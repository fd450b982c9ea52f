# Thesis 4.2.2 (Fig. 4.7) / Makondo & Rosman 2019: a source pre-trained on 5000 samples hands
# its database, mapped by LPA, to the three-link target after 900 target samples. Every model
# from scratch, with plain LPA, and with the transfer checked by the target (transfer.trust);
# each transfer condition is compared per seed with its model's scratch run (baseline).
name: three_link_transfer
description: Thesis 4.2.2 / Makondo & Rosman 2019 - LPA transfer on the three-link pair, plain and checked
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
  llm_scratch: {model: llm}
  wnn_lpa: {model: wnn, baseline: wnn_scratch, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  nswnn_lpa: {model: nswnn, baseline: nswnn_scratch, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  llm_lpa: {model: llm, baseline: llm_scratch, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  # the transfer checked by the target: the LPA support filter, then the batch consistency,
  # own-sample probe and contradiction checks of kin_learner.trust (its defaults)
  wnn_lpa_trust: {model: wnn, baseline: wnn_scratch, label: "wnn, LPA checked (trust)",
                  transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}}}
  llm_lpa_trust: {model: llm, baseline: llm_scratch, label: "llm, LPA checked (trust)",
                  transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}}}
  # the checks with own evidence counted from 0.2 rad (trust.radius; default 0.1; docs/results.md section 6)
  llm_lpa_trust_r02: {model: llm, baseline: llm_scratch, label: "llm, LPA checked (radius 0.2)",
                      transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {radius: 0.2}}}
  # own evidence from 0.3 rad with a tolerance calibrated on own samples (trust.tolerance_growth: own)
  llm_lpa_trust_cal: {model: llm, baseline: llm_scratch, label: "llm, LPA checked (calibrated tolerance)",
                      transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75}}}
  # the default checks with llm's trimmed local fit: a fit drops the transferred neighbour it
  # misses by more than 1 mm (llm params trim: transferred; docs/results.md section 6)
  llm_lpa_trust_trim: {model: llm, baseline: llm_scratch, params: {trim: transferred}, label: "llm (trimmed fit), LPA checked",
                       transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}}}
  # the default checks with the own-model fallback (kin_learner.trust, fallback: own)
  llm_lpa_trust_fallback: {model: llm, baseline: llm_scratch, label: "llm, LPA checked + own fallback",
                           transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}}}
  # both: the calibrated tolerance and the own-model fallback (docs/results.md section 6)
  llm_lpa_trust_cal_fallback: {model: llm, baseline: llm_scratch, label: "llm, LPA checked (calibrated) + own fallback",
                               transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                          trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own}}}
  # ablation: the support filter alone, the learner's checks off
  llm_lpa_support: {model: llm, baseline: llm_scratch, label: "llm, LPA support filter only",
                    transfer: {method: lpa, params: {clustering: joint}, at: 900,
                               trust: {consistency: "off", probe: "off", contradiction: "off"}}}
  # the bar: Makondo & Rosman's oracle filter (true error < 5 mm; simulation only)
  llm_lpa_oracle: {model: llm, baseline: llm_scratch, label: "llm, LPA + oracle filter (< 5 mm)",
                   transfer: {method: lpa, params: {clustering: joint}, at: 900, oracle_threshold_m: 0.005}}
  # exploration and transfer together: the target's goals from the interest model
  # (kin_learner.interest: competence progress over 6 x 6 task-space regions, 20 % uniform);
  # the source pre-trains as above. Compared per seed with llm from scratch with the same goals.
  llm_scratch_interest: {model: llm, baseline: llm_scratch, label: "llm, interest goals",
                         babbling: {goals: interest}}
  llm_lpa_trust_interest: {model: llm, baseline: llm_scratch_interest, label: "llm, LPA checked, interest goals",
                           babbling: {goals: interest}, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}}}
