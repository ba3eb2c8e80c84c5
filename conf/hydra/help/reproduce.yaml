# mtorch-reproduce --help (Hydra's help template; selected in conf/reproduce.yaml's defaults).
# Keep the group options in step with conf/: tests/test_readme.py checks them.
app_name: mtorch-reproduce
header: "mtorch-reproduce: the whole study in one command (train, evaluate, report)."
footer: "Hydra's own flags: mtorch-reproduce --hydra-help. Docs: README.md, docs/results.md."
template: |-
  ${hydra.help.header}

  Trains every learned method x seed (each run its own mtorch-train process, jobs at a time),
  evaluates all methods over both grids and writes the tables and figures into
  outputs/reproduce/<preset>/report/. Re-running skips the runs that finished. The preset sets
  the budget: quick (minutes, the default), reference (the published results, about 2 h on 2
  cores), paper (the study's MADDPG budget). publish=<dir> copies the report, the selected
  actors and the resolved configs into <dir>.

  == Examples ==
    mtorch-reproduce                                   # preset=quick
    mtorch-reproduce preset=reference jobs=2 publish=outputs/reference
    mtorch-reproduce methods=[ours] seeds=[0] eval_methods=[ours,nearest_one]
    mtorch-reproduce 'train_overrides=[algo.es_iterations=2]' 'eval_overrides=[trials=10]'

  == Config groups (group=option) ==
    preset          paper, quick, reference

  == Keys ==
    methods, seeds, algo, train_overrides, eval_methods, eval_overrides, jobs, publish

  ${hydra.help.footer}
