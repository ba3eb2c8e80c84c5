# The hand-set priority action, also pulling towards the nearest objects before any priority is
# set, with references that fall with distance [ours] (mtorch/modules/scripted.py).
defaults: [handset, _self_]
policy: eager_handset
