# Local, and no priorities in the observation.
defaults: [local, _self_]
observe_priorities: false
name: nocom
