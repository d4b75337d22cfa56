# Shared by every task (each task file lists `_base` in its defaults and overrides what differs).
defaults:
  - task_schema
  - _self_

episode_s: 120.0         # s, the paper's overall limit; reaching it is a time-out (bootstrapped)
iterations: 3000         # PPO iterations of a run (max_iterations caps it)
log_every: 4             # control steps between the env's scalar logs (rsl_rl averages those of an iteration)
action_scale: 0.3        # rad per unit action around the standing pose: zero action stands, exploration stays sane
action_clip: 9.0         # |action| clip before scaling: 9 x 0.3 rad reaches every joint limit from the standing pose
curriculum_start: 1.0    # fraction of the difficulty-sorted layout pool open at the start: all (the skills set less)
curriculum: null         # {success_up, step}: open `step` more of the pool per step while success > success_up
mid_plan_resets: true    # LH plans: start worlds inside later subtasks so those get trained at all
train_subtasks: null     # skills training visits (null: all); [follow, carry]: the paper's LH1 protocol
obs:
  history: 8             # T frames per window: 0.27 s of context at 30 Hz
  waypoints: 10          # path points in the env stream, the first at the current time (TokenHSI uses 10 from now)
  waypoint_spacing: 0.5  # s between them: 4.5 s look-ahead
  height_grid: 7         # G: a G x G height map around the pelvis
  height_spacing: 0.25   # m between rays: covers 1.5 m x 1.5 m
  plan_progress: false   # critic gets k / K (subtask index over plan length): repeated skills of a plan differ
layout:
  pool_size: 512         # layouts generated at start-up per pool (picked by index at reset)
  path_dt: 0.1           # s between stored path points
  path_points: 160       # 16 s of path per Follow subtask
  follow_speed: [0.5, 1.5]   # m/s, path speeds
  follow_duration: 8.0   # s, single-skill Follow paths
  max_turn_rate: 2.0     # rad/s, path heading-rate bound (TokenHSI: <= 2 rad/s)
  ramp_s: 1.0            # s of speed ramp from and to rest: an instant start at 1.5 m/s leaves the 0.30 m tube
  clearance: 0.45        # m, paths keep this far from furniture
  wall_margin: 0.6       # m, paths keep this far from the walls
  carry_raised: 0.5      # share of Carry box starts, and apart of destinations, on a support above the floor (TokenHSI)
  carry_raised_height: [0.0, 1.0]  # m, that support's height range (TokenHSI)
  carry_raised_top: 1.2  # m, highest top of a box resting on such a support (TokenHSI's maxTopSurfaceHeight)
subtask_time_s:          # s, time limit per subtask (Follow: path duration + skills.follow.slack_s)
  follow: 20.0
  carry: 20.0            # TokenHSI's carry episode length
  climb: 10.0
  sit: 10.0
skills:
  follow:
    tube: 0.30           # m, the paper's Follow success radius (XY)
    max_dev: 1.0         # m, early termination beyond this deviation
    slack_s: 2.0         # s after the path's end to arrive
    k_pos: 2.0           # exp(-k |d|^2) position kernel (TokenHSI)
    k_vel: 1.0           # velocity-match kernel
    w_pos: 0.7           # position tracking dominates
    w_vel: 0.3           # velocity matching shapes a walking gait
  carry:
    lift: 0.05           # m the box must rise off its support, both hands on it, to count as grasped
    lift_target: 0.25    # m of lift that earns the full lift term
    carry_height: 0.1    # m of lift above which the carry and progress terms pay
    carry_speed: 1.0     # m/s of new box progress towards the target that earns the full progress term
    rest_speed: 0.1      # m/s, the box counts as resting below this speed
    tol: 0.20            # m, transport success radius (TokenHSI)
    max_push: 0.3        # m a grasped box may slide on a support without both hands (a push): more fails
    max_kick: 1.0        # m the box may travel before a grasp (a kick): more fails; reaching may nudge it
    drop_radius: 0.5     # m, a grasped box back on a support without both hands farther from the target is dropped
    near_box: 0.7        # m (XY, pelvis to box) within which the hands term pays (TokenHSI)
    approach_speed: 1.0  # m/s, approach-speed kernel target towards the box
    hands_k: 5.0         # 1/m^2, hands kernel exp(-k d^2) on the hands' midpoint to the box centre (TokenHSI)
    aim_k: 10.0          # 1/m^2, the sharp half of the carry kernel (XY): aiming the box at the target pays
    place_k: 2.0         # 1/m^2, the wide half of the put-down kernel (3D, box centre to its resting spot): pays from chest height
    settle_k: 10.0       # 1/m^2, its sharp half (TokenHSI's near-target kernel): the last decimetres of the lowering pay
    grasp: physical      # physical (friction holds the box) | weld (hand-box welds once both hands touch it)
    weld_release: 0.25   # m above its resting spot, within tol of the target (XY), at which a welded box is let go
    weld_open: 0.1       # m the hands may spread beyond their grasp distance before a welded box is let go
    weld_reach: 0.0      # m, both wrists this close to the box's surface also start the weld; 0: touch only
    weights: {walk: 0.05, approach: 0.05, hands: 0.1, lift: 0.05, carry: 0.2, progress: 0.3, place: 0.25}  # rewards.md
  climb:
    height_frac: 0.75    # pelvis at top + 0.75 x standing pelvis height for success
    hold_s: 0.5          # s the climb test must hold
    approach_speed: 1.0  # m/s, approach-speed kernel target towards the climb target
    progress_speed: 0.5  # m/s of new pelvis progress towards the goal that earns the full progress term
    crawl_fails: true    # a body other than the feet touching the target ends the attempt
    weights: {approach: 0.2, reach: 0.5, feet: 0.3, stand: 0.3, progress: 0.2}   # docs/design/rewards.md
  sit:
    band: [0.0, 0.25]    # m above the seat surface the pelvis must be (its capsule radius is 0.09)
    margin: 0.02         # m, the pelvis must be this far inside the seat footprint
    hold_s: 0.5          # s the sit test must hold
    approach_speed: 1.0  # m/s, approach-speed kernel target while far from the seat
    weights: {reach: 0.7, approach: 0.3}   # TokenHSI's sit weights
reward:
  task: 1.0              # weight of the plan-progress reward (k + r_k) / K
  alive: 0.3             # per step while the episode runs: surviving a fresh start pays (docs/design/rewards.md)
  subtask_bonus: 2.0     # one-off reward when a subtask succeeds
  completion_bonus: 5.0  # one-off reward when the whole plan succeeds
  success_gamma: ${algo.gamma}  # completion also pays task / (1 - gamma) (docs/design/rewards.md)
  energy: 1.0e-6         # x sum |tau qdot| (W): ~10 % of the task reward under random actions
  action_rate: 0.002     # x |a_t - a_{t-1}|^2: smooth PD targets
  joint_limit: 0.1       # x sum of normalised excess beyond joint_limit_frac of each range
  joint_limit_frac: 0.9  # start penalising at 90 % of the range
  upright: 0.2           # x (pelvis up . world up - 1): keep the trunk upright
  only_positive: false   # true: a step's total reward is clipped at 0, so an early fall never pays (legged_gym)
reset:
  joint_noise: 0.05      # rad std of joint-angle noise around the standing pose
  yaw_noise: 0.3         # rad std of heading noise
  vel_noise: 0.1         # m/s std of the root's initial velocity
  lift: 0.02             # m the root starts above its standing height: nothing starts inside the floor
  start_weight_floor: 0.1     # every subtask keeps some probability of being the start
  first_subtask_bonus: 0.5    # extra weight on starting at the beginning of the plan
  carry_phases: {approach: 0.3, at_box: 0.2, reach: 0.1, held: 0.25, at_target: 0.15, put_down: 0.0}  # where Carry starts (training only)
