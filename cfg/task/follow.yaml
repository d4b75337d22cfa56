defaults:
  - _base
  - _self_
name: follow
plan: [follow]
episode_s: 12.0          # s, an 8 s path + slack; the subtask limit ends it first
iterations: 1500         # PPO iterations (the gate: >= 0.9 success in 15 min of H100)
