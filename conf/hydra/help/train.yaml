# mtorch-train --help (Hydra's help template; selected in conf/train.yaml's defaults).
# Keep the group options in step with conf/: tests/test_readme.py checks them.
app_name: mtorch-train
header: "mtorch-train: train one learned method (one seed) of the transport study."
footer: "Hydra's own flags: mtorch-train --hydra-help. Docs: README.md, docs/training.md."
template: |-
  ${hydra.help.header}

  Trains the shared actor of one learned method (ours, local, nocom or nodynamics) on the
  training cell (N=3 robots, M=6 objects, P=0.5) with the chosen algorithm (by default the
  published recipe: MAPPO from scratch, 5,079,040 frames, 200 held-out trials per evaluation;
  algo.total_frames=30000000 is the study's budget; it prints its projected wall time after the
  first batch), evaluates it on held-out trials as it goes and keeps the best actor. It writes into its run folder,
  outputs/train/<algo>/<method>/seed<k>/ (printed at the start): config.yaml, the metrics under
  train/scalars/, checkpoints/last.pt (exact resume), checkpoints/actor.pt (final actor) and
  checkpoints/best.pt (best held-out actor). Overrides are key=value; the fields are documented
  in mtorch/config.py (TrainConfig).

  == Examples ==
    mtorch-train method=local seed=2                       # one ablation, one seed
    mtorch-train method=ours algo=es                       # the recipe of ours_es
    mtorch-train algo.total_frames=65536 algo.num_envs=64  # MAPPO (the default), minutes
    mtorch-train method=ours resume=true                   # continue an interrupted run
                                                           # (+ algo.es_iterations=25: add
                                                           # an ES phase to a finished one)
    mtorch-train -m +sweep=train                           # every learned method x 3 seeds

  == Config groups (group=option) ==
    method          ours, ours_es, ours_mappo_es, ours_mix, ours_mixp, ours_clock, local,
                    nocom, nodynamics, local_mix, nocom_mix, nodynamics_mix
                    (learned methods)
    algo            mappo (the default), ippo (from scratch); es, maddpg, maddpg_bc,
                    maddpg_handset
    env             transport
    +sweep          train (with -m)
    +search         maddpg, mappo (with -m: an Optuna search of its hyper-parameters;
                    pip install -e ".[search]")
    hydra/launcher  local_parallel, local_submitit, slurm (with -m; pip install -e ".[sweep]")

  == Frequent keys ==
    seed, threads, matmul_precision (highest, medium: oneDNN's products), device,
    logger (csv, tensorboard, wandb), resume, progress, eval_every,
    eval_trials, eval_action (mean, sample), eval_concentration_scale, algo.total_frames,
    algo.gates, algo.critic_state, algo.epochs, algo.lr, algo.warm_start, algo.es_iterations,
    env.<field> (e.g. env.n_objects=8)

  ${hydra.help.footer}
