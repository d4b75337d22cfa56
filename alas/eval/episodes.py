"""Env episode extras -> ``EpisodeRecord`` s, and the collector that picks the evaluated trials.

The env contract (``alas.envs.make_env(..., held_out=True)``): after every
``env.step``, ``extras["records"]`` holds tensors for ALL N worlds:

* ``done`` (N,) bool: the world finished an attempt at this step;
* ``outcome`` (N, K) float in {0, 0.5, 1}; ``success_time`` (N, K) float s,
  NaN where the subtask did not succeed;
* ``fall``, ``timeout`` (N,) bool; ``total_time`` (N,) float s;
* ``layout`` (N,) long scene id; ``trial`` (N,) long trial index;
  ``episode`` (N,) long.

Optional: ``foot_slide``, ``pelvis_tilt`` (N,) float, NaN where not measured
(``alas.eval.motion``, added by the evaluation rollout).

Only rows with ``done`` are read. World w's j-th held-out attempt is trial
``w + j * N``, so the trials 0..n-1 are the same for every method; the
collector keeps exactly those and ignores attempts of higher trial index.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch

from alas.eval.records import EpisodeRecord, RecordError

EPISODE_KEYS = ("done", "outcome", "success_time", "fall", "timeout", "total_time", "layout", "trial", "episode")
MOTION_KEYS = {"foot_slide": "foot_slide_m_s", "pelvis_tilt": "pelvis_tilt_deg"}  # optional key -> record field


def plan_skills(env) -> tuple[str, ...]:
    """The env's plan as a tuple of skill names (``env.plan`` is a ``Plan`` or already a tuple)."""
    return tuple(getattr(env.plan, "skills", env.plan))


def episode_records(
    ep: Mapping[str, torch.Tensor], plan: Sequence[str], task: str, seed: int, method: str = "", train_seed: int = -1
) -> list[EpisodeRecord]:
    """One record per world with ``ep["done"]``, in world order (one host transfer when any is done).

    Raises ``KeyError`` naming a missing key, ``ValueError`` when ``outcome`` /
    ``success_time`` do not have ``len(plan)`` columns or a world's row is not a
    valid record (the message names world, trial and field).
    """
    missing = [k for k in EPISODE_KEYS if k not in ep]
    if missing:
        raise KeyError(f"extras['records'] lacks {missing} (has {sorted(ep)})")
    done = ep["done"].bool()
    if not bool(done.any()):
        return []
    ids = done.nonzero().flatten()
    rows = {k: ep[k][ids].detach().cpu() for k in (*EPISODE_KEYS, *MOTION_KEYS) if k != "done" and k in ep}
    for k in ("outcome", "success_time"):
        if rows[k].ndim != 2 or rows[k].shape[1] != len(plan):
            raise ValueError(
                f"extras['records']['{k}'] has shape {tuple(ep[k].shape)}, expected (N, {len(plan)}) "
                f"for the plan {list(plan)}"
            )
    cols = {k: v.tolist() for k, v in rows.items()}
    out = []
    for i, w in enumerate(ids.tolist()):
        try:
            out.append(
                EpisodeRecord(
                    task=task,
                    plan=list(plan),
                    outcome=cols["outcome"][i],
                    success_time_s=[None if math.isnan(t) else t for t in cols["success_time"][i]],
                    fall=bool(cols["fall"][i]),
                    timeout=bool(cols["timeout"][i]),
                    total_time_s=cols["total_time"][i],
                    seed=int(seed),
                    scene_id=int(cols["layout"][i]),
                    world=int(w),
                    episode=int(cols["episode"][i]),
                    method=method,
                    train_seed=int(train_seed),
                    trial=int(cols["trial"][i]),
                    **{
                        field: None if math.isnan(cols[k][i]) else cols[k][i]
                        for k, field in MOTION_KEYS.items()
                        if k in cols
                    },
                )
            )
        except RecordError as e:
            raise ValueError(
                f"extras['records'] of world {w} (trial {cols['trial'][i]}) is not a valid episode record: {e}"
            ) from e
    return out


class EpisodeCollector:
    """Records of the trials ``0 .. num_trials - 1`` of one (method, checkpoint, task) rollout.

    ``add`` is called after every step; attempts with trial index >= ``num_trials``
    are dropped, a trial finished twice is an error (the env broke the
    trial-index contract). ``records()`` is sorted by trial index.
    """

    def __init__(
        self, num_trials: int, plan: Sequence[str], task: str, seed: int, method: str = "", train_seed: int = -1
    ):
        if num_trials < 1:
            raise ValueError(f"num_trials must be >= 1, got {num_trials}")
        self.num_trials = num_trials
        self._meta = dict(plan=tuple(plan), task=task, seed=seed, method=method, train_seed=train_seed)
        self._by_trial: dict[int, EpisodeRecord] = {}

    def add(self, ep: Mapping[str, torch.Tensor]) -> int:
        """Convert the finished worlds of one step; return how many wanted trials were added."""
        added = 0
        for rec in episode_records(ep, **self._meta):
            if rec.trial >= self.num_trials:
                continue
            if rec.trial < 0:
                raise ValueError(f"world {rec.world} reported trial index {rec.trial}")
            if rec.trial in self._by_trial:
                raise ValueError(
                    f"trial {rec.trial} finished twice (worlds {self._by_trial[rec.trial].world} and "
                    f"{rec.world}): the env must give world w the trials w + j * num_envs"
                )
            self._by_trial[rec.trial] = rec
            added += 1
        return added

    @property
    def complete(self) -> bool:
        return len(self._by_trial) == self.num_trials

    def missing(self) -> list[int]:
        """Trial indices not finished yet."""
        return [t for t in range(self.num_trials) if t not in self._by_trial]

    def records(self) -> list[EpisodeRecord]:
        return [self._by_trial[t] for t in sorted(self._by_trial)]
