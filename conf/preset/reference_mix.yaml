# @package _global_
# ours_mix: MAPPO from scratch on the study's cell (3, 6) and (6, 10) together, the study's 3e7
# frames, the settings of preset=reference_sampled otherwise (1000 held-out trials per training
# cell every ~2e6 frames, sampled actions at Beta concentrations x30). Every evaluated actor is
# kept and the published one is chosen on held-out trials of every grid cell (select=true,
# python -m mtorch.eval.select), then scored on the test trials of grids A and B.
# Published in outputs/reference/ours_mix/ (docs/experiments.md).
algo: mappo
methods: [ours_mix]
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
eval_methods: [ours_mix, nearest, one, nearest_one, handset, eager_handset, oracle]
eval_overrides:
  - per_trial=true
  - trials=100
  - action=sample
  - concentration_scale=30
  - env.fused_kernel=true
