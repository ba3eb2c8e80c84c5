# @package _global_
# ours_mixp: MAPPO from scratch on the cells of ours_mix, (3, 6) and (6, 10), and on (6, 10) at
# P = 0 and P = 1 (the ends of grid B), the study's 3e7 frames, the settings of
# preset=reference_mix otherwise: 1000 held-out trials per training cell every ~2e6 frames,
# sampled actions at Beta concentrations x30, every evaluated actor kept and the published one
# chosen on held-out trials of every grid cell (select=true), then scored on the test trials.
# Measured in docs/experiments.md ("The curriculum with all-light and all-heavy scenarios", one
# seed); not published: it was behind ours_mix in every grid cell.
algo: mappo
methods: [ours_mixp]
seeds: [0, 1, 2]
select: true
train_overrides:
  - algo.extra_cells=[[6,10],[6,10,0],[6,10,1]]
  - algo.total_frames=30000000
  - eval_trials=1000
  - eval_every=2000000
  - eval_action=sample
  - eval_concentration_scale=30
  - env.fused_kernel=true
eval_methods: [ours_mixp, nearest, one, nearest_one, handset, eager_handset, oracle]
eval_overrides:
  - per_trial=true
  - trials=100
  - action=sample
  - concentration_scale=30
  - env.fused_kernel=true
