# Transfer and exploration together (issues "Robust transfer" and "Exploration"): the
# three_link_transfer pair and schedule (source pre-trained on 5000 samples, LPA at 900 target
# samples), with half of the target's movements motor babbling (uniformly random postures), the
# share that paid on this arm from scratch (docs/results.md, "Exploration"). Every transfer
# condition is compared per seed with llm from scratch with the same babbling.
name: three_link_transfer_motor
description: LPA transfer on the three-link pair with half motor babbling, plain and checked
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
source: {samples: 5000, model: wnn}
# the source pre-trains with this babbling (as in three_link_transfer); the conditions add motor
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
conditions:
  llm_scratch_motor: {model: llm, label: "llm, half motor babbling", babbling: {motor: 0.5}}
  llm_lpa_motor: {model: llm, baseline: llm_scratch_motor, label: "llm, LPA, half motor babbling",
                  babbling: {motor: 0.5}, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  llm_lpa_trust_motor: {model: llm, baseline: llm_scratch_motor, label: "llm, LPA checked, half motor babbling",
                        babbling: {motor: 0.5}, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}}}
  # the same checks with the own-model fallback (trust: {fallback: own}; docs/results.md section 6)
  llm_lpa_trust_motor_fallback: {model: llm, baseline: llm_scratch_motor, label: "llm, LPA checked + own fallback, half motor babbling",
                                 babbling: {motor: 0.5}, transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {fallback: own}}}
  # both: the calibrated tolerance and the own-model fallback (docs/results.md sections 5 and 6)
  llm_lpa_trust_motor_cal_fallback: {model: llm, baseline: llm_scratch_motor, label: "llm, LPA checked (calibrated) + own fallback, half motor babbling",
                                     babbling: {motor: 0.5},
                                     transfer: {method: lpa, params: {clustering: joint}, at: 900,
                                                trust: {radius: 0.3, tolerance_growth: own, growth_quantile: 0.75, fallback: own}}}
