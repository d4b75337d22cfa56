defaults:
  - _base
  - _self_
name: sit
plan: [sit]
episode_s: 10.0
