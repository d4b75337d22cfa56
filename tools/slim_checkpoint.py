"""Write the slim resume file of a training checkpoint: small enough to keep in git or copy between machines.

    python tools/slim_checkpoint.py runs/follow_alas/model_596.pt data/resume/follow_alas.pt

Drops the optimizer's state (Adam's moments) and stores the weights in fp16; normalisers, iteration, stage, curriculum
and config stay exact (:func:`alas.algos.checkpoint.slim_state`): 1.2 MiB for the MLP, 2.8 MiB for ALAS at the
default sizes. Continue with ``python -m alas.train resume=<file>``, or name it ``<resume_dir>/<run>.pt`` for
``run=<run>``: the run goes on from the same weights (to fp16 precision), iteration, stage and learning rate, with
Adam's moments restarting at zero. Runs trained with ``run=<name>`` keep such a file up to date themselves.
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
