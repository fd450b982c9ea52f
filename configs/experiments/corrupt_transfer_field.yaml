# The corrupted transfer mapped by a displacement field (issue "Robust transfer"; docs/results.md
# section 8, "A transfer mapped by a displacement field"): three_link_transfer_field's pair,
# source, babbling, model and schedule (kin_transfer.displacement at 300 own samples, llm with
# local quadratic fits, half of the target's movements motor babbling) with corrupt_transfer_quad's
# corruptions: 30 and 50 % of the mapped points perturbed in task space (Gaussian, 5 cm), and 30 %
# in one region shifted by 3 cm. Plain with 30 % shows what the checks protect from; then the
# checks with agreed answers (fallback: agree), and with the own answer also taken outright
# within 5 mm (agree_own_m: 0.005), the checks alone and agreement alone with 30 %, and the
# checks alone with the region; later the checks with the regional probe (trust.probe_region),
# alone and with agreed answers, in each case and with a clean transfer. Every
# condition is compared per seed with the same model from scratch (baseline).
# The field's kernel is fitted without restarts (params: {restarts: 0}): these runs measure
# noise-free positions, where the first fit was right on every tuning seed; the default of two
# restarts is for noisy measurements (kin_transfer.displacement).
name: corrupt_transfer_field
description: Corrupted displacement-field transfer at 300 on the three-link pair, llm with quadratic fits, half motor babbling
target_arm: configs/arms/three_link_target.yaml
source_arm: configs/arms/three_link_source.yaml
samples: 5000
eval_every: 100
runs: 10
seed: 0
baseline: llm_quad_scratch_motor
source: {samples: 5000, model: wnn}
babbling: {T: 10, sigma: 0.2, sigma_delta_ratio: 1.0, motor: 0.5}
conditions:
  llm_quad_scratch_motor: {model: llm, params: {degree: 2}, label: "llm (degree 2), half motor babbling"}
  llm_quad_field_30: {model: llm, params: {degree: 2}, label: "llm (degree 2), field transfer at 300, 30 % corrupted",
                      transfer: {method: displacement, params: {restarts: 0}, at: 300, corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_agree_own_30: {model: llm, params: {degree: 2},
                                label: "llm (degree 2), field transfer at 300, checked + agreed answers, own within 5 mm, 30 % corrupted",
                                transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree, agree_own_m: 0.005},
                                           corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_agree_region: {model: llm, params: {degree: 2},
                                label: "llm (degree 2), field transfer at 300, checked + agreed answers, 30 % in one region shifted 3 cm",
                                transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree},
                                           corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  llm_quad_field_agree_own_region: {model: llm, params: {degree: 2},
                                    label: "llm (degree 2), field transfer at 300, checked + agreed answers, own within 5 mm, 30 % in one region shifted 3 cm",
                                    transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree, agree_own_m: 0.005},
                                               corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # added after the first five (kin run --resume): the checks alone, and agreement alone, with 30 %;
  # agreement + own with 50 %
  llm_quad_field_trust_30: {model: llm, params: {degree: 2}, label: "llm (degree 2), field transfer at 300, checked, 30 % corrupted",
                            transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {},
                                       corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_agree_30: {model: llm, params: {degree: 2},
                            label: "llm (degree 2), field transfer at 300, checked + agreed answers, 30 % corrupted",
                            transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree},
                                       corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_agree_own_50: {model: llm, params: {degree: 2},
                                label: "llm (degree 2), field transfer at 300, checked + agreed answers, own within 5 mm, 50 % corrupted",
                                transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {fallback: agree, agree_own_m: 0.005},
                                           corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  # added last (kin run --resume): the checks alone with the region error
  llm_quad_field_trust_region: {model: llm, params: {degree: 2},
                                label: "llm (degree 2), field transfer at 300, checked, 30 % in one region shifted 3 cm",
                                transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {},
                                           corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # added later (kin run --resume): the checks with the regional probe (trust.probe_region),
  # alone and with agreed answers, in each corrupted case
  llm_quad_field_vote_30: {model: llm, params: {degree: 2}, label: "llm (degree 2), field transfer at 300, checked + regional probe, 30 % corrupted",
                           transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on},
                                      corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_agree_30: {model: llm, params: {degree: 2},
                                 label: "llm (degree 2), field transfer at 300, checked + regional probe + agreed answers, 30 % corrupted",
                                 transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on, fallback: agree},
                                            corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_50: {model: llm, params: {degree: 2}, label: "llm (degree 2), field transfer at 300, checked + regional probe, 50 % corrupted",
                           transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on},
                                      corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_agree_50: {model: llm, params: {degree: 2},
                                 label: "llm (degree 2), field transfer at 300, checked + regional probe + agreed answers, 50 % corrupted",
                                 transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on, fallback: agree},
                                            corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_region: {model: llm, params: {degree: 2},
                               label: "llm (degree 2), field transfer at 300, checked + regional probe, 30 % in one region shifted 3 cm",
                               transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on},
                                          corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  llm_quad_field_vote_agree_region: {model: llm, params: {degree: 2},
                                     label: "llm (degree 2), field transfer at 300, checked + regional probe + agreed answers, 30 % in one region shifted 3 cm",
                                     transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on, fallback: agree},
                                                corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # and the same two designs with a clean transfer (0 % corrupted; three_link_transfer_field's
  # folder predates its pinned `restarts: 0`, so it cannot take conditions by --resume)
  llm_quad_field_vote_clean: {model: llm, params: {degree: 2}, label: "llm (degree 2), field transfer at 300, checked + regional probe, clean",
                              transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on}}}
  llm_quad_field_vote_agree_clean: {model: llm, params: {degree: 2},
                                    label: "llm (degree 2), field transfer at 300, checked + regional probe + agreed answers, clean",
                                    transfer: {method: displacement, params: {restarts: 0}, at: 300, trust: {probe_region: on, fallback: agree}}}
  # added later (kin run --resume): agreement only where the checks retired more than 20 % of the
  # 30 transferred points nearest to the goal (trust.agree_where: contaminated), in every case
  llm_quad_field_vote_contam_clean: {model: llm, params: {degree: 2},
                                     label: "llm (degree 2), field transfer at 300, checked + regional probe + agreement where contaminated, clean",
                                     transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                                trust: {probe_region: on, fallback: agree, agree_where: contaminated}}}
  llm_quad_field_vote_contam_30: {model: llm, params: {degree: 2},
                                  label: "llm (degree 2), field transfer at 300, checked + regional probe + agreement where contaminated, 30 % corrupted",
                                  transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                             trust: {probe_region: on, fallback: agree, agree_where: contaminated},
                                             corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_contam_50: {model: llm, params: {degree: 2},
                                  label: "llm (degree 2), field transfer at 300, checked + regional probe + agreement where contaminated, 50 % corrupted",
                                  transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                             trust: {probe_region: on, fallback: agree, agree_where: contaminated},
                                             corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_contam_region: {model: llm, params: {degree: 2},
                                      label: "llm (degree 2), field transfer at 300, checked + regional probe + agreement where contaminated, 30 % in one region shifted 3 cm",
                                      transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                                 trust: {probe_region: on, fallback: agree, agree_where: contaminated},
                                                 corruption: {fraction: 0.3, kind: region_offset, size: 0.03}}}
  # the same, with the batch check refined by quadratic fits among its survivors
  # (trust.consistency_refine: on), in every case; and the checks with it alone (no agreement)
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
  llm_quad_field_vote_refine_30: {model: llm, params: {degree: 2},
                                 label: "llm (degree 2), field transfer at 300, checked (refined) + regional probe, 30 % corrupted",
                                 transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                            trust: {probe_region: on, consistency_refine: on},
                                            corruption: {fraction: 0.3, kind: gaussian_x, size: 0.05}}}
  llm_quad_field_vote_refine_50: {model: llm, params: {degree: 2},
                                 label: "llm (degree 2), field transfer at 300, checked (refined) + regional probe, 50 % corrupted",
                                 transfer: {method: displacement, params: {restarts: 0}, at: 300,
                                            trust: {probe_region: on, consistency_refine: on},
                                            corruption: {fraction: 0.5, kind: gaussian_x, size: 0.05}}}
