# The thesis's central question, and this project's answer: does the learner survive corrupt
# transferred points? Three-link pair, LPA at 900 samples, 10/30/50 % of the mapped points
# perturbed in task space (Gaussian, 5 cm), and a systematic error that looks like a wrong
# local map (30 % of the points, one region, shifted by 3 cm). Plain LPA against the transfer
# checked by the target (transfer.trust), each compared per seed with scratch (baseline).
# The clean (0 %) conditions are in three_link_transfer.yaml.
name: corrupt_transfer
description: Corrupted LPA transfer on the three-link pair - plain, checked (trust), NSWNN
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
baseline: llm_scratch
source: {samples: 5000, model: wnn}
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
conditions:
  llm_scratch: {model: llm}
  wnn_scratch: {model: wnn}
  llm_lpa_10: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.1, kind: gaussian_x, size: 0.05}}}
  llm_trust_10: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.1, kind: gaussian_x, size: 0.05}}}
  llm_lpa_30: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_30: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_lpa_50: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_50: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_lpa_region: {model: llm, label: "llm, LPA, 30 % in one region shifted 3 cm",
                   transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  llm_trust_region: {model: llm, label: "llm, LPA checked, 30 % in one region shifted 3 cm",
                     transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the same checks with own evidence counted from 0.2 rad (trust.radius; default 0.1): tuning
  # seeds 100-107 took the region error from -0.040 to 0.000 at 3000 samples (docs/results.md section 6)
  llm_trust_10_r02: {model: llm, label: "llm, LPA checked (radius 0.2), 10 %", transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {radius: 0.2}, corruption: {fraction: 0.1, kind: gaussian_x, size: 0.05}}}
  llm_trust_30_r02: {model: llm, label: "llm, LPA checked (radius 0.2), 30 %", transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {radius: 0.2}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_r02: {model: llm, label: "llm, LPA checked (radius 0.2), 50 %", transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {radius: 0.2}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_r02: {model: llm, label: "llm, LPA checked (radius 0.2), 30 % in one region shifted 3 cm",
                         transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {radius: 0.2}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # own evidence counted from 0.3 rad with a tolerance that grows with its distance, calibrated
  # on the robot's own samples (trust.tolerance_growth: own; docs/results.md section 6)
  llm_trust_30_cal: {model: llm, label: "llm, LPA checked (calibrated tolerance), 30 %", transfer: {method: lpa, params: {clustering: joint}, at: 900,
                     trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_cal: {model: llm, label: "llm, LPA checked (calibrated tolerance), 50 %", transfer: {method: lpa, params: {clustering: joint}, at: 900,
                     trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_cal: {model: llm, label: "llm, LPA checked (calibrated tolerance), 30 % in one region shifted 3 cm",
                         transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                    trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the default checks with the target's goals from the interest model (kin_learner.interest,
  # as in three_link_transfer.yaml), compared per seed with llm from scratch with the same goals
  llm_scratch_interest: {model: llm, label: "llm, interest goals", babbling: {goals: interest}}
  llm_trust_30_interest: {model: llm, baseline: llm_scratch_interest, label: "llm, LPA checked, interest goals, 30 %", babbling: {goals: interest},
                          transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_interest: {model: llm, baseline: llm_scratch_interest, label: "llm, LPA checked, interest goals, 50 %", babbling: {goals: interest},
                          transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_interest: {model: llm, baseline: llm_scratch_interest, label: "llm, LPA checked, interest goals, 30 % in one region shifted 3 cm",
                              babbling: {goals: interest}, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the default checks with llm's trimmed local fit (params: {trim: transferred}): a fit drops the
  # transferred neighbour it misses by more than 1 mm (docs/results.md section 6)
  llm_trust_30_trim: {model: llm, params: {trim: transferred}, label: "llm (trimmed fit), LPA checked, 30 %",
                      transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_trim: {model: llm, params: {trim: transferred}, label: "llm (trimmed fit), LPA checked, 50 %",
                      transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_trim: {model: llm, params: {trim: transferred}, label: "llm (trimmed fit), LPA checked, 30 % in one region shifted 3 cm",
                          transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the default checks with the own-model fallback: a goal is answered from the robot's own
  # samples alone where they have been predicting its own samples near the goal better than all
  # live samples (kin_learner.trust, fallback: own; docs/results.md section 6)
  llm_trust_30_fallback: {model: llm, label: "llm, LPA checked + own fallback, 30 %",
                          transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_fallback: {model: llm, label: "llm, LPA checked + own fallback, 50 %",
                          transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_fallback: {model: llm, label: "llm, LPA checked + own fallback, 30 % in one region shifted 3 cm",
                              transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # both: the calibrated tolerance (which retires a wrong region sooner) and the own-model
  # fallback (which answers from own samples where they predict better); docs/results.md section 6
  llm_trust_30_cal_fallback: {model: llm, label: "llm, LPA checked (calibrated) + own fallback, 30 %", transfer: {method: lpa, params: {clustering: joint}, at: 900,
                              trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_cal_fallback: {model: llm, label: "llm, LPA checked (calibrated) + own fallback, 50 %", transfer: {method: lpa, params: {clustering: joint}, at: 900,
                              trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_cal_fallback: {model: llm, label: "llm, LPA checked (calibrated) + own fallback, 30 % in one region shifted 3 cm",
                                  transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                             trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the thesis's mechanism against the same 30 % (its kernel as printed), and WNN with and without the checks
  nswnn_lpa_30: {model: nswnn, baseline: wnn_scratch, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  wnn_lpa_30: {model: wnn, baseline: wnn_scratch, transfer: {method: lpa, params: {clustering: joint}, at: 900, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  wnn_trust_30: {model: wnn, baseline: wnn_scratch, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
