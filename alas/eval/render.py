"""Offscreen rendering of recorded rollouts to MP4, with the current subtask drawn on each frame.

A ``Recording`` holds the state of ONE simulated world per control step: the
humanoid's ``qpos``, the furniture's mocap poses and any model fields that
were randomised per world (object sizes, ...). ``render_mp4`` replays it in
plain MuJoCo (no physics: ``mj_forward`` per frame) and renders with
``mujoco.Renderer``.

GL backend: MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when ``mujoco``
is FIRST imported in the process; later changes have no effect. Headless
machines need ``egl`` (NVIDIA GPU) or ``osmesa`` (CPU; Debian ``libosmesa6``,
see ``tools/setup_render.sh``). ``configure_gl_env()`` keeps an existing
``MUJOCO_GL`` and otherwise picks ``egl`` with a GPU, else ``osmesa``; call it
before anything imports ``mujoco`` (the CLI does so first thing). This module
imports ``mujoco`` only inside functions so that importing it is safe before
that call. ``render_mp4`` raises ``RuntimeError`` with these instructions if
the context cannot be created.

Text overlay: MuJoCo's Python offscreen renderer has no text API, so the label
box is drawn into the RGB array: with Pillow's ``ImageDraw`` when Pillow is
installed, else with the 5x7 bitmap font defined below.

CLI (renders any recording; ``--viewer`` opens the interactive viewer instead)::

    python -m alas.eval.render --model-xml scene.xml --recording rec.npz --out video.mp4 \\
        [--width 640 --height 480 --camera track --max-frames N]
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import os
import shutil
import struct
import sys
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import mujoco

FORMAT_VERSION = 1
NO_SUBTASK = -1  # ``Recording.subtask`` value of a frame outside any subtask
_MODEL_PREFIX = "model."  # npz key prefix of per-world model field overrides


class RecordingError(ValueError):
    """An invalid or incomplete recording; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


# --------------------------------------------------------------------------- recording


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
            raise RecordingError("subtask", f"indices must lie in [{NO_SUBTASK}, {len(self.subtask_names)}) "
                                            f"(subtask_names={self.subtask_names})")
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
        header = {"format_version": FORMAT_VERSION, "fps": self.fps, "subtask_names": self.subtask_names,
                  "task": self.task, "checkpoint": self.checkpoint, "seed": self.seed, "world": self.world}
        arrays = {"header": np.array(json.dumps(header)), "qpos": self.qpos, "subtask": self.subtask}
        if self.mocap_pos is not None:
            arrays["mocap_pos"] = self.mocap_pos
        if self.mocap_quat is not None:
            arrays["mocap_quat"] = self.mocap_quat
        arrays.update({_MODEL_PREFIX + k: v for k, v in self.model_fields.items()})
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
        return cls(qpos=arrays["qpos"], subtask=arrays["subtask"], subtask_names=header["subtask_names"],
                   task=header["task"], fps=header["fps"], mocap_pos=arrays.get("mocap_pos"),
                   mocap_quat=arrays.get("mocap_quat"),
                   model_fields={k[len(_MODEL_PREFIX):]: v for k, v in arrays.items() if k.startswith(_MODEL_PREFIX)},
                   checkpoint=header.get("checkpoint", ""), seed=header.get("seed"), world=header.get("world", 0))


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
        raise RecordingError("format_version", f"{path} has version {header['format_version']}, "
                                               f"this code reads <= {FORMAT_VERSION}")
    return header


# --------------------------------------------------------------------------- GL backend


def choose_gl_backend() -> str:
    """``$MUJOCO_GL`` if set, else "egl" when an NVIDIA GPU is visible, else "osmesa"."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    return "egl" if (os.path.exists("/dev/nvidia0") or shutil.which("nvidia-smi")) else "osmesa"


def configure_gl_env() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM`` for egl/osmesa) unless already set; return the backend.

    Takes effect only if ``mujoco`` has not been imported yet in this process;
    warns otherwise.
    """
    backend = choose_gl_backend()
    if "mujoco" in sys.modules and os.environ.get("MUJOCO_GL") != backend:
        warnings.warn(f"mujoco was imported before configure_gl_env(); MUJOCO_GL={backend} will not take "
                      "effect in this process", stacklevel=2)
    os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def _make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """An offscreen renderer, or ``RuntimeError`` explaining how to select a working GL backend."""
    import mujoco

    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # the GL layer raises many types (mujoco.FatalError, ImportError, OpenGL errors)
        raise RuntimeError(
            f"could not create an offscreen OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {e}. "
            "Set MUJOCO_GL=egl (NVIDIA GPU) or MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa (CPU, needs Debian "
            "libosmesa6: tools/setup_render.sh) in the environment before mujoco is first imported, or call "
            "alas.eval.render.configure_gl_env() before importing mujoco") from e


# --------------------------------------------------------------------------- scene state and camera


@dataclass
class CameraCfg:
    """Free camera around the tracked body: metres, degrees, seconds.

    ``azimuth`` 150 looks at a +x-facing humanoid from its front left;
    ``smoothing_s`` is the time constant of the exponential smoothing of the
    tracked position (0 = no smoothing).
    """

    distance: float = 4.0
    elevation: float = -20.0
    azimuth: float = 150.0
    smoothing_s: float = 0.3
    track_body: str = "Pelvis"


def prepare_model(model: mujoco.MjModel, rec: Recording, width: int = 0, height: int = 0) -> mujoco.MjModel:
    """A copy of ``model`` with ``rec.model_fields`` applied and an offscreen buffer >= width x height.

    Checks that ``rec`` matches the model (nq, nmocap, field names and shapes).
    """
    if rec.qpos.shape[1] != model.nq:
        raise RecordingError("qpos", f"recording has nq={rec.qpos.shape[1]}, model has nq={model.nq}")
    for name, a in (("mocap_pos", rec.mocap_pos), ("mocap_quat", rec.mocap_quat)):
        if a is not None and a.shape[1] != model.nmocap:
            raise RecordingError(name, f"recording has {a.shape[1]} mocap bodies, model has {model.nmocap}")
    m = copy.deepcopy(model)
    for name, value in rec.model_fields.items():
        target = getattr(m, name, None)
        if not isinstance(target, np.ndarray) or target.shape != value.shape:
            want = target.shape if isinstance(target, np.ndarray) else "no such array field"
            raise RecordingError(_MODEL_PREFIX + name, f"shape {value.shape} does not match MjModel.{name} ({want})")
        target[...] = value
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    return m


def set_frame(model: mujoco.MjModel, data: mujoco.MjData, rec: Recording, i: int, forward: bool = True) -> None:
    """Write frame ``i``'s qpos/mocap into ``data``; ``mj_forward`` (or only ``mj_kinematics``)."""
    import mujoco

    data.qpos[:] = rec.qpos[i]
    if rec.mocap_pos is not None:
        data.mocap_pos[:] = rec.mocap_pos[i]
    if rec.mocap_quat is not None:
        data.mocap_quat[:] = rec.mocap_quat[i]
    (mujoco.mj_forward if forward else mujoco.mj_kinematics)(model, data)


def body_track(model: mujoco.MjModel, rec: Recording, body: str, n: int) -> np.ndarray:
    """(n, 3) world position (m) of ``body`` in the first ``n`` frames."""
    import mujoco

    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise ValueError(f"camera track body {body!r} is not in the model")
    data = mujoco.MjData(model)
    out = np.empty((n, 3))
    for i in range(n):
        set_frame(model, data, rec, i, forward=False)
        out[i] = data.xpos[bid]
    return out


def smooth(positions: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """Causal exponential smoothing of (n, 3) positions sampled every ``dt`` s, time constant ``tau`` s."""
    alpha = 1.0 if tau <= 0 else 1.0 - np.exp(-dt / tau)
    out = positions.copy()
    for i in range(1, len(out)):
        out[i] = out[i - 1] + alpha * (positions[i] - out[i - 1])
    return out


def camera_lookats(track: np.ndarray, mode: str, cfg: CameraCfg, fps: float) -> tuple[np.ndarray, float]:
    """Per-frame (n, 3) look-at points (m) and the camera distance (m) for mode "track" or "fixed".

    "track" follows the smoothed body position at ``cfg.distance``; "fixed"
    looks at the centre of the trajectory's bounding box from far enough to
    keep all of it in view (45 deg field of view).
    """
    if mode == "track":
        return smooth(track, 1.0 / fps, cfg.smoothing_s), cfg.distance
    centre = 0.5 * (track.min(axis=0) + track.max(axis=0))
    span = float(np.ptp(track[:, :2], axis=0).max())
    return np.repeat(centre[None], len(track), axis=0), max(cfg.distance, 1.2 * span + 1.0)


# --------------------------------------------------------------------------- text overlay

# 5x7 bitmap font: 7 rows per glyph, 2 hex digits per row, bit 4 = leftmost pixel.
_FONT_5X7 = {
    "A": "0E11111F111111", "B": "1E11111E11111E", "C": "0E11101010110E", "D": "1C12111111121C",
    "E": "1F10101E10101F", "F": "1F10101E101010", "G": "0E11101711110F", "H": "1111111F111111",
    "I": "0E04040404040E", "J": "0702020202120C", "K": "11121418141211", "L": "1010101010101F",
    "M": "111B1515111111", "N": "11111915131111", "O": "0E11111111110E", "P": "1E11111E101010",
    "Q": "0E11111115120D", "R": "1E11111E141211", "S": "0F10100E01011E", "T": "1F040404040404",
    "U": "1111111111110E", "V": "11111111110A04", "W": "1111111515150A",
    "X": "11110A040A1111", "Y": "1111110A040404", "Z": "1F01020408101F",
    "0": "0E11131519110E", "1": "040C040404040E", "2": "0E11010204081F",
    "3": "1F02040201110E", "4": "02060A121F0202", "5": "1F101E0101110E", "6": "0608101E11110E",
    "7": "1F010204080808", "8": "0E11110E11110E", "9": "0E11110F01020C",
    " ": "00000000000000", ".": "00000000000C0C", ",": "000000000C0408", ":": "000C0C000C0C00",
    "-": "0000001F000000", "_": "0000000000001F", "/": "00010204081000", "(": "02040808080402",
    ")": "08040202020408", "=": "00001F001F0000", "+": "0004041F040400", "%": "18190204081303",
    "!": "04040404000004", "?": "0E110102040004", "'": "0C040800000000", "#": "0A0A1F0A1F0A0A",
    "[": "0E08080808080E", "]": "0E02020202020E", "*": "0004150E150400", "<": "02040810080402",
    ">": "08040201020408",
}
_GLYPH_W, _GLYPH_H = 5, 7
_BOX_RGB = (20, 20, 20)
_TEXT_RGB = (255, 255, 255)


def _glyph(ch: str) -> np.ndarray:
    """(7, 5) bool pixels of ``ch`` (upper-cased; unknown characters draw as '?')."""
    rows = _FONT_5X7.get(ch.upper(), _FONT_5X7["?"])
    bits = [int(rows[2 * r:2 * r + 2], 16) for r in range(_GLYPH_H)]
    return np.array([[(b >> (_GLYPH_W - 1 - c)) & 1 for c in range(_GLYPH_W)] for b in bits], dtype=bool)


def bitmap_text_mask(text: str, scale: int = 1) -> np.ndarray:
    """(7*scale, 6*scale*len(text)) bool mask of ``text`` in the 5x7 font, 1 px (x scale) between glyphs."""
    cells = [np.pad(_glyph(ch), ((0, 0), (0, 1))) for ch in text] or [np.zeros((_GLYPH_H, 0), bool)]
    mask = np.concatenate(cells, axis=1)
    return np.kron(mask, np.ones((scale, scale), dtype=bool))


@functools.cache
def _have_pil() -> bool:
    """Whether Pillow with a scalable default font (Pillow >= 10.1 with FreeType) is installed."""
    try:
        from PIL import ImageDraw, ImageFont  # noqa: F401

        ImageFont.load_default(size=10)
    except (ImportError, TypeError, OSError):
        return False
    return True


def overlay_text(frame: np.ndarray, lines: list[str], scale: int = 1, font: str = "auto") -> list[tuple]:
    """Draw ``lines`` in an opaque box at the top-left of ``frame`` (H, W, 3) uint8, in place.

    ``scale``: bitmap pixel size (Pillow's font size is 10 px x scale).
    ``font``: "pil" (Pillow ImageDraw), "bitmap" (built-in 5x7 font) or "auto"
    (Pillow if installed). Returns each line's region (x0, y0, x1, y1) in
    pixels, spanning the box width, clipped to the frame.
    """
    use_pil = _have_pil() if font == "auto" else font == "pil"
    return (_overlay_pil if use_pil else _overlay_bitmap)(frame, lines, scale)


def _box_layout(frame: np.ndarray, widths: list[int], line_h: int, pad: int) -> list[tuple]:
    """Fill the box behind lines of the given pixel widths; return per-line regions clipped to the frame."""
    h, w = frame.shape[:2]
    x1 = min(w, 2 * pad + max(widths, default=0))
    regions = [(0, min(h, pad + k * line_h), x1, min(h, pad + (k + 1) * line_h)) for k in range(len(widths))]
    frame[:min(h, 2 * pad + len(widths) * line_h), :x1] = _BOX_RGB
    return regions


def _overlay_bitmap(frame: np.ndarray, lines: list[str], scale: int) -> list[tuple]:
    masks = [bitmap_text_mask(t, scale) for t in lines]
    pad, line_h = 2 * scale, (_GLYPH_H + 2) * scale
    regions = _box_layout(frame, [m.shape[1] for m in masks], line_h, pad)
    for (x0, y0, x1, y1), mask in zip(regions, masks):
        sub = mask[:y1 - y0 - scale, :x1 - pad]
        frame[y0 + scale:y0 + scale + sub.shape[0], pad:pad + sub.shape[1]][sub] = _TEXT_RGB
    return regions


def _overlay_pil(frame: np.ndarray, lines: list[str], scale: int) -> list[tuple]:
    from PIL import Image, ImageDraw, ImageFont

    pil_font = ImageFont.load_default(size=10 * scale)
    widths = [int(np.ceil(pil_font.getlength(t))) for t in lines]
    ascent, descent = pil_font.getmetrics()
    pad, line_h = 2 * scale, ascent + descent
    regions = _box_layout(frame, widths, line_h, pad)
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    for (x0, y0, x1, y1), text in zip(regions, lines):
        draw.text((pad, y0), text, fill=_TEXT_RGB, font=pil_font)
    frame[...] = np.asarray(img)
    return regions


def frame_lines(rec: Recording, i: int) -> list[str]:
    """The overlay of frame ``i``: the subtask label, then the simulated time in seconds."""
    return [rec.label(i), f"t = {i / rec.fps:.2f} s"]


# --------------------------------------------------------------------------- frame sinks


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as an 8-bit RGB PNG (no dependencies)."""
    h, w, _ = rgb.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, 3 * w)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 6))
                     + chunk(b"IEND", b""))


class _PngSink:
    """Frames as ``<dir>/frame_00000.png``, ...; ``dir`` is created."""

    def __init__(self, directory: Path):
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)
        self.count = 0

    def append(self, frame: np.ndarray) -> None:
        write_png(self.dir / f"frame_{self.count:05d}.png", frame)
        self.count += 1

    def close(self) -> None:
        pass


class _Mp4Sink:
    """H.264 MP4 through imageio-ffmpeg's bundled (or system) ffmpeg binary."""

    def __init__(self, path: Path, width: int, height: int, fps: float):
        import imageio_ffmpeg

        path.parent.mkdir(parents=True, exist_ok=True)
        self._gen = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, codec="libx264",
                                                macro_block_size=2, quality=7)
        self._gen.send(None)

    def append(self, frame: np.ndarray) -> None:
        self._gen.send(np.ascontiguousarray(frame))

    def close(self) -> None:
        self._gen.close()


def fallback_frames_dir(out_path: Path) -> Path:
    """Where the PNG frames of ``video.mp4`` go when no MP4 encoder is available: ``video_frames/``."""
    return out_path.with_name(out_path.stem + "_frames")


def _open_sink(out_path: Path, width: int, height: int, fps: float):
    """MP4 for a ``.mp4`` path (PNGs in ``<stem>_frames/`` with a warning if no encoder); PNGs for a directory."""
    if out_path.suffix == "":
        return _PngSink(out_path)
    if out_path.suffix.lower() != ".mp4":
        raise ValueError(f"output {out_path}: use a .mp4 file or a directory (no suffix) for PNG frames")
    try:
        return _Mp4Sink(out_path, width, height, fps)
    except (ImportError, RuntimeError, OSError) as e:
        fallback = fallback_frames_dir(out_path)
        warnings.warn(f"no MP4 encoder ({e}); writing PNG frames to {fallback}/ instead "
                      "(pip install imageio-ffmpeg for MP4)", stacklevel=3)
        return _PngSink(fallback)


# --------------------------------------------------------------------------- rendering


def render_mp4(model: mujoco.MjModel, rec: Recording, out_path: str | Path, width: int = 640, height: int = 480,
               camera: str = "track", max_frames: int | None = None, cam_cfg: CameraCfg | None = None) -> int:
    """Render ``rec`` at its ``fps`` to ``out_path``; return the number of frames written.

    ``out_path``: ``.mp4`` (H.264; falls back to PNGs in ``<stem>_frames/``
    with a warning when imageio-ffmpeg is missing) or a directory (PNG frames
    ``frame_00000.png`` ...). ``camera``: "track" (free camera following the
    smoothed ``cam_cfg.track_body`` position), "fixed" (one free camera over
    the whole trajectory) or the name of a camera in the model. Width and
    height must be even (H.264 with yuv420p). ``model`` is not modified. The
    GL backend must be chosen before ``mujoco`` is imported (module docstring).
    """
    import mujoco

    if width % 2 or height % 2 or width < 16 or height < 16:
        raise ValueError(f"width and height must be even and >= 16, got {width}x{height}")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    cfg = cam_cfg or CameraCfg()
    n = rec.num_frames if max_frames is None else min(max_frames, rec.num_frames)
    m = prepare_model(model, rec, width, height)
    d = mujoco.MjData(m)
    free = camera in ("track", "fixed")
    if free:
        lookats, distance = camera_lookats(body_track(m, rec, cfg.track_body, n), camera, cfg, rec.fps)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.distance, cam.elevation, cam.azimuth = distance, cfg.elevation, cfg.azimuth
    elif mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        raise ValueError(f"camera {camera!r}: use 'track', 'fixed' or a camera name of the model")
    text_scale = max(1, round(height / 240))
    renderer = _make_renderer(m, height, width)
    sink = None
    try:
        sink = _open_sink(Path(out_path), width, height, rec.fps)
        for i in range(n):
            set_frame(m, d, rec, i)
            if free:
                cam.lookat[:] = lookats[i]
                renderer.update_scene(d, cam)
            else:
                renderer.update_scene(d, camera)
            frame = renderer.render()
            overlay_text(frame, frame_lines(rec, i), text_scale)
            sink.append(frame)
    finally:
        renderer.close()
        if sink is not None:
            sink.close()
    return n


def view(model: mujoco.MjModel, rec: Recording, loop: bool = True, cam_cfg: CameraCfg | None = None) -> None:
    """Play ``rec`` in MuJoCo's interactive viewer at real time (needs a display; blocks until closed)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError("mujoco.viewer needs a display but DISPLAY/WAYLAND_DISPLAY is unset; on a headless "
                           "machine render a video instead (render_mp4, or --out video.mp4)")
    import mujoco
    import mujoco.viewer

    cfg = cam_cfg or CameraCfg()
    m = prepare_model(model, rec)
    d = mujoco.MjData(m)
    i = 0
    with mujoco.viewer.launch_passive(m, d) as v:
        v.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        v.cam.trackbodyid = max(0, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, cfg.track_body))
        v.cam.distance, v.cam.elevation, v.cam.azimuth = cfg.distance, cfg.elevation, cfg.azimuth
        while v.is_running() and (loop or i < rec.num_frames):
            t0 = time.perf_counter()
            with v.lock():
                set_frame(m, d, rec, i % rec.num_frames)
            v.set_texts((None, None, *frame_lines(rec, i % rec.num_frames)))
            v.sync()
            i += 1
            time.sleep(max(0.0, 1.0 / rec.fps - (time.perf_counter() - t0)))


# --------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m alas.eval.render", description=__doc__.split("\n")[0])
    p.add_argument("--model-xml", required=True, type=Path, help="MJCF of the scene the recording was made in")
    p.add_argument("--recording", required=True, type=Path, help="Recording npz (Recording.save)")
    out = p.add_mutually_exclusive_group(required=True)
    out.add_argument("--out", type=Path, help="video.mp4, or a directory for PNG frames")
    out.add_argument("--viewer", action="store_true", help="play in the interactive viewer (needs a display)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--camera", default="track", help="'track', 'fixed' or a model camera name")
    p.add_argument("--max-frames", type=int, default=None)
    args = p.parse_args(argv)
    if not args.model_xml.is_file():
        raise SystemExit(f"error: model XML {args.model_xml} does not exist")
    try:
        rec = Recording.load(args.recording)
    except (FileNotFoundError, RecordingError) as e:
        raise SystemExit(f"error: {e}") from e
    if not args.viewer:
        configure_gl_env()  # before the first `import mujoco` of this process
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(args.model_xml))
    if args.viewer:
        view(model, rec)
        return
    n = render_mp4(model, rec, args.out, args.width, args.height, args.camera, args.max_frames)
    dest = fallback_frames_dir(args.out) if args.out.suffix and not args.out.is_file() else args.out
    print(f"wrote {n} frames ({args.width}x{args.height}, {rec.fps:g} fps) to {dest}")


if __name__ == "__main__":
    main()
