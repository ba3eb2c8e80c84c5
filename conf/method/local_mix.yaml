# Local (no global communication, σ = 0) trained like ours_mix: MAPPO from scratch on the study's
# cell (3, 6) and (6, 10) together (algo.extra_cells=[[6,10]]), so that the curriculum's Ours
# has its ablation trained by the same recipe.
#   mtorch-train method=local_mix 'algo.extra_cells=[[6,10]]' seed=0
defaults: [local, _self_]
name: local_mix
