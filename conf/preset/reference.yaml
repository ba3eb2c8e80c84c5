# @package _global_
# The budget of the published results in outputs/reference/: 1.5e6 frames per run (5% of the
# study's), 200 held-out trials for model selection, 100 trials per evaluation cell.
train_overrides:
  - algo.total_frames=1500000
  - algo.critic_warmup_frames=300000
  - algo.bc_anneal_frames=1500000
  - algo.anneal_frames=1500000
  - eval_every=250000
  - eval_trials=200
  - checkpoint_every=500000
eval_overrides:
  - trials=100
