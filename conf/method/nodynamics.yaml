# No-com, and φ = c directly on the K objects (no first-order lag).
defaults: [nocom, _self_]
priority_dynamics: false
name: nodynamics
