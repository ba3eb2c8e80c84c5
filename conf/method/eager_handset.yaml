# [ours] A faster hand-set priority action that reads only o_i: it pulls at the start and while
# carrying, and listens only at its object (mtorch/modules/scripted.py, docs/design.md).
defaults: [handset, _self_]
policy: eager_handset
name: eager_handset
