# The transfer with the more accurate model (issues "Robust transfer" and "Exploration"): the
# three_link_transfer_motor pair, schedule and babbling (source pre-trained on 5000 samples, LPA
# at 900 target samples, half of the target's movements motor babbling), with llm's local
# quadratic fits (degree 2; docs/results.md, "A local quadratic fit"). Every transfer condition
# is compared per seed with the same model from scratch. Does the transfer still pay when the
# robot's own 900 samples already reach 0.96? (docs/results.md section 7) And the answers agreed by
# both models (trust: {fallback: agree}), at 900 and early, at 300 and 200 own samples, and with the
# own answer also taken outright within 5 mm (agree_own_m: 0.005) at 900 and 300 (section 8).
name: three_link_transfer_quad
description: LPA transfer on the three-link pair with local quadratic fits and half motor babbling
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
source: {samples: 5000, model: wnn}
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
conditions:
  llm_quad_scratch_motor: {model: llm, params: {degree: 2}, label: "llm (degree 2), half motor babbling",
                           babbling: {motor: 0.5}}
  llm_quad_lpa_motor: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                       label: "llm (degree 2), LPA, half motor babbling", babbling: {motor: 0.5},
                       transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  llm_quad_lpa_trust_motor_fallback: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                      label: "llm (degree 2), LPA checked + own fallback, half motor babbling",
                                      babbling: {motor: 0.5},
                                      transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}}}
  # fallback: agree: every goal answered by both models, the answer both agree reaches taken
  llm_quad_lpa_trust_motor_agree: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                   label: "llm (degree 2), LPA checked + agreed answers, half motor babbling",
                                   babbling: {motor: 0.5},
                                   transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: agree}}}
  # the transfer early, at 300 own samples (plain, with the votes of fallback: own, agreed) and
  # at 200 (agreed)
  llm_quad_lpa_motor_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                           label: "llm (degree 2), LPA at 300, half motor babbling", babbling: {motor: 0.5},
                           transfer: {method: lpa, params: {clustering: joint}, at: 300}}
  llm_quad_lpa_trust_motor_fallback_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                          label: "llm (degree 2), LPA at 300 checked + own fallback, half motor babbling",
                                          babbling: {motor: 0.5},
                                          transfer: {method: lpa, params: {clustering: joint}, at: 300, trust: {fallback: own}}}
  llm_quad_lpa_trust_motor_agree_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                       label: "llm (degree 2), LPA at 300 checked + agreed answers, half motor babbling",
                                       babbling: {motor: 0.5},
                                       transfer: {method: lpa, params: {clustering: joint}, at: 300, trust: {fallback: agree}}}
  llm_quad_lpa_trust_motor_agree_200: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                       label: "llm (degree 2), LPA at 200 checked + agreed answers, half motor babbling",
                                       babbling: {motor: 0.5},
                                       transfer: {method: lpa, params: {clustering: joint}, at: 200, trust: {fallback: agree}}}
  # agreement, but the own-only answer taken outright where the own model predicts it within 5 mm
  llm_quad_lpa_trust_motor_agree_own_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                           label: "llm (degree 2), LPA at 300 checked + agreed answers, own within 5 mm, half motor babbling",
                                           babbling: {motor: 0.5},
                                           transfer: {method: lpa, params: {clustering: joint}, at: 300,
                                                      trust: {fallback: agree, agree_own_m: 0.005}}}
  llm_quad_lpa_trust_motor_agree_own: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                       label: "llm (degree 2), LPA checked + agreed answers, own within 5 mm, half motor babbling",
                                       babbling: {motor: 0.5},
                                       transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                                  trust: {fallback: agree, agree_own_m: 0.005}}}
