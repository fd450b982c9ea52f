# Any number of links end to end (issue 13): the ten-link arm from scratch with the best model,
# and a transfer from a second ten-link arm with other link lengths (same joints and limits).
name: ten_link
description: Ten-link arm - llm from scratch, and LPA transfer from a ten-link source with other link lengths
target_arm: configs/arms/ten_link.yaml
source_arm: configs/arms/ten_link_source.yaml
samples: 5000
eval_every: 500
runs: 10
seed: 0
source: {samples: 5000, model: llm}
# Exploration noise per joint: sigma 0.05 (the thesis value) here, not the two-link configs' 0.2:
# ten joints' noise adds up at the hand (pure-code llm at 5000 samples, seeds 100-104: 0.61 with
# 0.2, 0.79 with 0.05; docs/results.md, Exploration). Uniform goals: interest goals did not pay on
# this arm, whose reachable set fills most of the goal box.
babbling: {T: 10, sigma: 0.05, sigma_delta_ratio: 1.0}
# LPA clusters in the joint (q, x) space as in three_link_transfer.yaml.
conditions:
  llm_scratch: {model: llm}
  llm_lpa: {model: llm, transfer: {method: lpa, params: {clustering: joint}, at: 900}}
# The same babbling as llm_scratch (seed for seed), but the answers to the evaluation take a
# damped step held back along the joint directions the local fit's neighbours barely span
# (llm's spread_damping, 0.03 m/rad, chosen on tuning seeds 100-104; docs/results.md,
# Exploration). Babbling with it measured worse, so only the answers use it.
  llm_scratch_spread: {model: llm, answer_params: {spread_damping: 0.03}, baseline: llm_scratch,
                       label: "llm, answers with spread damping"}
  # Goals at the frontier of the robot's own samples (babbling goals: frontier): of 8 candidate
  # goals drawn in the box, the one farthest from every own sample, up to 0.2 m (kin_learner.babbling;
  # chosen on tuning seeds 100-109, docs/results.md, Exploration); answers as llm_scratch_spread.
  llm_frontier_spread: {model: llm, babbling: {goals: frontier, frontier_candidates: 8, frontier_reach: 0.2},
                        answer_params: {spread_damping: 0.03}, baseline: llm_scratch_spread,
                        label: "llm, frontier goals, answers with spread damping"}
  # The transfer with the same exploration and answers as llm_frontier_spread: plain LPA, and
  # LPA checked by the target (support filter, batch consistency, probe, contradiction; the
  # answers keep the checks' retirements: TrustedModel.answering). Compared per seed with
  # llm_frontier_spread (docs/results.md, Exploration: the checked transfer on ten links).
  llm_lpa_frontier_spread: {model: llm, babbling: {goals: frontier, frontier_candidates: 8, frontier_reach: 0.2},
                            answer_params: {spread_damping: 0.03}, baseline: llm_frontier_spread,
                            label: "llm, LPA, frontier goals, answers with spread damping",
                            transfer: {method: lpa, params: {clustering: joint}, at: 900}}
  llm_lpa_trust_frontier_spread: {model: llm, babbling: {goals: frontier, frontier_candidates: 8, frontier_reach: 0.2},
                                  answer_params: {spread_damping: 0.03}, baseline: llm_frontier_spread,
                                  label: "llm, LPA checked (trust), frontier goals, answers with spread damping",
                                  transfer: {method: lpa, params: {clustering: joint}, at: 900, trust: {}}}
