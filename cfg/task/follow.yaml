defaults:
  - _base
  - _self_
name: follow
plan: [follow]
episode_s: 12.0          # s, an 8 s path + slack; the subtask limit ends it first
iterations: 1500         # PPO iterations
curriculum_start: 0.3    # slowest 30 % of the pool (sorted by path speed) first; held-out evaluation uses all of it
curriculum: {success_up: 0.5, step: 0.0005}   # open `step` more paths per step while success > 0.5
action_clip: 5.0         # |action| clip before scaling (docs/design/rewards.md)
reward:
  alive: 0.0             # no survival bonus: Follow's early termination at 1 m already pays for staying on the path
  action_rate: 0.005     # x |a_t - a_{t-1}|^2
