# @package _global_
# The budget of the published results in outputs/reference/: 1.2e7 frames per run (40% of the
# study's), the largest that fits one working session of this 2-core machine with the report
# written (12 runs, 2 at a time: about 2 h). 200 held-out trials for model selection, 100 per cell.
train_overrides:
  - algo.total_frames=12000000
  - algo.anneal_frames=12000000
  - eval_every=1000000
  - eval_trials=200
  - checkpoint_every=2000000
eval_overrides:
  - trials=100
