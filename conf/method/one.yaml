# All robots pick the same random undelivered object until it is delivered.
defaults:
  - method_schema
  - _self_
policy: one
name: one
