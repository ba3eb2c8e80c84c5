# @package _global_
# The study's budget: 2e5 episodes x 150 steps = 3e7 frames per run of MAPPO from scratch, the
# four learned methods x 3 seeds, actors chosen on 1000 held-out trials, 100 trials per cell.
# About 2 h per run on one core of an idle 2-core machine.
algo: mappo
train_overrides:
  - algo.total_frames=30000000
  - eval_trials=1000
eval_overrides:
  - per_trial=true
  - trials=100
