# The transfer with the more accurate model (issues "Robust transfer" and "Exploration"): the
# three_link_transfer_motor pair, schedule and babbling (source pre-trained on 5000 samples, LPA
# at 900 target samples, half of the target's movements motor babbling), with llm's local
# quadratic fits (degree 2; docs/results.md, "A local quadratic fit"). Every transfer condition
# is compared per seed with the same model from scratch. Does the transfer still pay when the
# robot's own 900 samples already reach 0.96? (docs/results.md section 7)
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
