defaults:
  - _base
  - _self_
name: climb
plan: [climb]
episode_s: 10.0
curriculum_start: 0.2    # low platforms (0.1 m) first, up to 0.5 m
curriculum: {success_up: 0.6, step: 0.002}   # widen by `step` per control step while the climb success EMA > success_up
