# @package _global_
# ours_mix and local_mix as preset=reference_mix_local, and each chosen actor's sampling factor
# then chosen on the same held-out trials (x3, 5, 10, 20 or 30; python -m mtorch.eval.select
# scales=...); the grids' test trials are scored with each run's actor at its own factor.
# Measured in docs/experiments.md ("The sampling factor chosen on held-out trials"); published
# in outputs/reference/ours_mix_scaled/ from the runs of outputs/reference/ours_mix_local/.
defaults:
  - reference_mix_local
  - _self_
select_scales: [3, 5, 10, 20, 30]
