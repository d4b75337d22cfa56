"""The env's work after the physics as one CUDA graph (``sim.graph_env``).

``HSIEnv.step`` runs ~920 small torch ops and a dozen Warp launches after the physics graph; at 4,096 worlds each
touches a few kB. Whether launching them or computing them is the cost is open: fusing the torch ops with
``sim.compile_env=inductor`` took only 10 % of the env's own time (H100, docs/measurements.md), and the Warp
launches were never timed one by one. A CUDA graph replays all of them as one launch, which settles it, but it
replays them on the device addresses it saw at capture, and the env rebinds its state every step
(``self.x = torch.where(...)`` makes a new tensor). So:

- The captured step ends by copying every state tensor it rebound back into the tensor that was bound before the
  step, and binding that one again. After every replay each state path (an attribute or dict key reached from the
  env, e.g. ``env.trackers["grasped"]``) holds the same tensor object, at the same address, with the new values.
- Before each replay, a path rebound from outside (``load_state_dict``, an eval or test script) is copied into the
  fixed tensor, which is bound again, so the graph sees it.
- The outputs are cloned after each replay: rsl_rl keeps the observations of step t until after step t+1 (its
  storage copies them then) and its logger keeps every step's log dict until the iteration ends.
- A host value (int, float, bool) reached from the env that changes during a step would be frozen by the graph:
  that is an error, found at capture.

On CPU there is no graph: the same bookkeeping runs around an eager call (the tests check it against the eager env
there). The first ``warmup`` calls run eagerly, so lazily built state exists before the capture.
"""

from __future__ import annotations

from typing import Callable

import torch
import warp as wp
from tensordict import TensorDict

Path = tuple[tuple[bool, object], ...]  # (is_item, key) steps from the env: item = dict / TensorDict key

_HOST_TYPES = (bool, int, float)


def _children(obj):
    """(is_item, key, value) of a container the walk enters: dicts, TensorDicts and objects of alas classes."""
    if isinstance(obj, (dict, TensorDict)):
        return [(True, k, v) for k, v in obj.items()]
    if type(obj).__module__.startswith("alas.") and hasattr(obj, "__dict__") and not isinstance(obj, StepGraph):
        return [(False, k, v) for k, v in vars(obj).items()]
    return []


def leaves(root, depth: int = 4) -> dict[Path, object]:
    """Every tensor and host scalar reachable from ``root`` through :func:`_children`, by path (each object once)."""
    out: dict[Path, object] = {}
    seen = {id(root)}

    def walk(obj, path: Path, d: int) -> None:
        for is_item, key, value in _children(obj):
            p = path + ((is_item, key),)
            if isinstance(value, torch.Tensor) or isinstance(value, _HOST_TYPES):
                out[p] = value
            elif d > 0 and id(value) not in seen:
                seen.add(id(value))
                walk(value, p, d - 1)

    walk(root, (), depth)
    return out


def get_path(root, path: Path):
    obj = root
    for is_item, key in path:
        obj = obj[key] if is_item else getattr(obj, key)
    return obj


def set_path(root, path: Path, value) -> None:
    parent = get_path(root, path[:-1])
    is_item, key = path[-1]
    if is_item:
        parent[key] = value
    else:
        setattr(parent, key, value)


def name(path: Path) -> str:
    return "env" + "".join(f"[{k!r}]" if item else f".{k}" for item, k in path)


def _same(a, b) -> bool:
    return a == b or (a != a and b != b)  # NaN equals NaN here


class StepGraph:
    """``fn(a)`` of ``env`` replayed as one CUDA graph; see the module docstring.

    ``fn`` is ``HSIEnv._after_physics``: ``a`` (N, A) actions -> (obs TensorDict, rewards (N,), dones (N,),
    extras) with ``extras["log"]`` a dict of 0-d tensors and every other extra a tensor or a dict of tensors.
    """

    def __init__(self, env, fn: Callable, warmup: int = 3):
        self.env, self.fn, self.warmup = env, fn, warmup
        self.device = torch.device(env.device)
        self.calls = 0
        self.graph: torch.cuda.CUDAGraph | None = None
        self._static: dict[Path, torch.Tensor] | None = None  # state path -> its fixed tensor
        self._static_storage: set[int] = set()  # data pointers of the fixed tensors' storages
        self._host: dict[Path, object] = {}
        self._a: torch.Tensor | None = None
        self._out = None
        self._log_keys: tuple[str, ...] = ()
        self._log_vec: torch.Tensor | None = None  # (L,) the log scalars of the last step, packed
        cuda = self.device.type == "cuda"
        self._ts = torch.cuda.Stream(device=self.device) if cuda else None  # capture stream (torch and Warp)
        self._ws = wp.stream_from_torch(self._ts) if cuda else None

    @property
    def captured(self) -> bool:
        return self._static is not None

    def __call__(self, a: torch.Tensor):
        if not self.captured:
            if self.calls < self.warmup:
                self.calls += 1
                if self._ts is not None and self.calls == self.warmup:
                    return self._on_capture_stream(a)  # lazy per-stream setup (cuBLAS) happens before capture
                return self.fn(a)
            self._capture(a)
        self._adopt()
        self._a.copy_(a)
        if self.graph is not None:
            self.graph.replay()
        else:  # CPU: the same bookkeeping around an eager call
            self._run_and_bind_back()
            self._check_host(leaves(self.env))
        self.calls += 1
        return self._outputs()

    def _outputs(self):
        """Fresh copies of the last step's outputs (the graph overwrites its own at the next replay)."""
        obs, rew, done, extras = self._out
        fresh = {k: ({kk: vv.clone() for kk, vv in v.items()} if isinstance(v, dict) else v.clone())
                 for k, v in extras.items() if k != "log"}
        fresh["log"] = dict(zip(self._log_keys, self._log_vec.clone().unbind()))
        return obs.clone(), rew.clone(), done.clone(), fresh

    def _capture(self, a: torch.Tensor) -> None:
        state = leaves(self.env)
        self._static = {p: v for p, v in state.items() if isinstance(v, torch.Tensor)}
        self._host = {p: v for p, v in state.items() if not isinstance(v, torch.Tensor)}
        normal: dict[int, torch.Tensor] = {}  # shared tensors stay shared
        with torch.inference_mode(False):  # fixed tensors take in-place copies in and outside inference mode
            for p, v in self._static.items():
                if v.is_inference():
                    self._static[p] = normal.setdefault(id(v), v.clone())
                    set_path(self.env, p, self._static[p])
        self._static_storage = {t.untyped_storage().data_ptr() for t in self._static.values()}
        self._a = a.detach().clone()
        if self.device.type != "cuda":
            return
        torch.cuda.synchronize(self.device)
        ts, ws = self._ts, self._ws
        self.graph = torch.cuda.CUDAGraph()
        with wp.ScopedStream(ws), torch.cuda.graph(self.graph, stream=ts, capture_error_mode="thread_local"):
            wp.capture_begin(stream=ws, force_module_load=False, external=True,
                             capture_mode=wp.CaptureMode.THREAD_LOCAL)
            try:
                self._run_and_bind_back()
            finally:
                wp.capture_end(stream=ws)
        self._check_host(leaves(self.env))

    def _on_capture_stream(self, a: torch.Tensor):
        """One eager step on the capture stream, ordered after and before the work on torch's current stream (the
        legacy default stream, which Warp's blocking stream, where the physics runs, is ordered with)."""
        current = torch.cuda.current_stream(self.device)
        self._ts.wait_stream(current)
        with torch.cuda.stream(self._ts), wp.ScopedStream(self._ws):
            out = self.fn(a)
        current.wait_stream(self._ts)
        return out

    def _run_and_bind_back(self) -> None:
        """Run the step on the fixed action tensor, pack its log, then copy every rebound state tensor into its
        fixed one."""
        self._out = self.fn(self._a)
        log = self._out[3]["log"]
        self._log_keys = tuple(log)
        self._log_vec = torch.stack([v.float() for v in log.values()])
        written: dict[int, torch.Tensor] = {}
        moves = []  # (path, fixed, new)
        for p, fixed in self._static.items():
            try:
                new = get_path(self.env, p)
            except (AttributeError, KeyError):
                raise RuntimeError(f"sim.graph_env: {name(p)} disappeared during a step; the env's state must "
                                   "keep its structure") from None
            if new is fixed:
                continue
            if not isinstance(new, torch.Tensor) or new.shape != fixed.shape or new.dtype != fixed.dtype:
                raise RuntimeError(f"sim.graph_env: a step rebound {name(p)} from {tuple(fixed.shape)} {fixed.dtype} "
                                   f"to {getattr(new, 'shape', type(new))}; state must keep its shape and dtype")
            if written.setdefault(id(fixed), new) is not new:
                raise RuntimeError(f"sim.graph_env: {name(p)} shares its tensor with another state path, and a "
                                   "step rebound the two to different tensors")
            moves.append((p, fixed, new))
        # a new value that is (a view of) another path's fixed tensor is read before any copy overwrites it
        moves = [(p, fixed, new.clone() if new.untyped_storage().data_ptr() in self._static_storage else new)
                 for p, fixed, new in moves]
        for p, fixed, new in moves:
            fixed.copy_(new)
            set_path(self.env, p, fixed)

    def _adopt(self) -> None:
        """Copy state rebound from outside since the last step into the fixed tensors, and bind those again."""
        for p, fixed in self._static.items():
            cur = get_path(self.env, p)
            if cur is not fixed:
                fixed.copy_(cur)
                set_path(self.env, p, fixed)

    def _check_host(self, after: dict[Path, object]) -> None:
        changed = [(p, v, after.get(p)) for p, v in self._host.items() if not _same(after.get(p), v)]
        if changed:
            p, old, new = changed[0]
            raise RuntimeError(f"sim.graph_env: {name(p)} changed on the host during a step ({old!r} -> {new!r}); "
                               "a CUDA graph would freeze it. Keep per-step state in device tensors.")
