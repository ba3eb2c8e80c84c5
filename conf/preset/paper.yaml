# @package _global_
# The study's MADDPG budget: 2e5 episodes x 150 steps = 3e7 frames per run (after the
# warm start of algo=maddpg_bc), 100 trials per cell.
algo: maddpg_bc
train_overrides:
  - algo.total_frames=30000000
  - algo.anneal_frames=30000000
  - eval_every=1000000
  - eval_trials=200
eval_overrides:
  - per_trial=true
  - trials=100
