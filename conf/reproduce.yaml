# mtorch-reproduce: train sweep, evaluation over both grids, report. Fields: mtorch/reproduce.py.
#   mtorch-reproduce                  (preset=quick)
#   mtorch-reproduce preset=paper
defaults:
  - reproduce_schema
  - preset: quick
  - override hydra/help: reproduce
  - override hydra/job_logging: stdout
  - _self_

hydra:
  output_subdir: null  # mtorch-reproduce writes config.yaml itself, once the config is valid
  run:
    dir: outputs/reproduce/${hydra:runtime.choices.preset}
