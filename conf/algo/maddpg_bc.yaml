# The warm-started recipe with a constant, stronger cloning term, a longer critic-only phase and
# a slower actor: the best Ours measured so far (see the README's "Why Ours does not beat
# Nearest-one"). The recipe of the published outputs/reference/ runs.
defaults: [maddpg_handset, _self_]
bc_weight: 5.0
bc_anneal_frames: 0
actor_lr: 1.0e-4
critic_warmup_frames: 500000
