"""Import a 3D-FRONT house (+ 3D-FUTURE models) into an ALAS scene folder.

Writes ``OUT/scene.json`` and world-frame (Z-up, metres) convex OBJ pieces under ``OUT/pieces``;
decompositions are cached in ``OUT/cache`` (or ``--cache``) so re-imports are fast.

    python tools/import_3dfront.py --house HOUSE.json --models 3D-FUTURE-model/ --out DIR \
        [--room ID] [--decompose coacd|hull] [--strict]
"""

from __future__ import annotations

import argparse
import sys

from alas.scenes.front3d import DECOMPOSE_METHODS, Front3DError, import_house


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--house", required=True, help="3D-FRONT house JSON")
    p.add_argument("--models", required=True, help="3D-FUTURE-model folder (<jid>/raw_model.obj, model_info.json)")
    p.add_argument("--out", required=True, help="output scene folder")
    p.add_argument("--room", default=None, help="room instanceid (default: all rooms)")
    p.add_argument(
        "--decompose",
        choices=DECOMPOSE_METHODS,
        default="coacd",
        help="convex decomposition (coacd falls back to hull when not installed)",
    )
    p.add_argument("--strict", action="store_true", help="error on missing model folders/OBJs instead of skipping them")
    p.add_argument("--cache", default=None, help="decomposition cache folder (default: OUT/cache)")
    args = p.parse_args(argv)
    try:
        summary = import_house(
            args.house,
            args.models,
            args.out,
            room_id=args.room,
            decompose=args.decompose,
            strict=args.strict,
            cache_dir=args.cache,
        )
    except Front3DError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(summary.format())
    return 0


if __name__ == "__main__":
    sys.exit(main())
