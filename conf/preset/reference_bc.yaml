# @package _global_
# The reference budget with the maddpg_bc recipe (constant cloning term; see conf/algo/maddpg_bc.yaml).
algo: maddpg_bc
train_overrides:
  - algo.total_frames=1500000
  - algo.anneal_frames=1500000
  - eval_every=250000
  - eval_trials=200
  - checkpoint_every=500000
eval_overrides:
  - trials=100
