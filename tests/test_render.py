"""Recording format, text overlay, frame sinks and offscreen rendering (alas.eval.recording, .video, .render).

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
from alas.eval.recording import NO_SUBTASK, Recording, RecordingError
from alas.eval.render import frame_lines, prepare_model, smooth
from alas.eval.video import BOX_RGB, TEXT_RGB, open_sink, overlay_text

W, H = 160, 120
LABELS = ["follow", "carry"]
N_FRAMES = 6  # frames 0-2 "follow", 3-5 "carry"


def _gl_env(backend: str) -> dict:
    return {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}


def _gl_backend() -> str | None:
    """The first of osmesa/egl that creates an offscreen context in a fresh process, else None."""
    probe = (
        "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
        "r = mujoco.Renderer(m, 16, 16); r.render(); r.close()"
    )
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
    return Recording(
        qpos=qpos,
        subtask=subtask,
        subtask_names=LABELS,
        task="carry_box",
        fps=30,
        model_fields={"geom_rgba": model.geom_rgba.copy()},
        checkpoint="ckpt.pt",
        seed=3,
        world=7,
    )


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
    cmd = [
        sys.executable,
        "-m",
        "alas.eval.render",
        "--model-xml",
        str(xml),
        "--recording",
        str(rec),
        "--out",
        str(out),
        "--width",
        str(W),
        "--height",
        str(H),
        *extra,
    ]
    res = subprocess.run(cmd, env=_gl_env(backend), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr, res.stderr  # e.g. an unclosed GL context at exit
    return res


# --------------------------------------------------------------------------- recording format


def test_render_keeps_the_names_callers_import():
    assert callable(render.choose_gl_backend) and callable(render.view)  # alas.play imports these from render
    assert (render.NO_SUBTASK, render.Recording, render.RecordingError) == (NO_SUBTASK, Recording, RecordingError)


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


# --------------------------------------------------------------------------- overlay and sinks


def _box(regions, scale=1):
    """(rows, cols) of the overlay box: the line regions plus the padding below the last line."""
    return slice(0, regions[-1][3] + 2 * scale), slice(0, regions[0][2])


@pytest.mark.parametrize("scale", [1, 2])
def test_overlay_text_draws_opaque_box_only(scale):
    noise = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    frame = noise.copy()
    regions = overlay_text(frame, ["FOLLOW", "t = 0.00 s"], scale)
    assert len(regions) == 2 and all(x0 == 0 and x1 > 0 and y1 > y0 for x0, y0, x1, y1 in regions)
    assert regions[0][3] == regions[1][1]  # lines stack without a gap
    rows, cols = _box(regions, scale)
    outside = np.ones((H, W), bool)
    outside[rows, cols] = False
    np.testing.assert_array_equal(frame[outside], noise[outside])
    box = frame[rows, cols].astype(int)
    assert (box[..., 0] == box[..., 1]).all() and (box[..., 1] == box[..., 2]).all()  # opaque grey, no noise
    assert ((box >= BOX_RGB[0]) & (box <= TEXT_RGB[0])).all()
    assert (frame[: 2 * scale, cols] == BOX_RGB).all()  # padding above the first line
    for x0, y0, x1, y1 in regions:
        line = frame[y0:y1, x0:x1]
        assert (line > 200).all(axis=-1).any() and (line == BOX_RGB).all(axis=-1).any()  # antialiased text on the box


def test_overlay_text_depends_on_each_line_only():
    a, b = np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 3), np.uint8)
    ra = overlay_text(a, ["FOLLOW", "t = 0.00 s"])
    rb = overlay_text(b, ["CARRY", "t = 0.00 s"])
    (_, y0, _, y1), (_, t0, _, t1) = ra
    assert [r[1:4:2] for r in ra] == [r[1:4:2] for r in rb]  # same rows whatever the text
    x = min(ra[0][2], rb[0][2])
    assert not np.array_equal(a[y0:y1, :x], b[y0:y1, :x])
    np.testing.assert_array_equal(a[t0:t1, :x], b[t0:t1, :x])

    def ink_cols(frame, region):
        x0, y0, x1, y1 = region
        return np.flatnonzero((frame[y0:y1, x0:x1] > 128).any(axis=(0, 2)))

    short, long = np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 3), np.uint8)
    r_short = overlay_text(short, ["carry"])[0]
    r_long = overlay_text(long, ["carry carry"])[0]
    assert r_long[2] > r_short[2] and ink_cols(long, r_long)[-1] > ink_cols(short, r_short)[-1] + 10


def test_overlay_text_clips_to_a_small_frame():
    frame = np.zeros((8, 12, 3), np.uint8)
    regions = overlay_text(frame, ["a long label", "t = 0.00 s"])
    assert all(0 <= x0 <= x1 <= 12 and 0 <= y0 <= y1 <= 8 for x0, y0, x1, y1 in regions)
    assert (frame == BOX_RGB).all(axis=-1).any()


def _frames(n: int, h: int = 24, w: int = 32) -> list[np.ndarray]:
    """``n`` distinct (h, w, 3) uint8 frames: a random image, then solid colours."""
    rng = np.random.default_rng(1)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8)] + [
        np.full((h, w, 3), (40 * k, 255 - 40 * k, 100), np.uint8) for k in range(1, n)
    ]


def test_png_sink_is_lossless(tmp_path):
    from PIL import Image

    frames = _frames(3)
    sink = open_sink(tmp_path / "frames", fps=30)
    for f in frames:
        sink.append(f)
    sink.close()
    files = sorted((tmp_path / "frames").iterdir())
    assert [f.name for f in files] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    for f, want in zip(files, frames):
        with Image.open(f) as im:
            assert im.format == "PNG" and im.mode == "RGB"
            np.testing.assert_array_equal(np.asarray(im), want)


def test_gif_sink_frames_and_timing(tmp_path):
    from PIL import Image

    frames = _frames(4)
    sink = open_sink(tmp_path / "a" / "clip.gif", fps=25)
    for f in frames:
        sink.append(f)
    sink.close()
    with Image.open(tmp_path / "a" / "clip.gif") as im:
        assert (im.format, im.size, im.n_frames) == ("GIF", (32, 24), 4)
        assert im.info["loop"] == 0 and im.info["duration"] == 40  # 1000 ms / 25 fps
        for k in range(1, 4):  # solid colours survive the palette exactly
            im.seek(k)
            np.testing.assert_array_equal(np.asarray(im.convert("RGB")), frames[k])


def test_mp4_sink_frames(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="pip install imageio-ffmpeg for MP4 output")
    greys = [30, 90, 150, 210, 250]
    sink = open_sink(tmp_path / "v.mp4", fps=30)
    for g in greys:
        sink.append(np.full((48, 64, 3), g, np.uint8))
    sink.close()
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(48, 64, 3) for f in reader]
    assert meta["size"] == (64, 48) and meta["fps"] == 30 and len(frames) == len(greys)
    np.testing.assert_allclose([f.mean() for f in frames], greys, atol=3)


def test_mp4_sink_falls_back_to_png(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    monkeypatch.setitem(sys.modules, "imageio.plugins.ffmpeg", None)
    with pytest.warns(UserWarning, match="no MP4 encoder"):
        sink = open_sink(tmp_path / "v.mp4", fps=30)
    sink.append(_frames(1)[0])
    sink.close()
    assert not (tmp_path / "v.mp4").exists()
    assert [f.name for f in (tmp_path / "v_frames").iterdir()] == ["frame_00000.png"]
    with pytest.raises(ValueError, match=".gif"):
        open_sink(tmp_path / "v.avi", fps=30)


# --------------------------------------------------------------------------- frame lines and camera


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


def test_render_gif_cli(gl_backend, scene, tmp_path):
    from PIL import Image

    xml, rec = scene
    res = _cli(gl_backend, xml, rec, tmp_path / "clip.gif", "--max-frames", "4")
    assert "wrote 4 frames" in res.stdout
    with Image.open(tmp_path / "clip.gif") as im:
        assert (im.format, im.size, im.n_frames) == ("GIF", (W, H), 4)
        assert im.info["duration"] == 30  # 1000 ms / 30 fps, in whole 10 ms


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
    assert not np.array_equal(frames[0][H // 2 :], frames[5][H // 2 :])  # the humanoid moved (fixed camera)


def test_cli_errors(tmp_path, scene):
    xml, _ = scene
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "alas.eval.render",
            "--model-xml",
            str(xml),
            "--recording",
            str(tmp_path / "missing.npz"),
            "--out",
            str(tmp_path / "v.mp4"),
        ],
        env=_gl_env("osmesa"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode != 0 and "does not exist" in res.stderr
    assert not Path(tmp_path / "v.mp4").exists()


def test_mp4_falls_back_to_png_without_encoder(gl_backend, scene, tmp_path):
    xml, rec = scene
    out = tmp_path / "video.mp4"
    code = (
        "import sys; sys.modules['imageio_ffmpeg'] = None; from alas.eval.render import main; "
        f"main(['--model-xml', {str(xml)!r}, '--recording', {str(rec)!r}, '--out', {str(out)!r}, "
        f"'--width', '{W}', '--height', '{H}', '--max-frames', '2'])"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], env=_gl_env(gl_backend), capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert "no MP4 encoder" in res.stderr and "video_frames" in res.stdout
    assert not out.exists() and len(list((tmp_path / "video_frames").glob("frame_*.png"))) == 2
