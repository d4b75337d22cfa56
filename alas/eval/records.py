"""Episode record schema of the evaluator: one record per evaluated episode.

A record is what the rollout side hands to the metric layer. Invariants
(checked in ``EpisodeRecord.__post_init__``, violations raise ``RecordError``
naming the field):

* ``plan`` is a non-empty list of skills from ``SKILLS``, in execution order.
* ``outcome`` and ``success_time_s`` have one entry per plan subtask.
* ``outcome[i]`` is 0.0, 0.5 or 1.0; 0.5 (grasped but not transported) is
  allowed only for a ``"carry"`` subtask.
* Subtasks run in order and a failed subtask stops the sequence: once
  ``outcome[i] < 1`` every later outcome is 0.0 (so a carry grasp-only 0.5
  also ends the sequence).
* ``success_time_s[i]`` is a time (s) exactly when ``outcome[i] == 1``, else
  None; success times are non-negative, non-decreasing and not later than
  ``total_time_s``.
* ``fall`` and ``timeout`` are not both true, and an episode whose every
  subtask succeeded has neither (it ended at the last success).
* ``foot_slide_m_s`` and ``pelvis_tilt_deg`` (``alas.eval.motion``) are None
  (not measured) or finite and >= 0.
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Iterable

SKILLS = ("follow", "carry", "climb", "sit")
OUTCOMES = (0.0, 0.5, 1.0)
_TIME_TOL_S = 1e-6


class RecordError(ValueError):
    """An invalid episode record; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass
class EpisodeRecord:
    """One evaluated episode (see the module docstring for the invariants)."""

    task: str
    plan: list[str]
    outcome: list[float]
    success_time_s: list[float | None]
    fall: bool
    timeout: bool
    total_time_s: float
    seed: int
    scene_id: int
    world: int
    episode: int
    method: str = ""
    train_seed: int = -1
    trial: int = -1  # held-out trial index (layout and rotation derive from it); -1: unknown
    foot_slide_m_s: float | None = None  # mean speed of a standing foot (alas.eval.motion); None: not measured
    pelvis_tilt_deg: float | None = None  # mean pelvis tilt from upright (alas.eval.motion); None: not measured

    def __post_init__(self) -> None:
        _check_types(self)
        self.outcome = [float(o) for o in self.outcome]
        self.success_time_s = [None if t is None else float(t) for t in self.success_time_s]
        self.total_time_s = float(self.total_time_s)
        _check_semantics(self)

    def to_json(self) -> str:
        """One-line JSON object with every field."""
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> "EpisodeRecord":
        """Inverse of ``to_json``; unknown or missing keys raise ``RecordError``."""
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise RecordError("<json>", f"not valid JSON ({exc.msg} at column {exc.colno})") from None
        if not isinstance(obj, dict):
            raise RecordError("<json>", f"expected a JSON object, got {type(obj).__name__}")
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(obj) - set(names))
        if unknown:
            raise RecordError(unknown[0], "unknown field")
        for f in fields(cls):
            if f.default is MISSING and f.name not in obj:
                raise RecordError(f.name, "missing field")
        return cls(**obj)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x) -> bool:
    return (isinstance(x, (int, float)) and not isinstance(x, bool)) and math.isfinite(x)


def _check_types(r: EpisodeRecord) -> None:
    for name in ("task", "method"):
        if not isinstance(getattr(r, name), str):
            raise RecordError(name, f"expected str, got {getattr(r, name)!r}")
    if not r.task:
        raise RecordError("task", "empty task name")
    for name in ("seed", "scene_id", "world", "episode", "train_seed", "trial"):
        if not _is_int(getattr(r, name)):
            raise RecordError(name, f"expected int, got {getattr(r, name)!r}")
    for name in ("fall", "timeout"):
        if not isinstance(getattr(r, name), bool):
            raise RecordError(name, f"expected bool, got {getattr(r, name)!r}")
    if not _is_num(r.total_time_s) or r.total_time_s < 0:
        raise RecordError("total_time_s", f"expected a finite time >= 0, got {r.total_time_s!r}")
    for name in ("plan", "outcome", "success_time_s"):
        if not isinstance(getattr(r, name), list):
            raise RecordError(name, f"expected list, got {getattr(r, name)!r}")
    if not r.plan:
        raise RecordError("plan", "empty plan")
    for i, skill in enumerate(r.plan):
        if skill not in SKILLS:
            raise RecordError("plan", f"subtask {i} is {skill!r}, expected one of {SKILLS}")
    for name in ("outcome", "success_time_s"):
        if len(getattr(r, name)) != len(r.plan):
            raise RecordError(name, f"has {len(getattr(r, name))} entries for a plan of {len(r.plan)}")
    for i, o in enumerate(r.outcome):
        if not _is_num(o):
            raise RecordError("outcome", f"subtask {i}: expected a number, got {o!r}")
    for i, t in enumerate(r.success_time_s):
        if t is not None and (not _is_num(t) or t < 0):
            raise RecordError("success_time_s", f"subtask {i}: expected None or a time >= 0, got {t!r}")
    for name in ("foot_slide_m_s", "pelvis_tilt_deg"):
        v = getattr(r, name)
        if v is not None and (not _is_num(v) or v < 0):
            raise RecordError(name, f"expected None or a finite value >= 0, got {v!r}")


def _check_semantics(r: EpisodeRecord) -> None:
    stopped_at = None  # index of the first subtask that did not fully succeed
    for i, (skill, o) in enumerate(zip(r.plan, r.outcome)):
        if o not in OUTCOMES:
            raise RecordError("outcome", f"subtask {i} ({skill}) is {o}, expected one of {OUTCOMES}")
        if o == 0.5 and skill != "carry":
            raise RecordError("outcome", f"subtask {i} ({skill}) is 0.5; only carry has a grasp-only 0.5")
        if stopped_at is not None and o > 0:
            raise RecordError(
                "outcome",
                f"subtask {i} ({skill}) is {o} after subtask {stopped_at} ended the sequence "
                f"with {r.outcome[stopped_at]}",
            )
        if o < 1 and stopped_at is None:
            stopped_at = i
    last = 0.0
    for i, (o, t) in enumerate(zip(r.outcome, r.success_time_s)):
        if (o == 1.0) != (t is not None):
            raise RecordError("success_time_s", f"subtask {i}: outcome {o} but success time {t!r}")
        if t is None:
            continue
        if t < last - _TIME_TOL_S:
            raise RecordError("success_time_s", f"subtask {i} succeeded at {t} s, before the previous one ({last} s)")
        if t > r.total_time_s + _TIME_TOL_S:
            raise RecordError("success_time_s", f"subtask {i} succeeded at {t} s, after total_time_s {r.total_time_s}")
        last = t
    if r.fall and r.timeout:
        raise RecordError("timeout", "an episode cannot both fall and time out")
    if stopped_at is None and (r.fall or r.timeout):
        raise RecordError("fall" if r.fall else "timeout", "all subtasks succeeded, so the episode ended there")


def write_jsonl(path: str | Path, records: Iterable[EpisodeRecord]) -> None:
    """Write one JSON record per line (overwrites ``path``)."""
    with open(path, "w", encoding="utf-8") as fh:
        for rec in records:
            fh.write(rec.to_json() + "\n")


def read_jsonl(path: str | Path) -> list[EpisodeRecord]:
    """Read records written by ``write_jsonl``; blank lines are skipped.

    A malformed line raises ``ValueError("<path>:<line>: <field>: <reason>")``.
    """
    out = []
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                out.append(EpisodeRecord.from_json(line))
            except RecordError as exc:
                raise ValueError(f"{path}:{lineno}: {exc}") from exc
    return out
