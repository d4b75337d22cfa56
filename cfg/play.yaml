# Watch a policy: python -m alas.play checkpoint=runs/x/model_10000.pt task=lh3 [num_frames=600 world=0 out=video.mp4]
# Typed by alas.play.PlayConfig: unknown keys and wrong types fail at parse time.
defaults:
  - play_schema
  - task: null         # task=<name> loads cfg/task/<name>.yaml; null: the checkpoint's training task
  - _self_
  - override hydra/job_logging: stdout

checkpoint: ???        # model_<it>.pt or policy_inference.pt (with the run's config.yaml beside it)
num_frames: 600        # control steps recorded at most (the recording also ends with the world's first attempt)
world: 0               # which world to record; held-out trial index = world (its first attempt)
num_envs: null         # null: world + 1
seed: 0                # eval seed given to make_env (same trials as alas.eval with the same seed and num_envs)
device: auto           # auto | cpu | cuda | cuda:K
out: null              # video path (.mp4, or a folder for PNG frames); null: next to the checkpoint
viewer: false          # true: MuJoCo's interactive viewer instead of a video (needs a display)
width: 640             # video size in pixels (even)
height: 480
camera: track          # track | fixed | a camera name of the scene
env_overrides: {}      # deep-merged into the checkpoint's training config before make_env

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
