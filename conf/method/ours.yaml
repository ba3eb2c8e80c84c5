# The structured policy of SPEC §2, trained. Fields: mtorch/config.py (MethodConfig).
defaults:
  - method_schema
  - _self_
policy: learned
name: ours
