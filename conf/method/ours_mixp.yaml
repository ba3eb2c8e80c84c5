# Ours trained by MAPPO from scratch on the cells of ours_mix, (3, 6) and (6, 10), and also on
# (6, 10) with every object light (P = 0) and every object heavy (P = 1): the mass mixes at the
# ends of grid B, which no ours_mix actor solved as fast as Nearest-one. Same structured policy
# and env variant as ours; only the training cells differ.
#   mtorch-train method=ours_mixp 'algo.extra_cells=[[6,10],[6,10,0],[6,10,1]]' seed=0
defaults: [ours, _self_]
name: ours_mixp
