# TokenHSI-style transformer baseline: self token (current frame) + one env token per frame + read-out token.
# Passed as a flat dict to alas.models.build_model_cfg(name, cfg).
defaults:
  - tokenhsi_schema                  # key names and types: alas.config.TokenHsiConfig
  - _self_                      # this file's values

name: tokenhsi                  # model name given to alas.models.build_model_cfg
obs_groups:                     # rsl_rl observation sets (popped by the trainer, not a model kwarg)
  actor: [self, env]            # the policy sees only what a deployed character could sense
  critic: [self, env, critic]   # the critic adds privileged current-frame state
d_model: 128                    # same token width as ALAS, for a like-for-like comparison
tokenizer_hidden_dims: [256]    # one hidden layer per tokenizer MLP (self and env)
transformer_layers: 3           # a bit deeper than ALAS's 2 layers: no encoders before the transformer; ~0.77M params
transformer_heads: 4            # 32-d heads
transformer_ff_dim: 512         # 4 x d_model, the standard transformer ratio
dropout: 0.0                    # dropout makes rollout (eval) and update (train) policies differ under PPO
head_hidden_dims: [256, 128]    # same policy MLP as ALAS
activation: elu                 # rsl_rl default
attention: sdpa                 # sdpa: PyTorch's fused kernels | math: batched matmuls and softmax
obs_normalization: true         # per-group running mean/std (shared across time)
init_std: 0.5                   # same as mlp.yaml: rad-scale PD targets, explores without falling every step
critic: privileged              # separate MLP on the current frame of self + env + critic groups
critic_hidden_dims: [512, 256, 128]  # rsl_rl-sized value MLP on ~150-d input
