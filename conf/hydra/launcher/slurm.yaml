# @package hydra.launcher
# Sweep jobs as Slurm jobs (hydra-submitit-launcher; pip install -e ".[sweep]"). Fill in your
# cluster's partition and account, then:
#   mtorch-train -m +sweep=train hydra/launcher=slurm
defaults:
  - submitit_slurm
partition: null          # e.g. cpu
account: null            # e.g. my-lab
timeout_min: 120         # one training run at the study's budget takes about 30-40 min on 2 cores
cpus_per_task: 2
mem_gb: 8
array_parallelism: 64    # jobs of the sweep running at once
setup: []                # e.g. ["source ~/venvs/mtorch/bin/activate"]
