# @package _global_
# The whole pipeline in a few minutes on 2 cores: the published recipe (conf/algo/es.yaml) on
# tiny budgets, 20 trials per cell.
train_overrides:
  - algo.warm_start_frames=40000
  - algo.es_iterations=4
  - algo.es_trials=20
  - algo.es_eval_every=2
  - eval_trials=20
eval_overrides:
  - per_trial=true
  - trials=20
