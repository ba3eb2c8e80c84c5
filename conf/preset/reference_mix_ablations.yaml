# @package _global_
# ours_mix and all three of its ablations trained by the same recipe (local_mix, nocom_mix,
# nodynamics_mix): every setting of preset=reference_mix_scaled (each actor's sampling factor
# chosen too, as the published folder's were), with the two ablations it lacks;
# claim 4 (R1 and R2 over seeds, with 95% CIs) and the grids under the curriculum in one report.
# Measured in docs/experiments.md ("The curriculum's ablations ... and claim 4"; published, assembled
# from the runs, in outputs/reference/ours_mix_ablations).
defaults:
  - reference_mix_scaled
  - _self_
methods: [ours_mix, local_mix, nocom_mix, nodynamics_mix]
eval_methods: [ours_mix, local_mix, nocom_mix, nodynamics_mix, nearest, one, nearest_one, handset,
  eager_handset, oracle]
