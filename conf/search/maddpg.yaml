# @package _global_
# Search MADDPG's main hyper-parameters with Optuna, on a small budget per trial:
#   mtorch-train -m +search=maddpg
#   mtorch-train -m +search=maddpg hydra.sweeper.n_trials=40 \
#       hydra/launcher=local_parallel hydra.sweeper.n_jobs=2
# Each trial trains one run for the budget below and returns its held-out cost (s, failures
# counted; mtorch/search.py); Optuna's TPE proposes the next trial from the results. The study's
# trials and the best parameters: <sweep dir>/optimization_results.yaml. Another algorithm's
# preset is a copy of this file with its own algo override, budget and params (its fields).
defaults:
  - override /algo: maddpg
  - override /hydra/sweeper: search

# every trial's budget: a tenth of a reproduction run's MADDPG phase, noise annealed over it
algo:
  total_frames: 1000000
  init_random_frames: 20000
  anneal_frames: 800000
eval_every: 500000
checkpoint_every: 1000000
eval_trials: 200
progress: false
threads: 1

hydra:
  sweeper:
    n_trials: 20
    params:
      algo.actor_lr: tag(log, interval(1e-5, 1e-3))
      algo.critic_lr: tag(log, interval(1e-4, 1e-2))
      algo.tau: tag(log, interval(1e-3, 5e-2))
      algo.sigma_init: interval(0.1, 0.6)
      algo.gamma: choice(0.95, 0.99)
      algo.updates_per_batch: choice(1, 2, 4)
  sweep:
    dir: outputs/search/${hydra:runtime.choices.search}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
