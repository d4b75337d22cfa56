"""Shrink a resume checkpoint so that it can be committed and continued in a later session.

    python tools/slim_checkpoint.py runs/gpu_job/model_596.pt data/resume/follow_alas.pt

Drops the optimizer's state (Adam's moments, two thirds of an ALAS checkpoint) and keeps everything else
(:func:`alas.algos.checkpoint.slim_checkpoint`). Continue with ``resume=`` (or ``ALAS_RESUME=`` for
``tools/gpu_job.sh``): the run goes on from the same weights, iteration, stage and learning rate, with Adam's
moments restarting at zero.
"""

from __future__ import annotations

import argparse
import os


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", help="a resume checkpoint (model_<iteration>.pt)")
    p.add_argument("dst", help="where to write the slim checkpoint")
    a = p.parse_args(argv)
    from alas.algos.checkpoint import slim_checkpoint

    size = slim_checkpoint(a.src, a.dst)
    print(f"{a.src}: {os.path.getsize(a.src) / 2**20:.1f} MiB -> {a.dst}: {size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
