# [ours] Reference bound: a centralised assignment that knows every mass and staffs each object
# with the robots it needs, nearest team first (mtorch/modules/scripted.py, OraclePolicy).
defaults:
  - method_schema
  - _self_
policy: oracle
name: oracle
