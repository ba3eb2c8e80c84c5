# mtorch-train: one learned method, one seed. Fields: mtorch/config.py (TrainConfig).
#   mtorch-train method=local seed=2
#   mtorch-train algo.total_frames=2000000 algo.num_envs=512
defaults:
  - train_schema
  - env: transport
  - method: ours
  - algo: mappo
  - override hydra/help: train
  - override hydra/job_logging: stdout
  - _self_

eval_trials: 200  # the published recipe's held-out trials per evaluation

# One folder per algorithm, method and seed, so runs of different recipes never mix;
# mtorch-eval checkpoint_dir=outputs/train/<algo> reads them. Hydra writes nothing into it
# (train() writes config.yaml once the config is valid) and logs to the console only.
hydra:
  run:
    dir: outputs/train/${hydra:runtime.choices.algo}/${hydra:runtime.choices.method}/seed${seed}
  sweep:
    dir: outputs/train
    subdir: ${hydra:runtime.choices.algo}/${hydra:runtime.choices.method}/seed${seed}
  output_subdir: null
