# @package _global_
# The recipe of the published RL actors (conf/algo/mappo.yaml): MAPPO from scratch, the same
# settings and budget for the four learned methods, 310 collected batches of 256 x 64 frames
# (5,079,040 frames, 17% of the study's 3e7: all a session's 2 cores allowed), the actor chosen
# on 200 held-out trials every ~1e6 frames; three training seeds. 100 trials per cell, and the
# large-team grid C besides grids A and B.
algo: mappo
seeds: [0, 1, 2]
train_overrides:
  - algo.total_frames=5079040
  - eval_trials=200
  - env.fused_kernel=true  # collection in the fused env: the same model, faster (docs/speed.md)
eval_overrides:
  - per_trial=true
  - trials=100
  - +grid@grids.C=c
