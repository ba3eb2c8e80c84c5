methods:
- ours
- local
- nocom
- nodynamics
seeds:
- 0
- 1
- 2
algo: es
train_overrides:
- eval_trials=1000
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
publish: null
