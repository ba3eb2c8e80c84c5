# The recipe of the published outputs/reference/ actors [ours]: behaviour cloning of
# eager_handset (mtorch/algos/bc.py), no MADDPG, then evolution strategies on the evaluation
# objective (mtorch/algos/es.py). MADDPG from the same clone lowers SR (README, "Ours against
# Nearest-one at the training cell"); `algo=es algo.total_frames=...` puts it back between the two.
defaults: [maddpg, _self_]
warm_start: eager_handset
warm_start_frames: 1000000
action_margin: 0.05  # eager_handset's exact 0s are inside the actor's range
total_frames: 0
buffer_size: 1024  # no MADDPG phase: the warm start's transitions need no room
# One training budget for every method, as frames: the clone's 1e6, then ES until it has rolled
# 2.7e7 (an Ours iteration rolls about 6e5 frames, an ablation's, whose trials run longer, about
# 1.65e6), so that a run ends within the study's 3e7 frames.
es_frames: 27000000
es_iterations: 100
name: es
