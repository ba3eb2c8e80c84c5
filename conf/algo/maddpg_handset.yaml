# MADDPG warm-started from SPEC §5's hand-set policy: behaviour cloning before training, a
# critic-only phase, a cloning term that fades out, and gentler exploration. Serves every
# learned method alike (see mtorch/algos/bc.py).
defaults: [maddpg, _self_]
warm_start: handset
init_random_frames: 0
critic_warmup_frames: 300000
bc_weight: 1.0
bc_anneal_frames: 3000000
sigma_init: 0.1
sigma_end: 0.02
anneal_frames: 3000000
name: maddpg_handset
