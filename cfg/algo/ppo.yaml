# rsl_rl 5.5.1 PPO; typed by alas.config.PpoConfig. Runner keys first, then PPO constructor arguments.
defaults:
  - ppo_schema
  - _self_

class_name: alas.algos.ppo:PPO    # rsl_rl PPO + extra_losses hook (identical updates without extra terms)
num_steps_per_env: 24             # rollout length: 24 x 4096 worlds ~ 100k samples per update, GAE horizon ~0.5 s
init_at_random_ep_len: true       # desynchronise episode ends across worlds so resets don't arrive in waves
check_for_nan: false              # the simulator resets diverged worlds itself; this check costs a host sync per step
num_learning_epochs: 5            # passes over each rollout; more overfits the stale batch
num_mini_batches: 4               # ~25k samples per gradient step at 4096 worlds
learning_rate: 1.0e-3             # starting step size; the adaptive schedule takes over
schedule: adaptive                # scale the LR to keep the policy KL near desired_kl
desired_kl: 0.01                  # trust-region size per update; standard for locomotion PPO
gamma: 0.99                       # ~100-step (3.3 s at 30 Hz) credit horizon
lam: 0.95                         # GAE bias/variance trade-off
clip_param: 0.2                   # PPO ratio clip (also the value clip)
use_clipped_value_loss: true      # keeps the critic from jumping on a single noisy batch
entropy_coef: 0.005               # entropy bonus on the Gaussian policy (docs/design/rewards.md)
value_loss_coef: 1.0              # critic and actor share one optimiser step
max_grad_norm: 1.0                # clip exploding gradients from rare large advantages
normalize_advantage_per_mini_batch: false  # normalise advantages once per rollout (lower variance)
use_mixed_precision: false        # bf16 autocast of the ALAS / TokenHSI trunks (heads, values and MLPs stay fp32)
teacher:                          # bootstrap from an exported policy while PPO starts (alas/algos/teacher.py)
  mode: kickstart                 # kickstart: imitation term added to PPO's loss | distill: DAgger updates, then PPO
  path: null                      # an inference export every observation imitates; null: none
  skills:                         # per skill: an export for the rows of that skill (LH plans from skill experts)
    follow: null
    carry: null
    climb: null
    sit: null
  weight: 1.0                     # weight of mean (mu - a_teacher)^2 (kickstart: at the first update)
  iterations: 200                 # updates of the bootstrap (kickstart: weight falls linearly to 0); PPO alone after
symmetry:                         # used only when the top-level symmetry=true
  use_data_augmentation: true     # train on mirrored samples too (doubles the mini-batch)
  use_mirror_loss: false          # augmentation alone already symmetrises the policy
  mirror_loss_coeff: 0.0          # weight of the mirror loss when use_mirror_loss is on
