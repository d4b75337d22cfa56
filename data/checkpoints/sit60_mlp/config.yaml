task:
  name: sit
  plan:
  - sit
  episode_s: 10.0
  iterations: 3000
  action_scale: 0.3
  action_clip: 9.0
  mid_plan_resets: true
  train_subtasks: null
  curriculum_start: 1.0
  curriculum: null
  obs:
    history: 8
    waypoints: 10
    waypoint_spacing: 0.5
    height_grid: 7
    height_spacing: 0.25
    plan_progress: false
  layout:
    pool_size: 512
    path_dt: 0.1
    path_points: 160
    follow_speed:
    - 0.5
    - 1.5
    follow_duration: 8.0
    max_turn_rate: 2.0
    ramp_s: 1.0
    clearance: 0.45
    wall_margin: 0.6
    carry_raised: 0.5
    carry_raised_height:
    - 0.0
    - 1.0
    carry_raised_top: 1.2
  subtask_time_s:
    follow: 20.0
    carry: 20.0
    climb: 10.0
    sit: 10.0
  skills:
    follow:
      tube: 0.3
      max_dev: 1.0
      slack_s: 2.0
      k_pos: 2.0
      k_vel: 1.0
      w_pos: 0.7
      w_vel: 0.3
    carry:
      lift: 0.05
      lift_target: 0.25
      rest_speed: 0.1
      tol: 0.2
      max_push: 0.3
      max_kick: 1.0
      drop_radius: 0.5
      carry_height: 0.1
      carry_speed: 1.0
      near_box: 0.7
      approach_speed: 1.0
      hands_k: 5.0
      place_k: 2.0
      grasp: physical
      weld_release: 0.25
      weld_open: 0.1
      weld_reach: 0.0
      weights:
        walk: 0.05
        approach: 0.05
        hands: 0.1
        lift: 0.05
        carry: 0.2
        progress: 0.3
        place: 0.25
    climb:
      height_frac: 0.75
      hold_s: 0.5
      approach_speed: 1.0
      progress_speed: 0.5
      crawl_fails: true
      weights:
        approach: 0.2
        reach: 0.5
        feet: 0.3
        stand: 0.3
        progress: 0.2
    sit:
      band:
      - 0.0
      - 0.25
      margin: 0.02
      hold_s: 0.5
      approach_speed: 1.0
      weights:
        reach: 0.7
        approach: 0.3
  reward:
    task: 1.0
    alive: 0.3
    subtask_bonus: 2.0
    completion_bonus: 5.0
    success_gamma: 0.99
    energy: 1.0e-06
    action_rate: 0.002
    joint_limit: 0.1
    joint_limit_frac: 0.9
    upright: 0.2
    only_positive: false
  reset:
    joint_noise: 0.05
    yaw_noise: 0.3
    vel_noise: 0.1
    lift: 0.02
    start_weight_floor: 0.1
    first_subtask_bonus: 0.5
    carry_phases:
      approach: 0.4
      at_box: 0.2
      held: 0.25
      at_target: 0.15
model:
  name: mlp
  obs_groups:
    actor:
    - self
    - env
    critic:
    - self
    - env
    - critic
  activation: elu
  obs_normalization: true
  init_std: 0.5
  critic: privileged
  hidden_dims:
  - 512
  - 256
  - 128
  window: current
algo:
  class_name: alas.algos.ppo:PPO
  num_steps_per_env: 24
  init_at_random_ep_len: true
  check_for_nan: false
  num_learning_epochs: 5
  num_mini_batches: 4
  learning_rate: 0.001
  schedule: adaptive
  desired_kl: 0.01
  gamma: 0.99
  lam: 0.95
  clip_param: 0.2
  use_clipped_value_loss: true
  entropy_coef: 0.005
  value_loss_coef: 1.0
  max_grad_norm: 1.0
  normalize_advantage_per_mini_batch: false
  use_mixed_precision: false
  teacher:
    mode: kickstart
    path: null
    skills:
      follow: null
      carry: null
      climb: null
      sit: null
    weight: 1.0
    iterations: 200
  symmetry:
    use_data_augmentation: true
    use_mirror_loss: false
    mirror_loss_coeff: 0.0
stages:
  enabled: true
  iterations:
  - 1000
  - 3000
  - 6000
  policy_init: ppo
  freeze_normalizers:
  - 2
  - 3
  pretrain:
    data: on_policy
    env_recon: 1.0
    env_delta: 1.0
    self_pred: 1.0
    self_recon: 1.0
    target: stop_grad
    ema_decay: 0.9
    variance: 1.0
    variance_target: 0.2
    covariance: 0.04
    offline_rollouts: 4
    offline_epochs: 5
    offline_mini_batches: 4
    offline_learning_rate: 0.001
    learning_rate: 0.001
    recon_weighting: error
  mutual_info: 0.01
  mi_shrinkage: 0.1
  fusion_quality: 0.1
  preserve_env: 0.001
  preserve_self: 0.001
  diversity: cosine
  diversity_weight: 0.01
sim:
  num_envs_gpu: 4096
  num_envs_cpu: 4
  iterations_cpu: 5
  timestep: 0.016666666666666666
  decimation: 2
  nconmax: 48
  njmax: 256
  cone: elliptic
  impratio: 10.0
  iterations: 10
  ls_iterations: 20
  qacc_smooth: false
  contact_forces: false
  self_collision: true
  pd_natural_freq: 5.0
  joint_damping_frac: null
  unstable_qvel: 500.0
  use_cuda_graph: true
  compile_env: null
  env_kernels: true
scene:
  name: procedural
prior:
  name: none
seed: 0
num_envs: null
device: auto
max_iterations: null
time_limit_s: 455.0
train_budget_s: null
run_dir: runs/sit60
resume: null
init_from: null
run: sit60
resume_dir: /root/out
save_interval: 50
log_interval: 1
symmetry: false
matmul_precision: highest
compile: null
