# The warm-started recipe with a constant, stronger cloning term, a longer critic-only phase and
# a slower actor: the best MADDPG measured (README, "Ours against Nearest-one at the training
# cell"). The recipe of the earlier published runs in outputs/reference/maddpg/.
defaults: [maddpg_handset, _self_]
bc_weight: 5.0
bc_anneal_frames: 0
actor_lr: 1.0e-4
critic_warmup_frames: 500000
name: maddpg_bc
