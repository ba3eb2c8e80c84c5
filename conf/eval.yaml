# mtorch-eval: methods x grids x trials. Fields: mtorch/config.py (EvalConfig).
#   mtorch-eval methods=[nearest,nearest_one] trials=20
#   mtorch-eval grid@grids.B=train_cell            # swap a grid for another
#   mtorch-eval grids.A.n_objects=[4]               # N, M, P come from the grids, never env.*
#   mtorch-eval methods=[ours] action=sample        # sampled actions of a stochastic actor
#   mtorch-eval methods=[ours] checkpoint_dir=outputs/train/mappo  # the seeds found there
#   mtorch-eval +grid@grids.C=c                    # add grid C, large teams (not in the default)
defaults:
  - eval_schema
  - env: transport
  - method@method_defs.ours: ours
  - method@method_defs.ours_es: ours_es
  - method@method_defs.ours_mappo_es: ours_mappo_es
  - method@method_defs.ours_mix: ours_mix
  - method@method_defs.ours_mixp: ours_mixp
  - method@method_defs.ours_clock: ours_clock
  - method@method_defs.ours_nolisten: ours_nolisten
  - method@method_defs.local: local
  - method@method_defs.local_mix: local_mix
  - method@method_defs.nocom: nocom
  - method@method_defs.nocom_mix: nocom_mix
  - method@method_defs.nodynamics: nodynamics
  - method@method_defs.nodynamics_mix: nodynamics_mix
  - method@method_defs.nearest: nearest
  - method@method_defs.one: one
  - method@method_defs.nearest_one: nearest_one
  - method@method_defs.handset: handset
  - method@method_defs.eager_handset: eager_handset
  - method@method_defs.oracle: oracle
  - grid@grids.A: a
  - grid@grids.B: b
  - override hydra/help: eval
  - override hydra/job_logging: stdout
  - _self_

env:
  horizon: 600
methods: [nearest, one, nearest_one, handset, oracle]

hydra:
  output_subdir: null  # mtorch-eval writes config.yaml itself, once the config is valid
  run:
    dir: outputs/eval/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/eval-sweep/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
