#!/usr/bin/env bash
# Offscreen rendering setup on a headless Debian machine (idempotent; run as root or with sudo).
#
#   tools/setup_render.sh [PYTHON]     # PYTHON defaults to `python` on PATH (use the project venv's)
#
# Installs Debian's OSMesa (CPU OpenGL for MUJOCO_GL=osmesa) and the pip
# imageio-ffmpeg wheel, which bundles an ffmpeg binary for imageio's MP4 writer
# (alas.eval.render falls back to PNG frames without it). NVIDIA GPU machines
# render with MUJOCO_GL=egl instead and need only the pip part.
# Then: MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa python -m alas.eval.render ...
# (the CLI picks osmesa/egl itself when MUJOCO_GL is unset).
set -euo pipefail
PYTHON="${1:-python}"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"

if ! dpkg -s libosmesa6 >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6
fi
"$PYTHON" -m pip install -q "imageio-ffmpeg>=0.5"

MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa "$PYTHON" - <<'PY'
import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco/>")
r = mujoco.Renderer(m, 16, 16)
r.render()
r.close()
import imageio_ffmpeg
print(f"offscreen rendering OK (osmesa); ffmpeg: {imageio_ffmpeg.get_ffmpeg_exe()}")
PY
