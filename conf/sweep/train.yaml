# @package _global_
# Every learned method x 3 seeds with the recipe of the published RL actors (algo=mappo):
#   mtorch-train -m +sweep=train
#   mtorch-train -m +sweep=train algo=es          # the imitation + ES recipe of ours_es
# Run dirs: outputs/train/<algo>/<method>/seed<k>/ (mtorch-eval checkpoint_dir=outputs/train/<algo>).
defaults:
  - override /algo: mappo
hydra:
  sweeper:
    params:
      method: ours,local,nocom,nodynamics
      seed: 0,1,2
