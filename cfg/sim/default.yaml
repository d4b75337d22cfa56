# Physics of the batched simulator (alas.envs.sim.SimCfg), typed by alas.config.SimConfig; num_envs: top level.
defaults:
  - sim_schema
  - _self_

num_envs_gpu: 4096     # worlds per GPU: the paper's 4,096 parallel envs
num_envs_cpu: 4        # worlds on a CPU-only machine: the quick start finishes in minutes
iterations_cpu: 5      # PPO iterations on a CPU-only machine unless max_iterations is given (pipeline demo)
timestep: 0.016666666666666666  # s, 60 Hz physics (docs/design/physics_rate.md)
decimation: 2          # physics steps per control step: 30 Hz policy
nconmax: 48            # contacts per world (pooled): humanoid + box + furniture stay well below
njmax: 256             # constraint rows per world (elliptic condim-3 contacts use 3 rows each)
cone: elliptic         # elliptic friction cones: two-handed box grasps hold
impratio: 10.0         # friction/normal impedance ratio: stops boxes slipping out of the hands
iterations: 10         # Newton iterations (early exit at tolerance; docs/design/simulator.md)
ls_iterations: 20      # line-search iterations per Newton step (docs/design/simulator.md)
qacc_smooth: false     # false: Newton starts from the warm start, no unconstrained solve (docs/design/simulator.md)
contact_forces: false  # true: cfrc_ext holds the contact wrenches; nothing reads them
self_collision: true   # limbs cannot pass through each other
pd_natural_freq: 5.0   # Hz, drive armature kp / (2 pi f)^2: inside 60 Hz's explicit bound; null: the humanoid's own 10
joint_damping_frac: null  # passive hinge damping / its PD group's kd; null: the humanoid's own (none)
unstable_qvel: 500.0   # |qvel| above this (rad/s, m/s) marks a diverged world: reset and counted
use_cuda_graph: true   # one CUDA graph per control step on GPU
compile_env: null      # null: eager | a torch.compile backend (inductor) for the env's torch work after the physics
env_kernels: true      # Warp kernels for the env's maths after the physics (env_kernels.py); false: the torch reference
