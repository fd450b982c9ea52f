# The README's main job: a short three_link_transfer_quad.yaml with every node kind in play (two
# simulators, two learners, the transfer node, the evaluator) in about two minutes. The most
# accurate model (llm with local quadratic fits, degree 2, half of the movements motor babbling)
# from scratch, with plain LPA, with the LPA transfer checked by the target (transfer.trust) in
# the design that never hurt in docs/results.md section 8 (agreed answers, the own answer taken
# outright within 5 mm), and with the source's samples mapped by the displacement field instead
# of LPA (kin_transfer.displacement) and checked, with the regional probe (trust.probe_region:
# free on a clean transfer, and what catches a region the map got wrong); the transfers early, at 300 own samples, and
# compared per seed with the same model from scratch; beside them llm with linear fits from scratch.
name: quick
description: Short three-link transfer with local quadratic fits, plain LPA, checked LPA (agreed answers) and the displacement field checked with the regional probe, and llm with linear fits from scratch (README main job)
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 1500
eval_every: 100
runs: 2
seed: 0
baseline: llm_quad_scratch
source: {samples: 3000, model: wnn}
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
# LPA clusters in the joint (q, x) space here (docs/results.md); the library default stays the paper's.
conditions:
  llm_quad_scratch: {model: llm, params: {degree: 2}, label: "llm (degree 2: local quadratic fits)",
                     babbling: {motor: 0.5}}
  llm_quad_lpa: {model: llm, params: {degree: 2}, label: "llm (degree 2), LPA", babbling: {motor: 0.5},
                 transfer: {method: lpa, params: {clustering: joint}, at: 300}}
  llm_quad_lpa_checked: {model: llm, params: {degree: 2}, label: "llm (degree 2), LPA checked + agreed answers",
                         babbling: {motor: 0.5},
                         transfer: {method: lpa, params: {clustering: joint}, at: 300,
                                    trust: {fallback: agree, agree_own_m: 0.005}}}
  llm_quad_field_checked: {model: llm, params: {degree: 2}, label: "llm (degree 2), displacement field checked + regional probe",
                           babbling: {motor: 0.5},
                           # restarts 0: exact positions need none (the default of 2 is for noisy ones)
                           transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on}}}
  llm_scratch: {model: llm, label: "llm (linear fits)", babbling: {motor: 0.5}}
