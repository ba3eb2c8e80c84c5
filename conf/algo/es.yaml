# The recipe of the published outputs/reference/ actors [ours]: behaviour cloning of
# eager_handset (mtorch/warm_start.py), no MADDPG, then evolution strategies on the evaluation
# objective (mtorch/es.py). MADDPG from the same clone lowers SR (README, "Ours against
# Nearest-one at the training cell"); `algo=es algo.total_frames=...` puts it back between the two.
defaults: [maddpg, _self_]
warm_start: eager_handset
warm_start_frames: 1000000
action_margin: 0.05  # eager_handset's exact 0s are inside the actor's range
total_frames: 0
buffer_size: 1024  # no MADDPG phase: the warm start's transitions need no room
es_iterations: 50
