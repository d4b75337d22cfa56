# Three-stage ALAS protocol (paper Sec. 3.4); typed by alas.config.StagesConfig. Used for ALAS models only
# (alas, alas_a1, alas_a2, alas_a3); mlp / tokenhsi ignore it. A weight of 0 switches its term off entirely.
defaults:
  - stages_schema
  - _self_

enabled: true                   # false: ALAS trains single-stage PPO (algo.class_name) like the baselines
iterations: [1000, 3000, 6000]  # per-stage budgets; their sum (the paper's 10k) replaces task.iterations
policy_init: ppo                # ppo: the paper | distill: stage 2 opens with algo.teacher's distillation updates
freeze_normalizers: [2, 3]      # stages with frozen actor obs normalisers: encoders and theta* fit stage-1 stats

pretrain:                       # stage 1: encoders learn from L_env / L_self only; the rest from PPO
  data: on_policy               # on_policy: on every PPO mini-batch | offline: encoder epochs on the last rollouts
  env_recon: 1.0                # L_env weight (MSE on the normalised env window, ~1 at init)
  env_delta: 1.0                # not in the paper: env tokens also decode their frame's change (docs/design/stages.md)
  self_pred: 1.0                # L_self weight (MSE of f_pred(z_self) against the next window's latent)
  self_recon: 1.0               # not in the paper: self decoder MSE on the self window (docs/design/stages.md)
  target: stop_grad             # L_self target encoder: stop_grad (online, snapshot per update) | ema
  ema_decay: 0.9                # per PPO update (iteration): ~10-iteration horizon for the EMA target
  variance: 1.0                 # VICReg variance hinge on z_self: without it a constant encoder minimises L_self
  variance_target: 0.2          # std per z_self dimension of the variance hinge (docs/design/stages.md)
  covariance: 0.04              # VICReg covariance term (its 1:25 ratio to variance): spreads info over dims
  offline_rollouts: 4           # offline: last stage-1 rollouts kept; each costs one rollout of obs memory
  offline_epochs: 5             # offline: passes over the buffer, as PPO's num_learning_epochs
  offline_mini_batches: 4       # offline: mini-batches per rollout, as PPO's num_mini_batches
  offline_learning_rate: 1.0e-3  # offline: Adam step size of the encoder-only optimiser (PPO's starting LR)
  learning_rate: 1.0e-3         # on_policy: encoders' Adam step in stage 1 (null: PPO's KL-adaptive one)
  recon_weighting: error        # feature: plain MSE (the paper) | field: fields alike | error: by share of the error

mutual_info: 0.01               # lambda_d on I(z_env, z_self), stages 2-3: I is a few nats, the term ~0.05 < PPO's
mi_shrinkage: 0.1               # correlation shrinkage of the Gaussian MI: finite log-dets on small batches
fusion_quality: 0.1             # lambda_q (stage 2) on normalised ||f_cross - sg(f_env + f_self)||^2 + lambda_d I
preserve_env: 1.0e-3            # lambda_1, R1 = ||theta_env - theta_env*||^2 (stage 3): L2-SP-sized, ~50k weights
preserve_self: 1.0e-3           # lambda_2, R2 = ||theta_self - theta_self*||^2 (stage 3): ~80k weights, as R1
diversity: cosine               # R3 (stage 3): cosine (squared cos of f_cross/f_gate/f_moe) | as_written | off
diversity_weight: 0.01          # lambda_3: a nudge; as_written's sign would make the fusion outputs identical
