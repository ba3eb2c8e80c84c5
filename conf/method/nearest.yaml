# Every robot picks its nearest undelivered object, every step.
defaults:
  - method_schema
  - _self_
policy: nearest
name: nearest
