# @package _global_
# The recipe of the published ours_es actors (conf/algo/es.yaml): behaviour cloning of
# eager_handset on 1e6 frames, then evolution strategies (each iteration 12 actors x 300 trials)
# up to 2.7e7 frames, the actor chosen on 1000 held-out trials. 100 trials per cell.
algo: es
methods: [ours_es]
train_overrides:
  - eval_trials=1000
eval_overrides:
  - per_trial=true
  - trials=100
