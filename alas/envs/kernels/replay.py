"""Fixed launch sequences over bound torch tensors, replayed once per control step (a captured graph where allowed).

A graph records array addresses, so everything a sequence reads or writes is *bound*: a torch tensor reached through
a getter (``lambda: env.sub_t0``), viewed once as a zero-copy Warp array. The env updates bound tensors in place.
Before every replay the getters are called again: a getter that returns another tensor than the bound one (an owner
re-bound its attribute, as rsl_rl's runner does with ``episode_length_buf`` at start) rebuilds the views and the
graph is captured again. Correctness never depends on the owners; speed does (``Replay.captures`` counts captures).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import warp as wp


class Bindings:
    """Named zero-copy Warp views of torch tensors, each reached through a getter (see the module docstring)."""

    def __init__(self):
        self._getters: dict[str, tuple[Callable[[], torch.Tensor], object]] = {}
        self.tensors: dict[str, torch.Tensor] = {}
        self.arrays: dict[str, wp.array] = {}
        self.version = 0  # bumped whenever a view is rebuilt

    def add(self, name: str, getter: Callable[[], torch.Tensor], dtype=None) -> None:
        """Bind ``getter()``'s tensor as ``name``; ``dtype`` a Warp vector type viewing its last axis (wp.vec3 on
        (..., 3)), else the tensor's scalar type. Each name is bound once."""
        if name in self._getters:
            raise ValueError(f"Bindings: {name!r} is already bound; a second tensor needs another name")
        self._getters[name] = (getter, dtype)
        self.version += 1

    def refresh(self) -> int:
        """Re-read every getter and rebuild the views of tensors that changed; returns ``version``."""
        for name, (getter, dtype) in self._getters.items():
            t = getter()
            if t is self.tensors.get(name):
                continue
            if not t.is_contiguous():
                raise ValueError(f"bound tensor {name!r} {tuple(t.shape)} is not contiguous")
            self.tensors[name] = t
            self.arrays[name] = wp.from_torch(t, dtype=dtype)
            self.version += 1
        return self.version


class Replay:
    """``issue(arrays)`` (Warp launches on ``device`` over ``bindings.arrays`` only) run once per call.

    With ``graph`` the first call after a (re)binding runs the launches eagerly (loading their modules), then captures
    them; later calls replay the capture (``wp.capture_launch``: a CUDA graph on GPU, Warp's recorded launch stream on
    CPU). Without ``graph`` every call issues the launches. Either way no value comes back to the host."""

    def __init__(self, device: wp.Device, issue: Callable[[dict], None], bindings: Bindings, graph: bool):
        self.device, self.issue, self.bindings, self.graph = device, issue, bindings, graph
        self._graph, self._version = None, -1  # the capture and the bindings' version it was captured with
        self.captures = 0  # graphs captured so far: 1 in steady state, one more per re-binding

    @torch.compiler.disable  # warp launches: one clean graph break when a caller runs under torch.compile
    def __call__(self) -> None:
        version = self.bindings.refresh()
        if version != self._version:
            self._graph, self._version = None, version
        with wp.ScopedDevice(self.device):
            if self._graph is not None:
                wp.capture_launch(self._graph)
                return
            self.issue(self.bindings.arrays)
            if self.graph:
                with wp.ScopedCapture(device=self.device) as cap:
                    self.issue(self.bindings.arrays)
                self._graph = cap.graph
                self.captures += 1
