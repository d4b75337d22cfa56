# Physics of the batched simulator (alas.envs.sim.SimCfg); typed by alas.config.SimConfig. num_envs comes from the top level.
defaults:
  - sim_schema
  - _self_

num_envs_gpu: 4096     # worlds per GPU: the paper's 4,096 parallel envs
num_envs_cpu: 4        # worlds on a CPU-only machine: the quick start finishes in minutes
iterations_cpu: 5      # PPO iterations on a CPU-only machine unless max_iterations is given (pipeline demo)
timestep: 0.008333333333333333  # s, 120 Hz physics (hsi_facts section 3)
decimation: 4          # physics steps per control step: 30 Hz policy
nconmax: 48            # contacts per world (pooled): humanoid + box + furniture stay well below
njmax: 256             # constraint rows per world (elliptic condim-3 contacts use 3 rows each)
cone: elliptic         # elliptic friction cones: two-handed box grasps hold
impratio: 10.0         # friction/normal impedance ratio: stops boxes slipping out of the hands
iterations: 10         # Newton iterations (early exit at tolerance); 10 suffice for PD humanoids
ls_iterations: 20      # line-search iterations per Newton step; 5 was 1.01x physics, 0.98x env steps/s on an H100 (session 30, within the run's spread): no gain
qacc_smooth: false     # false skips qacc_smooth and the factorisation of M each substep (mujoco_warp's experimental run_qacc_smooth=False; Newton starts from the warm start): the same physics to float32 rounding, 1.12x env steps/s on an H100 (session 30)
contact_forces: false  # true: cfrc_ext holds the last substep's contact wrenches (rne_postconstraint); no observation, reward or fall test reads them; true was 1.00x physics, 0.97x env steps/s on an H100 (session 30, within the run's spread)
self_collision: true   # limbs cannot pass through each other (hsi_facts section 2); false drops 235 of LH1's 734 geom pairs, ~1 of 21 constraint rows per world (docs/measurements.md); false is 1.03x env steps/s on an H100 (session 30), not worth the physics
unstable_qvel: 500.0   # |qvel| above this (rad/s, m/s) marks a diverged world: reset and counted
use_cuda_graph: true   # one CUDA graph per control step on GPU
compile_env: null      # null: eager | a torch.compile backend (inductor) for the env's torch work after the physics (~920 ops per step); 1.02x env steps/s at sim.iterations=5 on an H100 (docs/measurements.md, session 9)
