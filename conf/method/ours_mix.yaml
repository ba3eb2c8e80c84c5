# Ours trained by MAPPO from scratch on a mix of team sizes: the study's cell (3, 6) and (6, 10)
# together (algo.extra_cells=[[6,10]]: each cell its own scenarios and value, one actor). The
# same structured policy and env variant as ours; only the training cells differ.
#   mtorch-train method=ours_mix 'algo.extra_cells=[[6,10]]' seed=0
defaults: [ours, _self_]
name: ours_mix
