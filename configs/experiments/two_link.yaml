# Thesis 4.1 (Madula 2019, Fig. 4.2): two-link arm 0.7/0.5, learning from scratch,
# WNN vs NSWNN (K = 3), with the single nearest neighbour and the local-linear model beside them.
name: two_link
description: Thesis 4.1 - inverse models learnt by online goal babbling on the two-link arm
target_arm: configs/arms/two_link.yaml
samples: 1000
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
  nn: {model: nn}
  llm: {model: llm}
  # exploration (issue "Exploration"): llm with interest-driven goals, compared per seed with llm
  llm_interest: {model: llm, baseline: llm, label: "llm, interest goals", babbling: {goals: interest}}
  # motor babbling (issue "Exploration"): every movement T uniformly random postures, and half of
  # the movements so; on this arm random postures cover faster than goals (docs/results.md)
  llm_motor: {model: llm, baseline: llm, label: "llm, motor babbling", babbling: {motor: 1.0}}
  llm_motor_half: {model: llm, baseline: llm, label: "llm, half motor babbling", babbling: {motor: 0.5}}
  # llm's inverse from up to 3 start postures (the nearest task-space samples' q, tried until the
  # last local fit predicts a miss below 2 mm); compared per seed with llm_motor
  llm_motor_starts: {model: llm, params: {starts: 3}, baseline: llm_motor, label: "llm (3 starts), motor babbling", babbling: {motor: 1.0}}
  # llm's local fit quadratic in the joints (degree 2; docs/results.md, "A local quadratic fit"),
  # compared per seed with the same babbling
  llm_quad: {model: llm, params: {degree: 2}, baseline: llm, label: "llm, local quadratic fits"}
  llm_motor_quad: {model: llm, params: {degree: 2}, baseline: llm_motor, label: "llm, local quadratic fits, motor babbling",
                   babbling: {motor: 1.0}}
