# ALAS ablation A1 'w/o env branch' (paper ablation on LH3): alas.yaml with a single self stream.
defaults:
  - alas                        # every width and reason as in the full model
  - _self_                      # this file's keys override alas.yaml's
name: alas_a1                   # model name given to alas.models.build_model_cfg
branches: self                  # env obs concatenated into the self-encoder input
fusion: none                    # single stream: nothing to fuse
