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
- algo.total_frames=1500000
- algo.anneal_frames=1500000
- eval_every=250000
- eval_trials=200
- checkpoint_every=500000
eval_methods:
- ours
- local
- nocom
- nodynamics
- nearest
- one
- nearest_one
- handset
eval_overrides:
- trials=100
jobs: 2
