# ALAS ablation A2 'w/o self branch' (paper ablation on LH3): alas.yaml with a single env stream.
defaults:
  - alas                        # every width and reason as in the full model
  - _self_                      # this file's keys override alas.yaml's
name: alas_a2                   # model name given to alas.models.build_model_cfg
branches: env                   # self obs concatenated into the env-encoder input
fusion: none                    # single stream: nothing to fuse
