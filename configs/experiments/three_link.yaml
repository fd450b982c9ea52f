# Thesis 4.2.1 (Fig. 4.5): three-link target arm 0.5/0.25/0.5, 2000 samples, WNN vs NSWNN.
name: three_link
description: Thesis 4.2.1 - WNN vs NSWNN on the redundant three-link arm
target_arm: configs/arms/three_link_target.yaml
samples: 2000
eval_every: 100
runs: 10
seed: 0
baseline: wnn  # paired differences (per seed) of every other condition to WNN
# Exploration noise: the thesis sigma = 0.05 with a 0.1 walk leaves most of the workspace
# unvisited within these budgets (docs/results.md); 0.2 with a walk step of 1.0 covers it.
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0}
conditions:
  wnn: {model: wnn, params: {k: 3}}
  # the thesis kernel as printed (age: thesis, the default): w = 1 / (d K(t)), integer ages
  nswnn: {model: nswnn, params: {k: 3, c: 0.5, l: 0.5}}
  # the earlier reading, age normalised by rank: a window that drops the older half of the
  # data with l = 0.5; with l = 2 every point keeps some weight (the oldest exp(-1.5) = 0.22)
  nswnn_rank: {model: nswnn, params: {k: 3, age: rank, c: 0.5, l: 0.5}}
  nswnn_rank_l2: {model: nswnn, params: {k: 3, age: rank, c: 0.5, l: 2.0}}
  # exploration (issue "Exploration"): the accurate model, with uniform and interest-driven goals
  # and, with interest goals, the smaller noise that suits the redundant arm (docs/results.md,
  # "Exploration"); compared per seed with llm
  llm: {model: llm}
  llm_interest: {model: llm, baseline: llm, label: "llm, interest goals", babbling: {goals: interest}}
  llm_interest_sigma01: {model: llm, baseline: llm, label: "llm, interest goals, sigma 0.1",
                         babbling: {goals: interest, sigma: 0.1}}
  # half of the movements motor babbling (random postures; chosen on tuning seeds, docs/results.md)
  llm_motor_half: {model: llm, baseline: llm, label: "llm, half motor babbling", babbling: {motor: 0.5}}
  # llm's local fit quadratic in the joints (degree 2; docs/results.md, "A local quadratic fit"):
  # with goal babbling, and with half motor babbling; compared per seed with the same babbling
  llm_quad: {model: llm, params: {degree: 2}, baseline: llm, label: "llm, local quadratic fits"}
  llm_motor_half_quad: {model: llm, params: {degree: 2}, baseline: llm_motor_half,
                        label: "llm, local quadratic fits, half motor babbling", babbling: {motor: 0.5}}
