# @package hydra.launcher
# Sweep jobs in parallel processes on this machine (hydra-joblib-launcher; pip install -e ".[sweep]").
#   mtorch-train -m +sweep=train hydra/launcher=local_parallel threads=1
# Give each job threads=1 and at most as many jobs as cores: oversubscribed cores run far slower.
defaults:
  - joblib
n_jobs: 2
