# The procedural 12 x 12 m room with per-world furniture (alas/envs/scene.py, alas/envs/layouts.py). Default.
defaults:
  - procedural_schema
  - _self_

name: procedural
