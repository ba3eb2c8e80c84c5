# @package _global_
# Search MAPPO's main hyper-parameters with Optuna, on a small budget per trial:
#   mtorch-train -m +search=mappo
#   mtorch-train -m +search=mappo hydra.sweeper.n_trials=40 \
#       hydra/launcher=local_parallel hydra.sweeper.n_jobs=2
# Each trial trains one run for the budget below and returns its held-out cost (s, failures
# counted; mtorch/search.py); Optuna's TPE proposes the next trial from the results.
defaults:
  - override /algo: mappo
  - override /hydra/sweeper: search

# every trial's budget: 2e6 frames, where the published Ours' held-out evaluations level off
algo:
  total_frames: 2031616
eval_every: 1000000
checkpoint_every: 1000000
eval_trials: 200
progress: false
threads: 1

hydra:
  sweeper:
    n_trials: 20
    params:
      algo.lr: tag(log, interval(1e-4, 1e-3))
      algo.entropy_coef: tag(log, interval(1e-4, 3e-2))
      algo.clip_epsilon: interval(0.1, 0.3)
      algo.gae_lambda: choice(0.9, 0.95, 0.99)
      algo.epochs: choice(2, 4, 8)
      algo.gamma: choice(0.99, 0.995)
  sweep:
    dir: outputs/search/${hydra:runtime.choices.search}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
