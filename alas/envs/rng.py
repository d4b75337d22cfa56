"""Counter-based random streams keyed by (seed, world, episode, stream).

A world's episode draws the same numbers whatever the other worlds do, on CPU
and GPU alike, without host synchronisation: each value is a hash
(SplitMix64 finaliser) of its key and its index, computed by one Warp kernel
over (N, count) in unsigned 64-bit arithmetic (the same bits on every device).
``stream`` separates independent uses inside one episode (reset pose, scene
layout, path, ...): give each use its own constant.

Value ``j`` of world ``i``: ``key = mix(mix(mix(seed * G + stream) ^ world * G) ^ episode * M1)``,
``bits = mix(key ^ mix(j * G + 1))``, uniform ``(bits >> 11) * 2^-53`` (then rounded to float32 and kept
below 1), normal by Box-Muller over uniforms ``j`` and ``count + j`` in float64.
"""

from __future__ import annotations

import torch
import warp as wp

# the env's streams of one episode (each use its own: equal streams draw equal numbers)
STREAM_LAYOUT = 1  # the reset's layout, rotation and start subtask
STREAM_POSE = 4  # the start pose's noise
STREAM_HELD = 5  # the Carry start's phase and spot

M1 = 0xBF58476D1CE4E5B9  # SplitMix64 constants
M2 = 0x94D049BB133111EB
GOLDEN = 0x9E3779B97F4A7C15
_M1, _M2, _G = wp.constant(wp.uint64(M1)), wp.constant(wp.uint64(M2)), wp.constant(wp.uint64(GOLDEN))
_BELOW_ONE = wp.constant(wp.float32(1.0 - torch.finfo(torch.float32).eps / 2))  # largest float32 below 1


@wp.func
def _mix(x: wp.uint64) -> wp.uint64:
    x = (x ^ (x >> wp.uint64(30))) * _M1
    x = (x ^ (x >> wp.uint64(27))) * _M2
    return x ^ (x >> wp.uint64(31))


@wp.func
def _key(seed: wp.uint64, stream: wp.uint64, world: wp.int64, episode: wp.int64) -> wp.uint64:
    k = _mix(seed * _G + stream)
    k = _mix(k ^ (wp.uint64(world) * _G))
    return _mix(k ^ (wp.uint64(episode) * _M1))


@wp.func
def _unit(key: wp.uint64, j: int) -> wp.float64:
    bits = _mix(key ^ _mix(wp.uint64(j) * _G + wp.uint64(1)))
    return wp.float64(bits >> wp.uint64(11)) * wp.float64(1.1102230246251565e-16)  # 2^-53


@wp.func
def stream_key(seed: wp.uint64, stream: wp.uint64, world: wp.int64, episode: wp.int64) -> wp.uint64:
    """The key of one world's episode in one stream (for kernels that draw in place: ``uniform_at``,
    ``normal_at``)."""
    return _key(seed, stream, world, episode)


@wp.func
def uniform_at(key: wp.uint64, j: int) -> wp.float32:
    """Value ``j`` of :func:`uniform` for the stream ``key``."""
    return wp.min(wp.float32(_unit(key, j)), _BELOW_ONE)


@wp.func
def normal_at(key: wp.uint64, j: int, count: int) -> wp.float32:
    """Value ``j`` of :func:`normal` with ``count`` values for the stream ``key``."""
    u1 = wp.max(_unit(key, j), wp.float64(1e-300))
    u2 = _unit(key, count + j)
    r = wp.sqrt(wp.float64(-2.0) * wp.log(u1)) * wp.cos(wp.float64(6.283185307179586) * u2)
    return wp.float32(r)


@wp.kernel
def _uniform_kernel(
    seed: wp.uint64,
    stream: wp.uint64,
    world: wp.array(dtype=wp.int64),
    episode: wp.array(dtype=wp.int64),
    out: wp.array2d(dtype=wp.float32),
):
    i, j = wp.tid()
    out[i, j] = uniform_at(_key(seed, stream, world[i], episode[i]), j)


@wp.kernel
def _normal_kernel(
    seed: wp.uint64,
    stream: wp.uint64,
    world: wp.array(dtype=wp.int64),
    episode: wp.array(dtype=wp.int64),
    out: wp.array2d(dtype=wp.float32),
):
    i, j = wp.tid()
    out[i, j] = normal_at(_key(seed, stream, world[i], episode[i]), j, out.shape[1])


@torch.compiler.disable  # a warp launch: one clean graph break when a caller runs under torch.compile
def _draw(kernel, seed: int, world: torch.Tensor, episode: torch.Tensor, stream: int, count: int) -> torch.Tensor:
    out = torch.empty(world.shape[0], count, device=world.device)
    if world.shape[0] == 0 or count == 0:
        return out
    wp.init()  # no-op once Warp is up; device_from_torch needs it
    w = world.to(torch.int64).contiguous()
    e = episode.to(torch.int64).contiguous()
    wp.launch(
        kernel,
        dim=(w.shape[0], count),
        device=wp.device_from_torch(world.device),
        inputs=[
            wp.uint64(seed % 2**64),
            wp.uint64(stream % 2**64),
            wp.from_torch(w, dtype=wp.int64),
            wp.from_torch(e, dtype=wp.int64),
        ],
        outputs=[wp.from_torch(out, dtype=wp.float32)],
    )
    return out


def uniform(seed: int, world: torch.Tensor, episode: torch.Tensor, stream: int, count: int) -> torch.Tensor:
    """(N, count) float32 uniforms in [0, 1) for worlds ``world`` (N,) at episodes ``episode`` (N,)."""
    return _draw(_uniform_kernel, seed, world, episode, stream, count)


def normal(seed: int, world: torch.Tensor, episode: torch.Tensor, stream: int, count: int) -> torch.Tensor:
    """(N, count) float32 standard normals (Box-Muller over two uniform draws)."""
    return _draw(_normal_kernel, seed, world, episode, stream, count)
