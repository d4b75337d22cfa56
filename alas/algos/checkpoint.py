"""Compressed, atomic training checkpoints.

File layout: the 8-byte magic ``ALASCKP1`` followed by the zlib-compressed bytes
of ``torch.save(state)``. zlib's Adler-32 trailer detects truncation and bit
flips, so a damaged file fails in :func:`load_checkpoint` with the file named
instead of surfacing as an unpickling error deep inside torch.

Two kinds, one layout: a full checkpoint (``model_<it>.pt``: everything a run needs to continue bit-identically,
Adam's moments included) and a slim resume file (:func:`slim_state`: no optimizer state, fp16 weights; at the
default sizes 1.2 MiB for the MLP, 2.7 MiB for the MLP with the AMP prior and 2.8 MiB for ALAS, against 7 and 15
MiB without the prior), which continues the run with Adam's moments restarting at zero.

Invariants:
    - a checkpoint on disk is always complete: it is written to a temporary file
      in the destination directory, fsynced, then renamed over the target
      (``os.replace`` is atomic on POSIX), and the directory is fsynced;
    - ``state["format_version"] == FORMAT_VERSION`` for every file written here;
      older or newer versions are refused with a clear error.
"""

from __future__ import annotations

import io
import os
import random
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from alas.fileio import atomic_write_bytes

MAGIC = b"ALASCKP1"
FORMAT_VERSION = 1
_ZLIB_LEVEL = 6  # float weights barely compress; level 6 is ~0.5 s per 15 MiB, higher levels gain < 1 %


class CheckpointError(RuntimeError):
    """A checkpoint file is unreadable or does not match the current run."""


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> int:
    """Atomically write ``state`` (plus the format version) to ``path``; return the file size in bytes."""
    buf = io.BytesIO()
    torch.save({**state, "format_version": FORMAT_VERSION}, buf)
    payload = MAGIC + zlib.compress(buf.getvalue(), _ZLIB_LEVEL)
    return atomic_write_bytes(path, payload)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises:
        CheckpointError: naming ``path`` if it is missing, not an ALAS checkpoint, corrupt or of another version.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path}: {e}") from e
    if not raw.startswith(MAGIC):
        raise CheckpointError(
            f"{path} is not an ALAS checkpoint (expected magic {MAGIC!r}, got {raw[:8]!r}); "
            "it may be corrupt or a plain torch.save file"
        )
    try:
        data = zlib.decompress(raw[len(MAGIC) :])
        state = torch.load(io.BytesIO(data), map_location=map_location, weights_only=False)
    except Exception as e:  # zlib.error on truncation / bit flips, pickle errors on a forged payload
        raise CheckpointError(f"checkpoint {path} is corrupt ({type(e).__name__}: {e})") from e
    version = state.get("format_version") if isinstance(state, dict) else None
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format version {version}, this code reads {FORMAT_VERSION}")
    return state


def slim_state(state: dict[str, Any]) -> dict[str, Any]:
    """``state`` (a full training checkpoint's dict) as a slim resume state; ``state`` itself is left unchanged.

    Dropped: the optimizers' state (Adam's moments: two thirds of a full checkpoint; the RND predictor's and the AMP
    discriminator's too) and AMP's windows and replay buffer. Stored in fp16: the parameters of the actor, the critic
    and the AMP discriminator (those ``state["parameter_keys"]`` lists; a state without that list keeps fp32
    weights), theta* of the stage protocol and its EMA target. In 8 bits: the AMP discriminator's weight matrices
    (:func:`_rows8`; in fp16 they are 3.1 MB, and a slim AMP file with them 4.0 MB). Everything else stays as it was:
    observation normalisers (fp32 mean / var / std, int64 counts), iteration, stage, logger clock, RNG, env state
    (the curriculum), config.
    ``"learning_rate"`` keeps the adaptive schedule's current rate (PPO's, parameter group 0).

    fp16 rounds each weight to 11 significant bits (relative error <= 2**-11); a run resumed from a slim state
    (:meth:`alas.algos.runner.Runner.load`) restarts Adam's moments at zero, so it continues the run but is not
    bit-identical to one that never stopped.
    """
    state = dict(state)
    state["learning_rate"] = float(state.pop("optimizer_state_dict")["param_groups"][0]["lr"])
    state.pop("rnd_optimizer_state_dict", None)
    state.pop("amp_optimizer_state_dict", None)
    state.pop("amp_runtime", None)  # AMP's windows and replay buffer (prior.exact_resume): refilled on resume
    params = {entry: set(keys) for entry, keys in state.get("parameter_keys", {}).items()}
    for entry, keys in params.items():
        small = _rows8 if entry == "amp_state_dict" else _half  # the discriminator: retrained at every update
        state[entry] = {k: (small(v) if v.ndim == 2 else _half(v)) if k in keys else v for k, v in state[entry].items()}
    stages = state.get("stages")
    if stages is not None and params:  # theta* holds encoder parameters; the EMA target, the self encoder's state
        actor = params.get("actor_state_dict", set())
        ema = stages["ema_encoder"]
        state["stages"] = {
            **stages,
            "reference": {enc: {n: _half(t) for n, t in ref.items()} for enc, ref in stages["reference"].items()},
            "ema_encoder": None
            if ema is None
            else {n: _half(t) if f"self_encoder.{n}" in actor else t for n, t in ema.items()},
        }
    return state


def widen(obj: Any) -> Any:
    """``obj`` (a loaded checkpoint's state, or any part of it) with every fp16 tensor, and every 8-bit matrix of
    :func:`_rows8`, as fp32: a slim state's weights back in the dtype training uses. Dicts are copied; other values
    pass through."""
    if isinstance(obj, dict) and set(obj) == _ROWS8_KEYS:
        return obj["rows8"].float() * obj["scale"].float()
    if isinstance(obj, dict):
        return {k: widen(v) for k, v in obj.items()}
    if isinstance(obj, torch.Tensor) and obj.dtype == torch.float16:
        return obj.float()
    return obj


def _half(t: torch.Tensor) -> torch.Tensor:
    return t.half() if t.is_floating_point() else t


_ROWS8_KEYS = {"rows8", "scale"}


def _rows8(w: torch.Tensor) -> dict[str, torch.Tensor]:
    """A weight matrix (out, in) as int8 rows and one fp16 scale per row (its largest |w| / 127): each weight off
    by at most half its row's step. Measured on a trained discriminator (TokenHSI's widths, 1,660 inputs): outputs
    within 0.011 of the fp16 weights' (mean 0.0025) on clip windows and noisy ones, which span -0.9 to 1.0."""
    scale = (w.float().abs().amax(1, keepdim=True) / 127.0).clamp_min(1e-12).half()  # (out, 1)
    return {"rows8": torch.round(w.float() / scale.float()).clamp(-127, 127).to(torch.int8), "scale": scale}


def is_slim(state: dict[str, Any]) -> bool:
    """Whether a loaded checkpoint is slim (:func:`slim_state`: no optimizer state)."""
    return "optimizer_state_dict" not in state


def slim_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Write the slim resume state (:func:`slim_state`) of checkpoint ``src`` to ``dst``; return its size in bytes.

    Raises:
        CheckpointError: naming ``src`` when it is unreadable or already slim.
    """
    state = load_checkpoint(src)
    if is_slim(state):
        raise CheckpointError(f"checkpoint {src} is already slim (it has no optimizer state)")
    return save_checkpoint(dst, slim_state(state))


def rng_state() -> dict[str, Any]:
    """Every global RNG a training step draws from: torch CPU and CUDA, numpy, python ``random``."""
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore :func:`rng_state`; CUDA states are restored only for the devices that exist now."""
    torch.set_rng_state(state["torch"].cpu())
    cuda = state["cuda"]
    if cuda and torch.cuda.is_available():
        n = min(len(cuda), torch.cuda.device_count())
        torch.cuda.set_rng_state_all([s.cpu() for s in cuda[:n]])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
