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
  the recipe and budget: quick (MAPPO on a tiny budget, minutes, the default), reference (the
  published MAPPO actors), reference_es (the published ours_es: imitation + ES), reference_mix
  (ours_mix: MAPPO on two team sizes, 3e7 frames, the actor chosen on the grids' held-out
  trials), reference_mixp (ours_mixp: the same with (6, 10) at P = 0 and P = 1 added),
  reference_mix_local (ours_mix and local_mix, Local trained the same way),
  reference_mix_ablations (ours_mix and all three ablations trained and chosen the same way:
  the README's table), reference_mix_scaled (reference_mix_local, each actor's sampling factor
  chosen too), paper (MAPPO at the study's 3e7 frames x 3 seeds). select=true chooses each
  run's actor on held-out trials of every grid cell (python -m mtorch.eval.select) instead of
  its training cells. publish=<dir> copies the report, the selected actors and the resolved
  configs into <dir>.

  == Examples ==
    mtorch-reproduce                                   # preset=quick
    mtorch-reproduce preset=reference jobs=2 publish=outputs/reference
    mtorch-reproduce methods=[ours] seeds=[0] eval_methods=[ours,nearest_one]
    mtorch-reproduce 'train_overrides=["algo.total_frames=32768"]' 'eval_overrides=["trials=10"]'

  == Config groups (group=option) ==
    preset          paper, quick, reference, reference_es, reference_mix,
                    reference_mix_ablations, reference_mix_local, reference_mix_scaled,
                    reference_mixp, reference_sampled

  == Keys ==
    methods, seeds, algo, train_overrides, eval_methods, eval_overrides, jobs, select,
    select_scales (with select: the concentration factors each chosen actor is scored at on
    the held-out trials; it samples at the best in the evaluation), keep_seeds (with select:
    evaluate and publish only the K runs of each method whose chosen actors score best on the
    held-out trials; seeds.md), publish

  ${hydra.help.footer}
