"""Rendered frames to files: a text box drawn into each frame, and PNG / GIF / MP4 sinks.

Frames are (H, W, 3) uint8 RGB arrays, row 0 at the top. Text is drawn with
Pillow's default font (``ImageFont.load_default``) because MuJoCo's Python
offscreen renderer has no text API. A sink takes frames one at a time
(``append``) and finishes its file(s) on ``close``; ``open_sink`` picks it
from the output path.
"""

from __future__ import annotations

import functools
import math
import warnings
from pathlib import Path
from typing import Protocol

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

BOX_RGB = (20, 20, 20)
TEXT_RGB = (255, 255, 255)


@functools.cache
def _font(size: int) -> ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def overlay_text(frame: np.ndarray, lines: list[str], scale: int = 1) -> list[tuple[int, int, int, int]]:
    """Draw ``lines`` in an opaque box at the top-left of ``frame`` (H, W, 3) uint8, in place.

    The font is Pillow's default at 10 px x ``scale``, with ``2 * scale`` px of
    padding around the text. Returns each line's region (x0, y0, x1, y1) in
    pixels (x1, y1 exclusive), spanning the box width, clipped to the frame.
    The box is these regions plus the padding; no pixel outside it changes.
    """
    font = _font(10 * scale)
    ascent, descent = font.getmetrics()
    pad, line_h = 2 * scale, ascent + descent
    box_w = 2 * pad + max((math.ceil(font.getlength(t)) for t in lines), default=0)
    box = Image.new("RGB", (box_w, 2 * pad + len(lines) * line_h), BOX_RGB)
    draw = ImageDraw.Draw(box)
    for k, text in enumerate(lines):
        draw.text((pad, pad + k * line_h), text, fill=TEXT_RGB, font=font)
    h, w = frame.shape[:2]
    frame[: box.height, : box.width] = np.asarray(box)[:h, :w]
    return [(0, min(h, pad + k * line_h), min(w, box_w), min(h, pad + (k + 1) * line_h)) for k in range(len(lines))]


class Sink(Protocol):
    def append(self, frame: np.ndarray) -> None: ...

    def close(self) -> None: ...


class PngSink:
    """Frames as lossless ``<dir>/frame_00000.png``, ...; ``dir`` is created."""

    def __init__(self, directory: Path):
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)
        self.count = 0

    def append(self, frame: np.ndarray) -> None:
        iio.imwrite(self.dir / f"frame_{self.count:05d}.png", frame)
        self.count += 1

    def close(self) -> None:
        pass


class GifSink:
    """An animated GIF that loops forever, written on ``close`` (frames are held in memory until then).

    Pillow quantises each frame to a 256-colour palette and merges identical
    consecutive frames into one longer frame; GIF delays are whole 10 ms.
    """

    def __init__(self, path: Path, fps: float):
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = iio.imopen(path, "w", plugin="pillow")
        self._duration_ms = 1000.0 / fps

    def append(self, frame: np.ndarray) -> None:
        self._file.write(frame, duration=self._duration_ms, loop=0)

    def close(self) -> None:
        self._file.close()


class Mp4Sink:
    """H.264 MP4 (yuv420p, so even width and height) through imageio's ffmpeg plugin.

    ``ImportError`` without imageio-ffmpeg, ``RuntimeError`` when it finds no
    ffmpeg binary (it bundles one, else uses the system's).
    """

    def __init__(self, path: Path, fps: float):
        from imageio.plugins.ffmpeg import get_exe

        get_exe()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = iio2.get_writer(
            str(path), format="FFMPEG", fps=fps, codec="libx264", quality=7, macro_block_size=2
        )

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)

    def close(self) -> None:
        self._writer.close()


def fallback_frames_dir(out_path: Path) -> Path:
    """Where the PNG frames of ``video.mp4`` go when no MP4 encoder is available: ``video_frames/``."""
    return out_path.with_name(out_path.stem + "_frames")


def open_sink(out_path: Path, fps: float) -> Sink:
    """The sink for ``out_path``: ``.mp4``, ``.gif``, or a directory (no suffix) of PNG frames.

    Without an MP4 encoder, ``.mp4`` warns and writes PNGs to ``fallback_frames_dir(out_path)``.
    """
    suffix = out_path.suffix.lower()
    if suffix == "":
        return PngSink(out_path)
    if suffix == ".gif":
        return GifSink(out_path, fps)
    if suffix != ".mp4":
        raise ValueError(f"output {out_path}: use a .mp4 or .gif file, or a directory (no suffix) for PNG frames")
    try:
        return Mp4Sink(out_path, fps)
    except (ImportError, RuntimeError, OSError) as e:
        fallback = fallback_frames_dir(out_path)
        warnings.warn(
            f"no MP4 encoder ({e}); writing PNG frames to {fallback}/ instead (pip install imageio-ffmpeg for MP4)",
            stacklevel=3,
        )
        return PngSink(fallback)
