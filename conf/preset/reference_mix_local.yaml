# @package _global_
# ours_mix and its Local ablation trained by the same recipe (local_mix): MAPPO from scratch on
# the study's cell (3, 6) and (6, 10) together, the study's 3e7 frames, every setting of
# preset=reference_mix (1000 held-out trials per training cell every ~2e6 frames, sampled
# actions at Beta concentrations x30, every evaluated actor kept and the one scored chosen on
# held-out trials of every grid cell), then both on the test trials of grids A and B with the
# scripted baselines, in one report with both methods' training curves.
# Measured in docs/experiments.md ("Local trained on the curriculum", 3 seeds); published
# in outputs/reference/ours_mix_local/.
algo: mappo
methods: [ours_mix, local_mix]
seeds: [0, 1, 2]
select: true
train_overrides:
  - algo.extra_cells=[[6,10]]
  - algo.total_frames=30000000
  - eval_trials=1000
  - eval_every=2000000
  - eval_action=sample
  - eval_concentration_scale=30
  - env.fused_kernel=true
eval_methods: [ours_mix, local_mix, nearest, one, nearest_one, handset, eager_handset, oracle]
eval_overrides:
  - per_trial=true
  - trials=100
  - action=sample
  - concentration_scale=30
  - env.fused_kernel=true
