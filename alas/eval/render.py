"""Offscreen rendering of recorded rollouts to MP4 / GIF / PNG frames, with the current subtask drawn on each frame.

``render_mp4`` replays a ``Recording`` (``alas.eval.recording``) in plain
MuJoCo (no physics: ``mj_forward`` per frame), renders it with
``mujoco.Renderer``, draws the subtask and time into each frame and writes
the frames with a sink of ``alas.eval.video``. ``view`` plays it in MuJoCo's
interactive viewer instead.

GL backend: MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when ``mujoco``
is FIRST imported in the process; later changes have no effect. Headless
machines need ``egl`` (NVIDIA GPU) or ``osmesa`` (CPU; Debian ``libosmesa6``,
see ``tools/setup_render.sh``). ``configure_gl_env()`` keeps an existing
``MUJOCO_GL`` and otherwise picks ``egl`` with a GPU, else ``osmesa``; call it
before anything imports ``mujoco`` (the CLI does so first thing). This module
imports ``mujoco`` only inside functions so that importing it is safe before
that call. ``render_mp4`` raises ``RuntimeError`` with these instructions if
the context cannot be created.

CLI (renders any recording; ``--viewer`` opens the interactive viewer instead)::

    python -m alas.eval.render --model-xml scene.xml --recording rec.npz --out video.mp4 \\
        [--width 640 --height 480 --camera track --max-frames N]
"""

from __future__ import annotations

import argparse
import copy
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from alas.eval.recording import MODEL_PREFIX, NO_SUBTASK, Recording, RecordingError
from alas.eval.video import fallback_frames_dir, open_sink, overlay_text

if TYPE_CHECKING:
    import mujoco

__all__ = [
    "NO_SUBTASK",
    "CameraCfg",
    "Recording",
    "RecordingError",
    "choose_gl_backend",
    "configure_gl_env",
    "frame_lines",
    "main",
    "prepare_model",
    "render_mp4",
    "smooth",
    "view",
]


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
        warnings.warn(
            f"mujoco was imported before configure_gl_env(); MUJOCO_GL={backend} will not take effect in this process",
            stacklevel=2,
        )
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
            "alas.eval.render.configure_gl_env() before importing mujoco"
        ) from e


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
            raise RecordingError(MODEL_PREFIX + name, f"shape {value.shape} does not match MjModel.{name} ({want})")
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


# --------------------------------------------------------------------------- rendering


def frame_lines(rec: Recording, i: int) -> list[str]:
    """The overlay of frame ``i``: the subtask label, then the simulated time in seconds."""
    return [rec.label(i), f"t = {i / rec.fps:.2f} s"]


def render_mp4(
    model: mujoco.MjModel,
    rec: Recording,
    out_path: str | Path,
    width: int = 640,
    height: int = 480,
    camera: str = "track",
    max_frames: int | None = None,
    cam_cfg: CameraCfg | None = None,
) -> int:
    """Render ``rec`` at its ``fps`` to ``out_path``; return the number of frames written.

    ``out_path``: ``.mp4`` (H.264; falls back to PNGs in ``<stem>_frames/``
    with a warning when imageio-ffmpeg is missing), ``.gif`` or a directory
    (PNG frames ``frame_00000.png`` ...); see ``alas.eval.video.open_sink``.
    ``camera``: "track" (free camera following the smoothed
    ``cam_cfg.track_body`` position), "fixed" (one free camera over the whole
    trajectory) or the name of a camera in the model. Width and height must be
    even (H.264 with yuv420p). ``model`` is not modified. The GL backend must
    be chosen before ``mujoco`` is imported (module docstring).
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
        sink = open_sink(Path(out_path), rec.fps)
        for i in range(n):
            set_frame(m, d, rec, i)
            if free:
                cam.lookat[:] = lookats[i]
                renderer.update_scene(d, cam)
            else:
                renderer.update_scene(d, camera)
            frame = renderer.render()  # (height, width, 3) uint8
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
        raise RuntimeError(
            "mujoco.viewer needs a display but DISPLAY/WAYLAND_DISPLAY is unset; on a headless "
            "machine render a video instead (render_mp4, or --out video.mp4)"
        )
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
    out.add_argument("--out", type=Path, help="video.mp4, video.gif, or a directory for PNG frames")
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
