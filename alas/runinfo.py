"""Where a run runs and what it records about that: the device, the repository state, the installed distributions.

Shared by training (:mod:`alas.train`), evaluation (:mod:`alas.eval.run`, :mod:`alas.eval.probes`), playback
(:mod:`alas.play`) and the tools, so that none of them imports another's command-line module.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

REPO_DIR = Path(__file__).resolve().parents[1]


def _gpu_visible() -> bool:
    """Whether torch and Warp both see a CUDA device (Warp is asked only when torch sees one)."""
    if not torch.cuda.is_available():
        return False
    import warp as wp

    return wp.get_cuda_device_count() > 0


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda:0`` if torch and Warp see a GPU, else ``cpu``; ``cuda`` -> ``cuda:0``; ``cpu`` and
    ``cuda:K`` stay.

    Under torchrun (WORLD_SIZE > 1) every rank owns one GPU: ``auto``, ``cuda`` and ``cuda:K`` become
    ``cuda:LOCAL_RANK`` (``auto`` without a GPU: ``cpu``); ``cpu`` stays ``cpu`` (gloo backend).

    Raises:
        ValueError: naming ``device`` when it is none of these, or asks for CUDA that torch does not see.
    """
    if device not in ("auto", "cpu", "cuda") and not (device.startswith("cuda:") and device[5:].isdigit()):
        raise ValueError(f"device={device!r}: expected auto, cpu, cuda or cuda:K")
    distributed = int(os.getenv("WORLD_SIZE", "1")) > 1
    gpu = f"cuda:{int(os.getenv('LOCAL_RANK', '0'))}" if distributed else "cuda:0"
    if device == "auto":
        return gpu if _gpu_visible() else "cpu"
    if device == "cuda" or (distributed and device != "cpu"):
        device = gpu
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} requested but torch sees no CUDA device; use device=cpu or auto")
    return device


def device_name(device: str) -> str:
    """The GPU's name for a ``cuda:K`` device, ``cpu`` otherwise."""
    return torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu"


def git_state() -> dict:
    """Commit and dirty flag of the repository holding this file (``None`` outside a git checkout)."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(REPO_DIR), *args], capture_output=True, text=True, check=True, timeout=30
        ).stdout.strip()

    try:
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError) as e:
        return {"commit": None, "dirty": None, "error": str(e).strip()[:200]}


def installed_distributions() -> list[str]:
    """``name==version`` of every installed distribution, sorted by name (what ``pip freeze`` lists)."""
    return sorted(
        {f"{d.metadata['Name']}=={d.version}" for d in importlib.metadata.distributions() if d.metadata["Name"]},
        key=str.lower,
    )


def write_run_metadata(run_dir: Path, cfg: DictConfig, device: str) -> None:
    """``run_dir``'s config.yaml (resolved), git.json, pip_freeze.txt and device.txt."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    (run_dir / "git.json").write_text(json.dumps(git_state(), indent=2) + "\n")
    (run_dir / "pip_freeze.txt").write_text("\n".join(installed_distributions()) + "\n")
    (run_dir / "device.txt").write_text(device_name(device) + "\n")
