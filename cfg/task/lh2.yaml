# Sit on sofa (paper Table 1/2); layouts in alas/envs/layouts.py
defaults:
  - _base
  - _self_
name: lh2
plan: [follow, carry, follow, sit]
obs:
  plan_progress: true   # the critic tells repeated skills of the plan apart (k / K)
