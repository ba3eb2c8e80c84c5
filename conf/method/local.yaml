# Ours without global communication (σ = 0).
defaults: [ours, _self_]
global_comm: false
name: local
