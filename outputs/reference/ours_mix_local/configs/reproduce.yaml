methods:
- ours_mix
- local_mix
seeds:
- 0
- 1
- 2
algo: mappo
train_overrides:
- algo.extra_cells=[[6,10]]
- algo.total_frames=30000000
- eval_trials=1000
- eval_every=2000000
- eval_action=sample
- eval_concentration_scale=30
- env.fused_kernel=true
eval_methods:
- ours_mix
- local_mix
- nearest
- one
- nearest_one
- handset
- eager_handset
- oracle
eval_overrides:
- per_trial=true
- trials=100
- action=sample
- concentration_scale=30
- env.fused_kernel=true
jobs: 1
select: true
publish: outputs/reference/ours_mix_local
