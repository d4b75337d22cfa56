"""Counter-based random streams keyed by (seed, world, episode, stream).

A world's episode draws the same numbers whatever the other worlds do, on CPU
and GPU alike, without host synchronisation: each value is a hash
(SplitMix64 finaliser) of its key and its index, computed with int64 torch ops.
``stream`` separates independent uses inside one episode (reset pose, scene
layout, path, ...): give each use its own constant.
"""

from __future__ import annotations

import torch

_M1 = 0xBF58476D1CE4E5B9 - (1 << 64)  # SplitMix64 constants as signed int64
_M2 = 0x94D049BB133111EB - (1 << 64)
_GOLDEN = 0x9E3779B97F4A7C15 - (1 << 64)
_LOW53 = (1 << 53) - 1


def _srl(x: torch.Tensor, k: int) -> torch.Tensor:
    """Logical right shift of int64 (torch's >> is arithmetic)."""
    return (x >> k) & ((1 << (64 - k)) - 1)


def _mix(x: torch.Tensor) -> torch.Tensor:
    x = (x ^ _srl(x, 30)) * _M1
    x = (x ^ _srl(x, 27)) * _M2
    return x ^ _srl(x, 31)


def hash_key(seed: int, world: torch.Tensor, episode: torch.Tensor, stream: int) -> torch.Tensor:
    """(N,) int64 key of each world's (seed, world, episode, stream)."""
    k = _mix(torch.full_like(world, seed, dtype=torch.int64) * _GOLDEN + stream)
    k = _mix(k ^ (world.to(torch.int64) * _GOLDEN))
    return _mix(k ^ (episode.to(torch.int64) * _M1))


def uniform(seed: int, world: torch.Tensor, episode: torch.Tensor, stream: int, count: int,
            dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(N, count) uniforms in [0, 1) for worlds ``world`` (N,) at episodes ``episode`` (N,)."""
    key = hash_key(seed, world, episode, stream)  # (N,)
    idx = torch.arange(count, device=world.device, dtype=torch.int64)
    bits = _mix(key[:, None] ^ _mix(idx[None, :] * _GOLDEN + 1))
    u = (_srl(bits, 11) & _LOW53).to(torch.float64).mul_(2.0 ** -53).to(dtype)
    return u.clamp_(max=1.0 - torch.finfo(dtype).eps / 2)  # rounding to float32 must not reach 1


def normal(seed: int, world: torch.Tensor, episode: torch.Tensor, stream: int, count: int,
           dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(N, count) standard normals (Box-Muller over two uniform draws)."""
    u = uniform(seed, world, episode, stream, 2 * count, torch.float64)
    u1 = u[:, :count].clamp_min(1e-300)
    r = torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * torch.pi * u[:, count:])
    return r.to(dtype)
