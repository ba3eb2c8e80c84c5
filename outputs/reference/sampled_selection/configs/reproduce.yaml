methods:
- ours
- local
- nocom
- nodynamics
seeds:
- 0
- 1
- 2
algo: mappo
train_overrides:
- algo.total_frames=5079040
- eval_trials=1000
- eval_every=250000
- eval_action=sample
- eval_concentration_scale=30
- env.fused_kernel=true
eval_methods:
- ours
- local
- nocom
- nodynamics
- ours_es
- ours_mappo_es
- ours_mix
- ours_clock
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
jobs: 2
publish: outputs/reference/sampled_selection
