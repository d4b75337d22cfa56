"""Write the inference export of a training checkpoint, with its training config beside it.

    python tools/export_policy.py runs/skills_sit/model_364.pt data/checkpoints/sit_mlp_it364/policy_inference.pt

The same file ``alas.train`` writes at the end of a run (``policy_inference.pt``: fp16 weights, fp32 normalisers,
:func:`alas.algos.export.export_checkpoint`), made from any ``model_<iteration>.pt``: e.g. an intermediate
checkpoint of a run, or the last one of a run that was killed before its end.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", help="a training checkpoint (model_<iteration>.pt)")
    p.add_argument("dst", help="where to write the export (config.yaml goes beside it)")
    a = p.parse_args(argv)
    from alas.algos.export import export_checkpoint

    size = export_checkpoint(a.src, a.dst)
    print(f"{a.src} -> {a.dst} ({size / 2**20:.2f} MiB) and {Path(a.dst).parent / 'config.yaml'}")


if __name__ == "__main__":
    main()
