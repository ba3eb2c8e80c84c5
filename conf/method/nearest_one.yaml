# Nearest, and a stuck robot follows the robot stuck the longest (SPEC §3).
defaults:
  - method_schema
  - _self_
policy: nearest_one
name: nearest_one
