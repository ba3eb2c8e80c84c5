# @package _global_
# The whole pipeline in a few minutes on 2 cores: the published recipe (conf/algo/mappo.yaml)
# on a tiny budget (4 collected batches of 64 x 64 frames per run), 20 trials per cell.
algo: mappo
train_overrides:
  - algo.num_envs=64
  - algo.total_frames=16384
  - algo.minibatch_size=1024
  - eval_every=8192
  - eval_trials=20
eval_overrides:
  - per_trial=true
  - trials=20
