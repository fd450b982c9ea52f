# The transfer mapped by a displacement field (issue "Robust transfer"; docs/results.md section 8,
# "A transfer mapped by a displacement field"): three_link_transfer_quad's pair, source, babbling
# and model (llm with local quadratic fits, half of the target's movements motor babbling), but
# the source's samples mapped by kin_transfer.displacement (the command kept, the position moved
# by a Gaussian-process field of x_t - x_s over q fitted on the same correspondence pairs) instead
# of LPA, early: at 300 own samples. Plain, with the target's checks (trust), with the checks and
# agreed answers (fallback: agree), and with the own answer also taken outright within 5 mm
# (agree_own_m: 0.005); and linear fits with the checks. Every condition is compared per seed
# with the same model from scratch (its baseline); the LPA transfers of the same seeds are in
# three_link_transfer_quad.
# The field's kernel is fitted without restarts (params: {restarts: 0}): these runs measure
# noise-free positions, where the first fit was right on every tuning seed; the default of two
# restarts is for noisy measurements (kin_transfer.displacement).
name: three_link_transfer_field
description: Displacement-field transfer at 300 on the three-link pair, llm with quadratic and linear fits, half motor babbling
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
source: {samples: 5000, model: wnn}
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0, motor: 0.5}
conditions:
  llm_quad_scratch_motor: {model: llm, params: {degree: 2}, label: "llm (degree 2), half motor babbling"}
  llm_quad_field_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor, label: "llm (degree 2), field transfer at 300",
                       transfer: {method: displacement, params: {restarts: 0}, at: 300}}
  llm_quad_field_trust_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor, label: "llm (degree 2), field transfer at 300, checked",
                             transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {}}}
  llm_quad_field_agree_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor, label: "llm (degree 2), field transfer at 300, checked + agreed answers",
                             transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree}}}
  llm_quad_field_agree_own_300: {model: llm, params: {degree: 2}, baseline: llm_quad_scratch_motor,
                                 label: "llm (degree 2), field transfer at 300, checked + agreed answers, own within 5 mm",
                                 transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree, agree_own_m: 0.005}}}
  llm_scratch_motor: {model: llm, label: "llm (linear), half motor babbling"}
  llm_field_trust_300: {model: llm, label: "llm (linear), field transfer at 300, checked", baseline: llm_scratch_motor,
                        transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {}}}
