# MADDPG from torchrl parts; every field and its default: mtorch/config.py (AlgoConfig).
defaults:
  - algo_schema
  - _self_
