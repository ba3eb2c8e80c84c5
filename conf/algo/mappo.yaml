# MAPPO from scratch (mtorch/algos/ppo.py), the recipe of the published RL actors: the shared
# stochastic actor (Beta references and Beta send/listen gates that the env thresholds at 0.5)
# and a centralised value over every robot's observation and the env state, both 4 x 64 ReLU as
# in the study; no expert anywhere.
# Every field and its default: mtorch/config.py (PPOConfig).
defaults:
  - ppo_schema
  - _self_
name: mappo
total_frames: 5079040  # the published budget (310 batches); the study's 3e7: preset=paper
