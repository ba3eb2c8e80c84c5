# No-dynamics (No-com, and φ = c directly on the K objects) trained like ours_mix: MAPPO from
# scratch on the study's cell (3, 6) and (6, 10) together (algo.extra_cells=[[6,10]]).
#   mtorch-train method=nodynamics_mix 'algo.extra_cells=[[6,10]]' seed=0
defaults: [nodynamics, _self_]
name: nodynamics_mix
