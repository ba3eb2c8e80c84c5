# @package _global_
# The published recipe (preset=reference: MAPPO from scratch, 5,079,040 frames, the same settings
# for the four learned methods) with the actor chosen and scored on sampled actions whose Beta
# concentrations are multiplied by 30: each run evaluates on 1000 held-out trials every 262,144
# frames with them, and the grids are scored with them. Grids A and B, 100 trials per cell.
# Published in outputs/reference/sampled_selection/ (docs/experiments.md).
algo: mappo
seeds: [0, 1, 2]
train_overrides:
  - algo.total_frames=5079040
  - eval_trials=1000
  - eval_every=250000
  - eval_action=sample
  - eval_concentration_scale=30
  - env.fused_kernel=true
eval_overrides:
  - per_trial=true
  - trials=100
  - action=sample
  - concentration_scale=30
