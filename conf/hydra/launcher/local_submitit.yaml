# @package hydra.launcher
# The submitit path on this machine (its local executor), to try a cluster sweep before the cluster.
# The local executor starts every job of a batch at once: cap the batch on a small machine with
#   mtorch-train -m seed=0,1 hydra/launcher=local_submitit hydra.sweeper.max_batch_size=2 threads=1
defaults:
  - submitit_local
timeout_min: 120
