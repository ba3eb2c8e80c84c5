# @package _global_
# The budget of the published results in outputs/reference/: 6e6 frames per run (20% of the
# study's), the largest that fits one session of this 2-core machine with the report written
# (12 runs, 2 at a time: about 1.5 h). 200 held-out trials for model selection, 100 per cell.
train_overrides:
  - algo.total_frames=6000000
  - algo.anneal_frames=6000000
  - eval_every=500000
  - eval_trials=200
  - checkpoint_every=1000000
eval_overrides:
  - trials=100
