# MAPPO from scratch (mtorch/algos/ppo.py): the shared stochastic actor and a centralised value
# over every robot's observation; no expert anywhere. Every field: mtorch/config.py (PPOConfig).
defaults:
  - ppo_schema
  - _self_
name: mappo
