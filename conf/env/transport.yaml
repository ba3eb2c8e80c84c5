# The transport task of SPEC §1; every default and its meaning is in mtorch/envs/transport.py
# (TransportConfig). Override any field, e.g. env.heavy_prob=0.75.
defaults:
  - transport_schema
  - _self_
