# No motion prior: PPO on the task reward alone. Typed by alas.config.PriorConfig.
defaults:
  - none_schema
  - _self_

name: none
