# Ours whose actor also reads its robot's stuck clock (algo.stuck_clock=true) [ours]: the same
# env variant and structured policy as ours, plus memory of how long a deadlock has lasted, which
# the study's observation lacks. Not the study's Ours, so named for the change.
#   mtorch-train method=ours_clock algo.stuck_clock=true seed=0
defaults: [ours, _self_]
name: ours_clock
