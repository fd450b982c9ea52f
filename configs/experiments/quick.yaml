# The README's main job: a short three_link_transfer.yaml with every node kind in play (two
# simulators, two learners, the transfer node, the evaluator) in about two minutes: llm from
# scratch, with plain LPA, and with the transfer checked by the target (transfer.trust), the
# transfer conditions compared per seed with scratch; and beside them llm with local quadratic
# fits (degree 2), the most accurate model from scratch, which these transfers do not improve
# (docs/results.md section 8).
name: quick
description: Short three-link LPA transfer, plain and checked, and llm with local quadratic fits from scratch (README main job)
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 1500
eval_every: 100
runs: 2
seed: 0
baseline: llm_scratch
source: {samples: 3000, model: wnn}
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
# LPA clusters in the joint (q, x) space here (docs/results.md); the library default stays the paper's.
conditions:
  llm_scratch: {model: llm}
  llm_lpa: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 600}}
  llm_lpa_trust: {model: llm, label: "llm, LPA checked (trust)",
                  transfer: {method: lpa, params: {clustering: joint}, at: 600, trust: {}}}
  llm_quad_scratch: {model: llm, params: {degree: 2}, label: "llm (degree 2: local quadratic fits)"}
