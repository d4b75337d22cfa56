"""Recording format, text overlay and offscreen rendering (alas.eval.render).

Rendering runs in a subprocess (``python -m alas.eval.render``, an end-to-end
test of the CLI) because MuJoCo fixes its GL backend when it is first
imported, and other test modules import mujoco before this one runs.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from alas.eval import render
from alas.eval.render import (NO_SUBTASK, Recording, RecordingError, bitmap_text_mask, frame_lines,
                              overlay_text, smooth)

W, H = 160, 120
LABELS = ["follow", "carry"]
N_FRAMES = 6  # frames 0-2 "follow", 3-5 "carry"


def _gl_env(backend: str) -> dict:
    return {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}


def _gl_backend() -> str | None:
    """The first of osmesa/egl that creates an offscreen context in a fresh process, else None."""
    probe = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
             "r = mujoco.Renderer(m, 16, 16); r.render(); r.close()")
    for backend in ("osmesa", "egl"):
        res = subprocess.run([sys.executable, "-c", probe], env=_gl_env(backend), capture_output=True, timeout=60)
        if res.returncode == 0:
            return backend
    return None


@pytest.fixture(scope="module")
def gl_backend():
    backend = _gl_backend()
    if backend is None:
        pytest.skip("no offscreen GL backend: install Debian libosmesa6 (tools/setup_render.sh) or use a GPU (egl)")
    return backend


def _standing_recording(model) -> Recording:
    """The humanoid in its "stand" keyframe, pelvis lowered 2 cm per frame, label switching at frame 3."""
    key = model.key("stand").qpos
    qpos = np.repeat(key[None], N_FRAMES, axis=0)
    qpos[:, 2] -= 0.02 * np.arange(N_FRAMES)
    subtask = np.array([0] * 3 + [1] * (N_FRAMES - 3))
    return Recording(qpos=qpos, subtask=subtask, subtask_names=LABELS, task="carry_box", fps=30,
                     model_fields={"geom_rgba": model.geom_rgba.copy()}, checkpoint="ckpt.pt", seed=3, world=7)


@pytest.fixture(scope="module")
def scene(tmp_path_factory, humanoid_model):
    """(model XML, recording npz) of the synthetic standing recording."""
    from alas.envs.humanoid import add_floor_and_options, build_humanoid_spec

    d = tmp_path_factory.mktemp("render")
    xml = d / "humanoid.xml"
    xml.write_text(add_floor_and_options(build_humanoid_spec()).to_xml())
    rec = d / "rec.npz"
    _standing_recording(humanoid_model).save(rec)
    return xml, rec


def _cli(backend, xml, rec, out, *extra) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "alas.eval.render", "--model-xml", str(xml), "--recording", str(rec),
           "--out", str(out), "--width", str(W), "--height", str(H), *extra]
    res = subprocess.run(cmd, env=_gl_env(backend), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr, res.stderr  # e.g. an unclosed GL context at exit
    return res


# --------------------------------------------------------------------------- recording format


def test_recording_round_trip(tmp_path, humanoid_model):
    rec = _standing_recording(humanoid_model)
    rec.mocap_pos = np.zeros((N_FRAMES, 2, 3), np.float32)
    rec.mocap_quat = np.tile(np.array([1, 0, 0, 0], np.float32), (N_FRAMES, 2, 1))
    back = Recording.load(rec.save(tmp_path / "r.npz"))
    np.testing.assert_array_equal(back.qpos, rec.qpos)
    assert back.qpos.dtype == np.float32 and back.qpos.shape == (N_FRAMES, humanoid_model.nq)
    np.testing.assert_array_equal(back.subtask, rec.subtask)
    np.testing.assert_array_equal(back.mocap_pos, rec.mocap_pos)
    np.testing.assert_array_equal(back.mocap_quat, rec.mocap_quat)
    np.testing.assert_array_equal(back.model_fields["geom_rgba"], humanoid_model.geom_rgba)
    assert (back.subtask_names, back.task, back.fps) == (LABELS, "carry_box", 30.0)
    assert (back.checkpoint, back.seed, back.world) == ("ckpt.pt", 3, 7)
    assert [back.label(i) for i in (0, 5)] == ["follow", "carry"]


def test_recording_errors(tmp_path, humanoid_model):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Recording.load(tmp_path / "nope.npz")
    rec = _standing_recording(humanoid_model)
    np.savez_compressed(tmp_path / "noq.npz", subtask=rec.subtask)
    with pytest.raises(RecordingError, match="header") as e:
        Recording.load(tmp_path / "noq.npz")
    assert e.value.field == "header"
    rec.save(tmp_path / "ok.npz")
    with np.load(tmp_path / "ok.npz") as z:
        kept = {k: z[k] for k in z.files if k != "qpos"}
    np.savez_compressed(tmp_path / "noqpos.npz", **kept)
    with pytest.raises(RecordingError, match="qpos") as e:
        Recording.load(tmp_path / "noqpos.npz")
    assert e.value.field == "qpos"
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(RecordingError, match="not a Recording"):
        Recording.load(tmp_path / "junk.npz")
    with pytest.raises(RecordingError, match="subtask"):
        Recording(qpos=rec.qpos, subtask=np.full(N_FRAMES, 2), subtask_names=LABELS)
    with pytest.raises(RecordingError, match="mocap_pos"):
        Recording(qpos=rec.qpos, subtask=rec.subtask, subtask_names=LABELS, mocap_pos=np.zeros((N_FRAMES, 3)))


def test_prepare_model_checks_fields(humanoid_model):
    from alas.eval.render import prepare_model

    rec = _standing_recording(humanoid_model)
    rec.model_fields = {"geom_size": np.zeros((2, 3))}
    with pytest.raises(RecordingError, match="model.geom_size"):
        prepare_model(humanoid_model, rec)
    rec.model_fields = {"geom_rgba": np.full_like(humanoid_model.geom_rgba, 0.5)}
    m = prepare_model(humanoid_model, rec, 1024, 64)
    assert np.all(m.geom_rgba == 0.5) and not np.all(humanoid_model.geom_rgba == 0.5)
    assert m.vis.global_.offwidth == 1024
    bad = Recording(qpos=rec.qpos[:, :10], subtask=rec.subtask, subtask_names=LABELS)
    with pytest.raises(RecordingError, match="nq=10"):
        prepare_model(humanoid_model, bad)


# --------------------------------------------------------------------------- overlay and camera


@pytest.mark.parametrize("font", ["bitmap", "pil"])
def test_overlay_text_draws_labels(font):
    if font == "pil" and not render._have_pil():
        pytest.skip("Pillow >= 10.1 with FreeType is not installed")
    frames = {t: np.full((H, W, 3), 128, np.uint8) for t in ("FOLLOW", "CARRY")}
    regions = {t: overlay_text(f, [t, "t = 0.00 s"], font=font) for t, f in frames.items()}
    x0, y0, x1, y1 = regions["FOLLOW"][0]
    assert len(regions["FOLLOW"]) == 2 and y1 > y0 and x1 > x0
    label_box = frames["FOLLOW"][y0:y1, x0:x1]
    assert (label_box > 200).any() and (label_box == 20).any()  # white (antialiased) text on the dark box
    assert not np.array_equal(frames["FOLLOW"][y0:y1], frames["CARRY"][y0:y1])
    assert (frames["FOLLOW"][H - 10:] == 128).all()  # the rest of the frame is untouched


def test_bitmap_font():
    assert bitmap_text_mask("AB", scale=2).shape == (14, 24)
    np.testing.assert_array_equal(bitmap_text_mask("a"), bitmap_text_mask("A"))
    np.testing.assert_array_equal(bitmap_text_mask("~"), bitmap_text_mask("?"))  # unknown -> '?'
    assert not bitmap_text_mask(" ").any() and bitmap_text_mask("8").sum() > 10


def test_frame_lines_and_smoothing(humanoid_model):
    rec = _standing_recording(humanoid_model)
    rec.subtask[0] = NO_SUBTASK
    assert frame_lines(rec, 0) == ["-", "t = 0.00 s"]
    assert frame_lines(rec, 3) == ["carry", "t = 0.10 s"]
    step = np.zeros((20, 3))
    step[5:, 2] = 1.0
    s = smooth(step, dt=1 / 30, tau=0.5)
    assert s[4, 2] == 0 and 0 < s[6, 2] < s[19, 2] < 1  # causal, monotone, lagging
    np.testing.assert_array_equal(smooth(step, 1 / 30, 0.0), step)


# --------------------------------------------------------------------------- rendering (subprocess CLI)


def test_render_mp4_cli(gl_backend, scene, tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="pip install imageio-ffmpeg for MP4 output")
    xml, rec = scene
    out = tmp_path / "video.mp4"
    res = _cli(gl_backend, xml, rec, out, "--max-frames", "5")
    assert "wrote 5 frames" in res.stdout
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(H, W, 3) for f in reader]
    assert meta["size"] == (W, H) and len(frames) == 5
    assert frames[0].std() > 5  # not a blank image


def test_render_png_frames_show_subtask(gl_backend, scene, tmp_path):
    from PIL import Image  # noqa: F401  (Pillow comes with matplotlib, a test dependency)

    xml, rec = scene
    out = tmp_path / "frames"
    _cli(gl_backend, xml, rec, out, "--camera", "fixed")
    files = sorted(out.glob("frame_*.png"))
    assert len(files) == N_FRAMES
    frames = [np.asarray(Image.open(f).convert("RGB")) for f in files]
    assert frames[0].shape == (H, W, 3)
    probe = np.zeros((H, W, 3), np.uint8)
    # the label line's rows, and columns inside the box whatever the label and time widths
    x0, y0, x1, y1 = overlay_text(probe, ["carry"])[0]
    same, changed = frames[1][y0:y1, x0:x1], frames[4][y0:y1, x0:x1]
    np.testing.assert_array_equal(frames[0][y0:y1, x0:x1], same)  # same label, pelvis moved
    assert not np.array_equal(same, changed)  # "follow" -> "carry"
    assert not np.array_equal(frames[0][H // 2:], frames[5][H // 2:])  # the humanoid moved (fixed camera)


def test_cli_errors(tmp_path, scene):
    xml, _ = scene
    res = subprocess.run([sys.executable, "-m", "alas.eval.render", "--model-xml", str(xml), "--recording",
                          str(tmp_path / "missing.npz"), "--out", str(tmp_path / "v.mp4")],
                         env=_gl_env("osmesa"), capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "does not exist" in res.stderr
    assert not Path(tmp_path / "v.mp4").exists()


def test_mp4_falls_back_to_png_without_encoder(gl_backend, scene, tmp_path):
    xml, rec = scene
    out = tmp_path / "video.mp4"
    code = ("import sys; sys.modules['imageio_ffmpeg'] = None; from alas.eval.render import main; "
            f"main(['--model-xml', {str(xml)!r}, '--recording', {str(rec)!r}, '--out', {str(out)!r}, "
            f"'--width', '{W}', '--height', '{H}', '--max-frames', '2'])")
    res = subprocess.run([sys.executable, "-c", code], env=_gl_env(gl_backend), capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "no MP4 encoder" in res.stderr and "video_frames" in res.stdout
    assert not out.exists() and len(list((tmp_path / "video_frames").glob("frame_*.png"))) == 2
