# SPEC §5's hand-set priority action: the mechanism of Ours with no learning.
defaults:
  - method_schema
  - _self_
policy: handset
name: handset
