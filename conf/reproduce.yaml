# mtorch-reproduce: train sweep, evaluation over both grids, report. Fields: mtorch/reproduce.py.
#   mtorch-reproduce                  (preset=quick)
#   mtorch-reproduce preset=paper
defaults:
  - reproduce_schema
  - preset: quick
  - override hydra/help: reproduce
  - _self_

hydra:
  run:
    dir: outputs/reproduce/${hydra:runtime.choices.preset}
