"""The recorded visual state of one simulated world, and its npz file format.

A ``Recording`` holds one entry per control step: the humanoid's ``qpos``,
the furniture's mocap poses and any model fields that were randomised per
world (object sizes, ...). It has no MuJoCo dependency; ``alas.eval.render``
replays it in a model built from the scene's MJCF.

File: one compressed npz with a JSON ``header`` (format version, fps, subtask
names, task, provenance), the ``qpos``/``subtask``/``mocap_*`` arrays and one
``model.<field>`` array per model field override.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
NO_SUBTASK = -1  # ``Recording.subtask`` value of a frame outside any subtask
MODEL_PREFIX = "model."  # npz key prefix of per-world model field overrides


class RecordingError(ValueError):
    """An invalid or incomplete recording; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass
class Recording:
    """The visual state of one world over an episode, one entry per control step.

    Shapes (F frames): ``qpos`` (F, nq) float32 (the model's generalized
    coordinates, metres / unit quaternions / radians); ``mocap_pos``
    (F, nmocap, 3) float32 metres and ``mocap_quat`` (F, nmocap, 4) float32
    (w, x, y, z) in the world frame, or None for a scene without mocap bodies;
    ``subtask`` (F,) int32 index into ``subtask_names`` (``NO_SUBTASK`` = none).
    ``model_fields`` maps an ``MjModel`` attribute name (e.g. ``"geom_size"``)
    to this world's full array for it, shaped like the model's attribute.
    ``fps`` is the control rate (frames per second of simulated time);
    ``checkpoint``, ``seed`` and ``world`` say where the rollout came from.
    """

    qpos: np.ndarray
    subtask: np.ndarray
    subtask_names: list[str]
    task: str = ""
    fps: float = 30.0
    mocap_pos: np.ndarray | None = None
    mocap_quat: np.ndarray | None = None
    model_fields: dict[str, np.ndarray] = field(default_factory=dict)
    checkpoint: str = ""
    seed: int | None = None
    world: int = 0

    def __post_init__(self):
        self.qpos = np.asarray(self.qpos, dtype=np.float32)
        if self.qpos.ndim != 2 or self.qpos.shape[0] == 0:
            raise RecordingError("qpos", f"expected shape (F, nq) with F >= 1, got {self.qpos.shape}")
        n = self.qpos.shape[0]
        self.subtask = np.asarray(self.subtask, dtype=np.int32)
        self.subtask_names = [str(s) for s in self.subtask_names]
        if self.subtask.shape != (n,):
            raise RecordingError("subtask", f"expected shape ({n},), got {self.subtask.shape}")
        if np.any(self.subtask < NO_SUBTASK) or np.any(self.subtask >= len(self.subtask_names)):
            raise RecordingError(
                "subtask",
                f"indices must lie in [{NO_SUBTASK}, {len(self.subtask_names)}) (subtask_names={self.subtask_names})",
            )
        if not (self.fps > 0):
            raise RecordingError("fps", f"must be positive, got {self.fps}")
        self.fps = float(self.fps)
        self.mocap_pos = _mocap_array("mocap_pos", self.mocap_pos, n, 3)
        self.mocap_quat = _mocap_array("mocap_quat", self.mocap_quat, n, 4)
        self.model_fields = {str(k): np.asarray(v) for k, v in self.model_fields.items()}

    @property
    def num_frames(self) -> int:
        return self.qpos.shape[0]

    def label(self, i: int) -> str:
        """The subtask name of frame ``i`` ("-" outside any subtask)."""
        k = int(self.subtask[i])
        return "-" if k == NO_SUBTASK else self.subtask_names[k]

    def save(self, path: str | Path) -> Path:
        """Write a compressed npz at exactly ``path`` (no suffix is appended)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        header = {
            "format_version": FORMAT_VERSION,
            "fps": self.fps,
            "subtask_names": self.subtask_names,
            "task": self.task,
            "checkpoint": self.checkpoint,
            "seed": self.seed,
            "world": self.world,
        }
        arrays = {"header": np.array(json.dumps(header)), "qpos": self.qpos, "subtask": self.subtask}
        if self.mocap_pos is not None:
            arrays["mocap_pos"] = self.mocap_pos
        if self.mocap_quat is not None:
            arrays["mocap_quat"] = self.mocap_quat
        arrays.update({MODEL_PREFIX + k: v for k, v in self.model_fields.items()})
        with open(path, "wb") as f:
            np.savez_compressed(f, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        """Read a recording written by ``save``; ``RecordingError`` names a missing/invalid field."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"recording {path} does not exist")
        try:
            npz = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise RecordingError("file", f"{path} is not a Recording npz ({e})") from e
        with npz:
            arrays = {k: npz[k] for k in npz.files}
        header = _load_header(path, arrays)
        for key in ("qpos", "subtask"):
            if key not in arrays:
                raise RecordingError(key, f"{path} has no '{key}' array (has {sorted(arrays)})")
        return cls(
            qpos=arrays["qpos"],
            subtask=arrays["subtask"],
            subtask_names=header["subtask_names"],
            task=header["task"],
            fps=header["fps"],
            mocap_pos=arrays.get("mocap_pos"),
            mocap_quat=arrays.get("mocap_quat"),
            model_fields={k[len(MODEL_PREFIX) :]: v for k, v in arrays.items() if k.startswith(MODEL_PREFIX)},
            checkpoint=header.get("checkpoint", ""),
            seed=header.get("seed"),
            world=header.get("world", 0),
        )


def _mocap_array(name: str, a, n: int, width: int) -> np.ndarray | None:
    """``a`` as float32 (n, nmocap, width), or None."""
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float32)
    if a.ndim != 3 or a.shape[0] != n or a.shape[2] != width:
        raise RecordingError(name, f"expected shape ({n}, nmocap, {width}), got {a.shape}")
    return a


def _load_header(path: Path, arrays: dict[str, np.ndarray]) -> dict:
    """The parsed JSON header of a recording npz, checked for the required keys and version."""
    if "header" not in arrays:
        raise RecordingError("header", f"{path} has no 'header' entry (has {sorted(arrays)})")
    try:
        header = json.loads(str(arrays["header"]))
    except json.JSONDecodeError as e:
        raise RecordingError("header", f"{path}: header is not JSON ({e})") from e
    for key in ("format_version", "fps", "subtask_names", "task"):
        if key not in header:
            raise RecordingError(key, f"{path}: header lacks '{key}' (has {sorted(header)})")
    if header["format_version"] > FORMAT_VERSION:
        raise RecordingError(
            "format_version", f"{path} has version {header['format_version']}, this code reads <= {FORMAT_VERSION}"
        )
    return header
