# Flat MLP actor-critic: the (N, T, d) streams are flattened and concatenated (alas.models.build_model_cfg).
defaults:
  - mlp_schema                  # key names and types: alas.config.MlpConfig
  - _self_                      # this file's values

name: mlp                     # model name given to alas.models.build_model_cfg
obs_groups:                   # rsl_rl observation sets: which env groups each network reads
  actor: [self, env]          # the policy sees only what a deployed character could sense
  critic: [self, env, critic] # asymmetric critic: privileged state lowers value variance
hidden_dims: [512, 256, 128]  # capacity that fits 69-D humanoid control; tapering keeps the head small
activation: elu               # smooth, no dead units; rsl_rl default for locomotion
obs_normalization: true       # running mean/std per input: positions and velocities differ by orders of magnitude
init_std: 0.5                 # action noise (rad-scale PD targets) that explores without falling every step
window: current               # the current frame only (it holds velocities); flatten: all T frames
critic: privileged            # critic MLP on the current frame of self + env + critic, for the same reason
