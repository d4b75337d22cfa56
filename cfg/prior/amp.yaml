# Adversarial motion prior (AMP, Peng et al. 2021; TokenHSI's settings), alas/algos/amp.py: a discriminator on K-frame
# windows of the humanoid's motion tells clip windows from policy ones, and its style reward joins the task reward.
# Typed by alas.config.AmpPriorConfig.
defaults:
  - amp_schema
  - _self_

name: amp
clips: bundled            # bundled (data/motions/deepmimic) | a folder of AMASS .npz files (resampled to 1 / dt)
window: 10                # K frames per discriminator sample, oldest first: 0.33 s at 30 Hz (TokenHSI)
hidden_dims: [1024, 512]  # discriminator MLP widths (AMP, TokenHSI)
activation: elu           # discriminator hidden-layer activation
learning_rate: 1.0e-4     # the discriminator's own Adam step size (fixed)
batch_size: 4096          # windows of each kind (rollout, replay, clips) per discriminator step; at most a mini-batch
grad_penalty: 5.0         # weight of E_clips |dD/dx|^2 (AMP's w_gp / 2 with w_gp = 10)
logit_reg: 0.05           # weight of the output layer's squared weights (ASE / TokenHSI)
weight_decay: 1.0e-4      # weight of all squared discriminator weights (ASE / TokenHSI)
replay_size: 100000       # policy windows of earlier rollouts kept for the discriminator (FIFO, sampled uniformly)
replay_keep: 0.1          # random fraction of each rollout's windows added to the replay buffer
task_weight: 0.5          # r = task_weight r_task + style_weight r_style (TokenHSI: 0.5 / 0.5)
style_weight: 0.5         # weight of the style reward max(0, 1 - 0.25 (D - 1)^2)
reference_starts: 0.5     # fraction of fresh Follow starts (and LH plans' first) at a clip frame; never held out
exact_resume: false       # true: full checkpoints also keep the windows and replay buffer: bit-identical resume
