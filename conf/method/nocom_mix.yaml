# No-com (Local, and no priorities in the observation) trained like ours_mix: MAPPO from scratch
# on the study's cell (3, 6) and (6, 10) together (algo.extra_cells=[[6,10]]).
#   mtorch-train method=nocom_mix 'algo.extra_cells=[[6,10]]' seed=0
defaults: [nocom, _self_]
name: nocom_mix
