# @package _global_
# The whole pipeline in a few minutes on 2 cores: tiny training budgets, 20 trials per cell.
train_overrides:
  - algo.total_frames=100000
  - algo.warm_start_frames=40000
  - algo.critic_warmup_frames=40000
  - algo.anneal_frames=100000
  - algo.buffer_size=200000
  - eval_every=50000
  - eval_trials=20
  - checkpoint_every=100000
eval_overrides:
  - trials=20
