# ALAS ablation A3 'concat fusion' (paper ablation on LH3): alas.yaml with the adaptive fusion replaced.
defaults:
  - alas                        # every width and reason as in the full model
  - _self_                      # this file's keys override alas.yaml's
name: alas_a3                   # model name given to alas.models.build_model_cfg
branches: dual                  # both streams, as the full model
fusion: concat                  # Linear([f_env; f_self]) instead of cross-attention + gate + MoE
