# The corrupted transfer with the more accurate model (issue "Robust transfer"): the
# three_link_transfer_quad pair, schedule and babbling (source pre-trained on 5000 samples, LPA at
# 900 target samples, half of the target's movements motor babbling, llm with local quadratic
# fits) with corrupt_transfer_motor's corruptions: 30 and 50 % of the mapped points perturbed in
# task space (Gaussian, 5 cm), and 30 % in one region shifted by 3 cm. The checked transfer with
# the own-model fallback is three_link_transfer_quad's design, unchanged; plain LPA with 30 %
# shows what the checks protect from; the same checks with agreed answers (fallback: agree), and
# with the own answer also taken outright within 5 mm (agree_own_m: 0.005). Every condition is compared per seed with the same model
# from scratch (baseline). docs/results.md section 8.
name: corrupt_transfer_quad
description: Corrupted LPA transfer on the three-link pair with local quadratic fits, checked + own fallback, half motor babbling
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
baseline: llm_quad_scratch_motor
source: {samples: 5000, model: wnn}
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
conditions:
  llm_quad_scratch_motor: {model: llm, params: {degree: 2}, label: "llm (degree 2), half motor babbling",
                           babbling: {motor: 0.5}}
  llm_quad_lpa_30_motor: {model: llm, params: {degree: 2}, label: "llm (degree 2), plain LPA, 30 % corrupted, half motor babbling",
                          babbling: {motor: 0.5},
                          transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                     corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_30_motor_fallback: {model: llm, params: {degree: 2},
                                     label: "llm (degree 2), LPA checked + own fallback, 30 % corrupted, half motor babbling",
                                     babbling: {motor: 0.5},
                                     transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own},
                                                corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_50_motor_fallback: {model: llm, params: {degree: 2},
                                     label: "llm (degree 2), LPA checked + own fallback, 50 % corrupted, half motor babbling",
                                     babbling: {motor: 0.5},
                                     transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own},
                                                corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_region_motor_fallback: {model: llm, params: {degree: 2},
                                         label: "llm (degree 2), LPA checked + own fallback, 30 % in one region shifted 3 cm, half motor babbling",
                                         babbling: {motor: 0.5},
                                         transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own},
                                                    corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  llm_quad_trust_30_motor_agree: {model: llm, params: {degree: 2},
                                   label: "llm (degree 2), LPA checked + agreed answers, 30 % corrupted, half motor babbling",
                                   babbling: {motor: 0.5},
                                   transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: agree},
                                              corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_50_motor_agree: {model: llm, params: {degree: 2},
                                   label: "llm (degree 2), LPA checked + agreed answers, 50 % corrupted, half motor babbling",
                                   babbling: {motor: 0.5},
                                   transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: agree},
                                              corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_region_motor_agree: {model: llm, params: {degree: 2},
                                   label: "llm (degree 2), LPA checked + agreed answers, 30 % in one region shifted 3 cm, half motor babbling",
                                   babbling: {motor: 0.5},
                                   transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: agree},
                                              corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # agreement, but the own-only answer taken outright where the own model predicts it within 5 mm
  llm_quad_trust_30_motor_agree_own: {model: llm, params: {degree: 2},
                                       label: "llm (degree 2), LPA checked + agreed answers, own within 5 mm, 30 % corrupted, half motor babbling",
                                       babbling: {motor: 0.5},
                                       transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                                  trust: {fallback: agree, agree_own_m: 0.005},
                                                  corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_50_motor_agree_own: {model: llm, params: {degree: 2},
                                       label: "llm (degree 2), LPA checked + agreed answers, own within 5 mm, 50 % corrupted, half motor babbling",
                                       babbling: {motor: 0.5},
                                       transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                                  trust: {fallback: agree, agree_own_m: 0.005},
                                                  corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_trust_region_motor_agree_own: {model: llm, params: {degree: 2},
                                       label: "llm (degree 2), LPA checked + agreed answers, own within 5 mm, 30 % in one region shifted 3 cm, half motor babbling",
                                       babbling: {motor: 0.5},
                                       transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                                  trust: {fallback: agree, agree_own_m: 0.005},
                                                  corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
