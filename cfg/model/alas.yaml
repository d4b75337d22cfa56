# ALAS (paper Sec. 3). The paper gives no widths: every value below is our choice, with its reason.
# Passed as a flat dict to alas.models.build_model_cfg(name, cfg).
defaults:
  - alas_schema                  # key names and types: alas.config.AlasModelConfig
  - _self_                      # this file's values

name: alas                      # model name given to alas.models.build_model_cfg
obs_groups:                     # rsl_rl observation sets (popped by the trainer, not a model kwarg)
  actor: [self, env]            # the policy sees only what a deployed character could sense
  critic: [self, env, critic]   # the critic adds privileged current-frame state
branches: dual                  # both streams (alas_a1: self, alas_a2: env)
fusion: adaptive                # cross-attention + gate + MoE (alas_a3: concat)
d_model: 128                    # token width of P_env, P_self, the fusion and the transformer
conv_channels: 32               # per kernel size; 3 sizes -> 96-d z_env per time step
conv_kernel_sizes: [1, 3, 5]    # per-frame, +-1 and +-2 frame temporal context over T=8 ('same' padding)
env_attn_heads: 4               # 24-d heads over the 96-d env tokens
decoder_hidden_dims: [128]      # small decoder, so reconstruction quality has to come from z_env
env_delta_decoder_hidden_dims: [128]  # decoder of the env frame's change (stages.pretrain.env_delta); null: none
rnn_type: gru                   # bidirectional recurrent self encoder; GRU is cheaper than LSTM at equal width
rnn_impl: cudnn                 # cudnn: nn.GRU | unrolled: the same GRU step by step (fusable by torch.compile)
rnn_hidden_size: 64             # per direction -> 128-d z_self, the same width as d_model
predictor_hidden_dims: [128]    # one hidden layer for f_pred (next-step latent)
self_decoder_hidden_dims: [128] # decoder of the self window from z_self (stages.pretrain.self_recon); null: none
cross_heads: 4                  # 32-d heads for the self->env cross-attention
gate_hidden_dims: [192]         # decreasing widths 256 -> 192 -> 128 for the gate MLP (paper: decreasing units)
num_experts: 4                  # paper: 4 MoE experts
expert_hidden_dim: 128          # 256 -> 128 -> 128 per expert (~50k params each); one hidden layer
transformer_layers: 2           # only T + 1 = 9 tokens: depth 2 suffices and keeps PPO steps cheap
transformer_heads: 4            # 32-d heads
transformer_ff_dim: 256         # 2 x d_model feed-forward
dropout: 0.0                    # dropout makes rollout (eval) and update (train) policies differ under PPO
input_skip: true                # not in the paper: tokens add a linear map of their frame (docs/design/stages.md)
readout: cls                    # cls: a prepended learned token | last: the current frame's token
head_hidden_dims: [256, 128]    # policy MLP on the 128-d read-out to the 69 actions
activation: elu                 # rsl_rl default
attention: sdpa                 # sdpa: PyTorch's fused kernels | math: two batched matmuls + softmax
obs_normalization: true         # per-group running mean/std (shared across time): obs groups mix metres, rad, rad/s
init_std: 0.5                   # same as mlp.yaml: rad-scale PD targets, explores without falling every step
critic: privileged              # privileged: an MLP critic | shared: the paper's value head (docs/design/stages.md)
critic_hidden_dims: [512, 256, 128]  # the mlp / tokenhsi critic, so the methods differ in the actor only
