defaults:
  - _base
  - _self_
name: carry
plan: [carry]
episode_s: 20.0          # s, TokenHSI's carry episode
curriculum_start: 0.2    # fraction of the difficulty-sorted pool open at the start (light boxes, hand-high start and destination)
curriculum: {success_up: 0.4, step: 0.002}   # widen by `step` per control step while the carry success EMA > success_up
reward:
  only_positive: true    # the exploration noise's action-rate cost outweighs alive before the grasp (docs/design/rewards.md)
