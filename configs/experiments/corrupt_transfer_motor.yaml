# corrupt_transfer's checked conditions with half of the target's movements motor babbling
# (uniformly random postures; docs/results.md, "Exploration"): 30 and 50 % of the mapped points
# perturbed in task space (Gaussian, 5 cm), and 30 % in one region shifted by 3 cm. Each is
# compared per seed with llm from scratch with the same babbling (baseline). The clean transfer
# with this babbling is in three_link_transfer_motor.yaml.
name: corrupt_transfer_motor
description: Corrupted LPA transfer on the three-link pair, checked (trust), with half motor babbling
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
baseline: llm_scratch_motor
source: {samples: 5000, model: wnn}
# the source pre-trains with this babbling (as in corrupt_transfer); the conditions add motor
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
conditions:
  llm_scratch_motor: {model: llm, label: "llm, half motor babbling", babbling: {motor: 0.5}}
  llm_trust_30_motor: {model: llm, label: "llm, LPA checked, 30 % corrupted, half motor babbling", babbling: {motor: 0.5},
                       transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_motor: {model: llm, label: "llm, LPA checked, 50 % corrupted, half motor babbling", babbling: {motor: 0.5},
                       transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_motor: {model: llm, label: "llm, LPA checked, 30 % in one region shifted 3 cm, half motor babbling",
                           babbling: {motor: 0.5},
                           transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the same checks with the own-model fallback (trust: {fallback: own}; docs/results.md section 6)
  llm_trust_region_motor_fallback: {model: llm, label: "llm, LPA checked + own fallback, 30 % in one region shifted 3 cm, half motor babbling",
                                    babbling: {motor: 0.5},
                                    transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}, corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # both: the calibrated tolerance and the own-model fallback (docs/results.md sections 5 and 6)
  llm_trust_30_motor_cal_fallback: {model: llm, label: "llm, LPA checked (calibrated) + own fallback, 30 % corrupted, half motor babbling",
                                    babbling: {motor: 0.5},
                                    transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                               trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own},
                                               corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_trust_50_motor_cal_fallback: {model: llm, label: "llm, LPA checked (calibrated) + own fallback, 50 % corrupted, half motor babbling",
                                    babbling: {motor: 0.5},
                                    transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                               trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own},
                                               corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_trust_region_motor_cal_fallback: {model: llm, label: "llm, LPA checked (calibrated) + own fallback, 30 % in one region shifted 3 cm, half motor babbling",
                                        babbling: {motor: 0.5},
                                        transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                                   trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own},
                                                   corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
