# A replication of the robust transfer's design on fresh seeds (issue "Robust transfer";
# docs/results.md section 8, "The design on fresh seeds"). The design, trust {probe_region: on,
# consistency_refine: on, fallback: agree, agree_where: contaminated}, was chosen among many on
# corrupt_transfer_field's seeds 0-9 through the graph and on tuning seeds 100-107 in pure code.
# Here it runs once, unchanged, on seeds 10-19, which no choice of the design has seen: the same
# pair, source, babbling, model, schedule and corruptions as corrupt_transfer_field, with the
# same model from scratch as the baseline of every condition.
name: corrupt_transfer_field_holdout
description: The robust transfer's design on fresh seeds 10-19 (clean, 30 % and 50 % corrupted, region), against llm from scratch
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 10
baseline: llm_quad_scratch_motor
source: {samples: 5000, model: wnn}
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0, motor: 0.5}
conditions:
  llm_quad_scratch_motor: {model: llm, params: {degree: 2}, label: "llm (degree 2), half motor babbling"}
  llm_quad_field_vote_contam_refine_clean: {model: llm, params: {degree: 2},
                                           label: "llm (degree 2), field transfer at 300, checked (refined) + regional probe + agreement where contaminated, clean",
                                           transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                                      trust: {probe_region: on, consistency_refine: on, fallback: agree, agree_where: contaminated}}}
  llm_quad_field_vote_contam_refine_30: {model: llm, params: {degree: 2},
                                        label: "llm (degree 2), field transfer at 300, checked (refined) + regional probe + agreement where contaminated, 30 % corrupted",
                                        transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                                   trust: {probe_region: on, consistency_refine: on, fallback: agree, agree_where: contaminated},
                                                   corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_contam_refine_50: {model: llm, params: {degree: 2},
                                        label: "llm (degree 2), field transfer at 300, checked (refined) + regional probe + agreement where contaminated, 50 % corrupted",
                                        transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                                   trust: {probe_region: on, consistency_refine: on, fallback: agree, agree_where: contaminated},
                                                   corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_contam_refine_region: {model: llm, params: {degree: 2},
                                            label: "llm (degree 2), field transfer at 300, checked (refined) + regional probe + agreement where contaminated, 30 % in one region shifted 3 cm",
                                            transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                                       trust: {probe_region: on, consistency_refine: on, fallback: agree, agree_where: contaminated},
                                                       corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
