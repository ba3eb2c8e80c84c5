# Ours trained from scratch with no expert anywhere, in two phases: MAPPO (conf/algo/mappo.yaml),
# then evolution strategies on the evaluation objective (algo.es_iterations > 0). The same
# structured policy and env variant as ours; only the training recipe differs.
defaults: [ours, _self_]
name: ours_mappo_es
