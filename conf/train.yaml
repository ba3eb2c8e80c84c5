# mtorch-train: one learned method, one seed. Fields: mtorch/config.py (TrainConfig).
#   mtorch-train method=local seed=2
#   mtorch-train algo.total_frames=2000000 algo.num_envs=512
defaults:
  - train_schema
  - env: transport
  - method: ours
  - algo: maddpg
  - override hydra/help: train
  - _self_

hydra:
  run:
    dir: outputs/train/${hydra:runtime.choices.method}/seed${seed}
  sweep:
    dir: outputs/train
    subdir: ${hydra:runtime.choices.method}/seed${seed}
