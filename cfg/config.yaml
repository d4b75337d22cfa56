# ALAS training entry point: python -m alas.train task=follow model=mlp [key=value ...]
# Top-level keys are typed by alas.config.TrainConfig: unknown keys and wrong types fail at parse time.
defaults:
  - train_schema
  - task: lh1
  - model: mlp
  - algo: ppo
  - stages: default    # three-stage protocol of the ALAS models (cfg/stages/default.yaml); others ignore it
  - sim: default
  - scene: procedural  # procedural room (default) | front3d: an imported house (cfg/scene/front3d.yaml)
  - prior: none        # motion prior: none | amp, the adversarial motion prior on motion clips (cfg/prior/amp.yaml)
  - _self_
  - override hydra/job_logging: stdout  # console only: no <job>.log file in the working directory

seed: 0                # base seed; rank r of a multi-GPU run uses seed + r
num_envs: null         # null: sim.num_envs_gpu on cuda, sim.num_envs_cpu on cpu
device: auto           # auto | cpu | cuda | cuda:K (auto = cuda:0 when a GPU is visible)
max_iterations: null   # caps the total PPO iteration count (task.iterations), for smoke runs
time_limit_s: null     # s of wall clock from process start: checkpoint and exit 0 after the iteration crossing it
train_budget_s: null   # s of training (rollout + update) summed over resumed chunks; null: no limit
run_dir: null          # null: runs/<run>, else the resumed checkpoint's run dir, else runs/<task>_<model>_<time>
resume: null           # path of a checkpoint (model_<it>.pt, or a slim resume file) to continue from
init_from: null        # an export or checkpoint whose actor starts a fresh run (alas/algos/warm_start.py)
run: null              # a run name: one command continues it until done (alas/train.py: named runs)
resume_dir: data/resume  # folder of the named runs' slim resume files
save_interval: 50      # iterations between checkpoints (a final one is always written)
log_interval: 1        # iterations between console tables (TensorBoard gets every iteration)
symmetry: false        # left-right mirror augmentation through rsl_rl's symmetry extension (algo.symmetry)
matmul_precision: highest  # torch float32 matmuls: highest (fp32) | high (TF32: faster, ~1e-3 relative) | medium
compile: null          # null: eager | a torch.compile backend (inductor) for the ALAS trunk

hydra:
  run:
    dir: .             # the run directory is ours (run_dir); Hydra must not create outputs/
  output_subdir: null  # no .hydra/ folder; the resolved config goes to <run_dir>/config.yaml
  job:
    chdir: false
