# IPPO from scratch: MAPPO with each robot's value seeing only its own observation.
defaults: [mappo, _self_]
name: ippo
