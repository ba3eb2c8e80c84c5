# MAPPO from scratch (mtorch/algos/ppo.py), the recipe of the published RL actors: the shared
# stochastic actor (Beta references and Beta send/listen gates that the env thresholds at 0.5)
# and a centralised value over every robot's observation and the env state; no expert anywhere.
# Every field and its default: mtorch/config.py (PPOConfig).
defaults:
  - ppo_schema
  - _self_
name: mappo
