# @package hydra.sweeper
# Hydra's Optuna sweeper (hydra-optuna-sweeper; pip install -e ".[search]"), minimising what
# mtorch-train's main returns: the held-out cost (s) with failures counted (mtorch/search.py).
# A +search=<algo> preset (conf/search/) selects it and names the parameters to search.
defaults:
  - optuna
direction: minimize
n_trials: 20
n_jobs: 1  # trials proposed (and launched) at once; match it to the launcher's parallel jobs
sampler:
  seed: 0  # the sampler's proposals repeat; each trial's run still has its own seed
  n_startup_trials: 5  # random proposals before TPE models the results
