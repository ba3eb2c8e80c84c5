# mtorch-eval --help (Hydra's help template; selected in conf/eval.yaml's defaults).
# Keep the group options in step with conf/: tests/test_readme.py checks them.
app_name: mtorch-eval
header: "mtorch-eval: evaluate methods over the study's grids (SR, TT, t_a)."
footer: "Hydra's own flags: mtorch-eval --hydra-help. Docs: README.md, docs/results.md."
template: |-
  ${hydra.help.header}

  Runs every method in methods=[...] on the same trials of every cell of the grids (grid A:
  N in {3, 6} x M in {4, 6, 8, 10}; grid B: N=6, M=10, P in {0, 0.25, 0.5, 0.75, 1}), 600 s
  horizon, and writes results.csv (one row per cell x method x training seed), results.md and
  results.tex into outputs/eval/<date>/<time>/ (per_trial=true adds trials.csv). Learned methods
  read checkpoint_dir (the published actors in outputs/reference/checkpoints by default) for each
  of train_seeds. The grids set N, M and P: change them through grids.*, not env.*.

  == Examples ==
    mtorch-eval methods=[ours,nearest_one,eager_handset]      # the published actors vs baselines
    mtorch-eval methods=[nearest,nearest_one] trials=20 jobs=2
    mtorch-eval grid@grids.A=train_cell '~grids.B'            # only the training cell
    mtorch-eval methods=[ours] action=sample concentration_scale=30  # sampled, sharper, seeded
    mtorch-eval methods=[ours_mix] checkpoint_dir=outputs/train/mappo run_checkpoint=selected
                                                  # the actors python -m mtorch.eval.select chose

  == Config groups (group=option) ==
    grid@grids.A, grid@grids.B   a, b, c, train_cell ('~grids.B' drops a grid;
                                 +grid@grids.C=c adds grid C, large teams)
    env                          transport
    methods (a list, not a group): ours, ours_es, ours_mappo_es, ours_mix, ours_mixp,
                                   ours_clock, local, nocom, nodynamics, local_mix,
                                   nocom_mix, nodynamics_mix, nearest, one, nearest_one,
                                   handset, eager_handset, oracle;
                                   ours_nolisten (Ours' actors with listening off, an
                                   analysis: allow_method_mismatch=true)

  == Frequent keys ==
    trials, seed, jobs, threads, train_seeds, checkpoint_dir, run_checkpoint (best, actor,
    selected, actor-<frames>), per_trial, device,
    action (mean, sample), concentration_scale, allow_method_mismatch, grids.A.n_objects,
    grids.B.heavy_prob, env.<field>

  ${hydra.help.footer}
