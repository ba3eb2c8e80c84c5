# Ours obtained by imitation and evolution strategies instead of reinforcement learning: a
# behaviour clone of the eager_handset rule tuned by ES (the recipe of conf/algo/es.yaml). The
# same structured policy and env variant as ours; only the training recipe differs.
defaults: [ours, _self_]
name: ours_es
