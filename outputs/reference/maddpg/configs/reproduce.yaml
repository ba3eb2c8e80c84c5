methods:
- ours
- local
- nocom
- nodynamics
seeds:
- 0
- 1
- 2
algo: maddpg_bc
train_overrides:
- algo.total_frames=12000000
- algo.anneal_frames=12000000
- eval_every=1000000
- eval_trials=200
- checkpoint_every=2000000
eval_methods:
- ours
- local
- nocom
- nodynamics
- nearest
- one
- nearest_one
- handset
- eager_handset
eval_overrides:
- trials=100
jobs: 2
publish: outputs/reference
