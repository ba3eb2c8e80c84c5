# @package _global_
# Every learned method x 3 seeds with the recipe of the published results (algo=es, its actors
# chosen on 1000 held-out trials):
#   mtorch-train +sweep=train -m
# Run dirs: outputs/train/es/<method>/seed<k>/ (mtorch-eval checkpoint_dir=outputs/train/es).
defaults:
  - override /algo: es
eval_trials: 1000
hydra:
  sweeper:
    params:
      method: ours,local,nocom,nodynamics
      seed: 0,1,2
