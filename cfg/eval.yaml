# Evaluation: python -m alas.eval 'methods={ALAS:[runs/s0/model_10000.pt,runs/s1/model_10000.pt]}' tasks=[lh1,lh2]
# Add to a mapping with +key.NAME=VALUE (e.g. +paper_names.MLP=ALAS), change an entry with key.NAME=VALUE.
# Top-level keys are typed by alas.eval.run.EvalConfig: unknown keys and wrong types fail at parse time.
defaults:
  - eval_schema
  - _self_
  - override hydra/job_logging: stdout  # console only: no <job>.log file in the working directory

methods: null          # method name -> checkpoints, one per training seed (model_<it>.pt or policy_inference.pt)
tasks: [lh1, lh2, lh3] # cfg/task/<name>.yaml: lh1, lh2, lh3, follow, carry, climb, sit
trials_per_seed: 10    # held-out trials 0..n-1 per checkpoint and task (paper: 10 seeds x 10 = 100 per cell)
num_envs: null         # parallel worlds; null: min(trials_per_seed, max_num_envs)
max_num_envs: 1024     # cap of the default num_envs (large trial counts on a GPU)
device: auto           # auto | cpu | cuda | cuda:K (auto = cuda:0 when a GPU is visible)
seed: 0                # eval seed given to make_env (the trials are a function of it and the trial index)
name: eval_${now:%Y-%m-%d_%H-%M-%S}
out_dir: docs/results/${name}  # relative to the working directory
with_paper: true       # tables print "ours (paper)" with the paper's published value
time_cap_s: 120.0      # per-trial time cap of Time(s) (the paper's limit)
actions: mean          # mean: the deterministic action (every reported number) | sample: with the policy's noise
models:                # method -> required model type (config model.name) of its checkpoints; unlisted: any
  ALAS: alas
  TokenHSI: tokenhsi
  MLP: mlp
  A1: alas_a1
  A2: alas_a2
  A3: alas_a3
paper_names: {}        # method -> the paper's Table 1/2 column (ALAS, TokenHSI, CML, HLR, PULSE); else its own name
ablation_names:        # method -> the paper's Table 3 row (Full, A1, A2, A3); Table 3 lists only these methods
  ALAS: Full
  A1: A1
  A2: A2
  A3: A3
env_overrides: {}      # deep-merged into each checkpoint's training config before make_env (e.g. {sim: {...}})
learning_curve_tags: [Train/mean_reward, Train/mean_episode_length]  # TensorBoard scalars of learning_curves.png

hydra:
  run:
    dir: .             # outputs go to out_dir; Hydra must not create outputs/
  output_subdir: null
  job:
    chdir: false
