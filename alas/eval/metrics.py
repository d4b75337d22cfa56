"""Metrics of the paper's evaluation, as pure functions on ``EpisodeRecord`` lists.

Two levels:

* ``SeedMetrics``: one (method, task, train_seed) group of trials.
* ``CellMetrics``: one (method, task) cell, each metric as mean ± std over the
  cell's training seeds (the paper's ± is across 10 training seeds).

Conventions (all stated again where they are implemented):

* Subtask success rate = mean outcome over the trials, so a carry grasp-only
  counts 0.5 (the paper's rule). ``carry_grasp`` (outcome >= 0.5) and
  ``carry_transport`` (outcome == 1) are reported for the FIRST carry of the
  plan; NaN if the plan has no carry.
* ``lh_mean`` is the paper's "LH Success": the mean of the row's subtask
  success rates (this reproduces every ALAS/TokenHSI/CML LH value of Tables 1-2).
  ``lh_strict`` is the fraction of trials in which every subtask scored 1.
* Times are capped at ``time_cap_s`` (120 s, the paper's limit) per trial;
  ``time_all`` averages all trials, ``time_success`` only strict successes
  (NaN if none).
* SGR = mean(S_climb, S_sit) / mean(S_follow, S_carry) with the FIRST follow
  and FIRST carry of the plan. A plan without climb (LH2) or without sit
  counts that rate as 0, as the paper does (its LH2 SGR 0.08 = (0 + 0.16)/2 /
  ((1.00 + 0.96)/2)). A plan without follow or carry has no SGR (NaN).
* EGR_i = LH_i / LH_ref with LH_ref the same method's ``reference_task``
  ("lh1") result of the SAME training seed; defined for tasks whose name
  starts with "lh". ``egr`` uses ``lh_mean``, ``egr_strict`` uses ``lh_strict``.
* Every x / 0 is NaN (never inf, never an exception).
* Std across seeds is the SAMPLE std (ddof=1) by default: the seeds are a
  sample of the training-seed distribution. One seed gives std NaN. Per-seed
  NaN values (e.g. no success in a seed for ``time_success``) are left out of
  the mean and std; ``Stat.n`` counts the seeds that contributed.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from alas.eval.records import EpisodeRecord

DEFAULT_TIME_CAP_S = 120.0
DEFAULT_DDOF = 1
REFERENCE_TASK = "lh1"


def ratio(num: float, den: float) -> float:
    """num / den, NaN when den == 0 or either side is NaN."""
    if den == 0 or math.isnan(num) or math.isnan(den):
        return math.nan
    return num / den


def _first_rate(plan: Sequence[str], rates: Sequence[float], skill: str, missing: float) -> float:
    return rates[plan.index(skill)] if skill in plan else missing


def sgr(plan: Sequence[str], rates: Sequence[float]) -> float:
    """Skill generalisation rate from subtask rates in plan order (module docstring)."""
    follow = _first_rate(plan, rates, "follow", math.nan)
    carry = _first_rate(plan, rates, "carry", math.nan)
    climb = _first_rate(plan, rates, "climb", 0.0)
    sit = _first_rate(plan, rates, "sit", 0.0)
    return ratio((climb + sit) / 2, (follow + carry) / 2)


@dataclass(frozen=True)
class SeedMetrics:
    """Metrics of one (method, task, train_seed) group of ``n`` trials; rates in [0, 1]."""

    method: str
    task: str
    train_seed: int
    plan: tuple[str, ...]
    n: int
    subtask_rates: tuple[float, ...]
    carry_grasp: float
    carry_transport: float
    lh_mean: float
    lh_strict: float
    time_all: float
    time_success: float
    fall_rate: float
    timeout_rate: float
    sgr: float
    foot_slide: float  # m/s, mean over the episodes that measured it (NaN: none did)
    pelvis_tilt: float  # deg, the same


def _mean_measured(values: Iterable[float | None]) -> float:
    """Mean of the values that are not None (NaN when none is)."""
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else math.nan


def seed_metrics(records: Sequence[EpisodeRecord], time_cap_s: float = DEFAULT_TIME_CAP_S) -> SeedMetrics:
    """Metrics of one group; all records must share method, task, train_seed and plan."""
    if not records:
        raise ValueError("seed_metrics needs at least one record")
    r0 = records[0]
    key = (r0.method, r0.task, r0.train_seed, tuple(r0.plan))
    for r in records:
        if (r.method, r.task, r.train_seed, tuple(r.plan)) != key:
            raise ValueError(f"mixed group: {key} vs {(r.method, r.task, r.train_seed, tuple(r.plan))}")
    plan = key[3]
    out = np.array([r.outcome for r in records], dtype=float)  # (n, len(plan))
    rates = tuple(float(x) for x in out.mean(axis=0))
    strict = np.all(out == 1.0, axis=1)
    times = np.minimum(np.array([r.total_time_s for r in records]), time_cap_s)
    if "carry" in plan:
        c = out[:, plan.index("carry")]
        grasp, transport = float(np.mean(c >= 0.5)), float(np.mean(c == 1.0))
    else:
        grasp = transport = math.nan
    return SeedMetrics(
        method=key[0],
        task=key[1],
        train_seed=key[2],
        plan=plan,
        n=len(records),
        subtask_rates=rates,
        carry_grasp=grasp,
        carry_transport=transport,
        lh_mean=float(np.mean(rates)),
        lh_strict=float(strict.mean()),
        time_all=float(times.mean()),
        time_success=float(times[strict].mean()) if strict.any() else math.nan,
        fall_rate=float(np.mean([r.fall for r in records])),
        timeout_rate=float(np.mean([r.timeout for r in records])),
        sgr=sgr(plan, rates),
        foot_slide=_mean_measured(r.foot_slide_m_s for r in records),
        pelvis_tilt=_mean_measured(r.pelvis_tilt_deg for r in records),
    )


def per_seed(records: Iterable[EpisodeRecord], time_cap_s: float = DEFAULT_TIME_CAP_S) -> list[SeedMetrics]:
    """``seed_metrics`` of every (method, task, train_seed) group, sorted by that key."""
    groups: dict[tuple, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        groups[(r.method, r.task, r.train_seed)].append(r)
    return [seed_metrics(groups[k], time_cap_s) for k in sorted(groups)]


@dataclass(frozen=True)
class Stat:
    """Mean and std over ``n`` seeds with finite values (NaN mean when n == 0)."""

    mean: float
    std: float
    n: int

    def fmt(self, digits: int = 2) -> str:
        """'0.98±0.02'; just the mean when std is NaN; 'n/a' when the mean is NaN."""
        if math.isnan(self.mean):
            return "n/a"
        if math.isnan(self.std):
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f}±{self.std:.{digits}f}"


def mean_std(values: Iterable[float], ddof: int = DEFAULT_DDOF) -> Stat:
    """Stat of the finite values; std is NaN when fewer than ddof + 1 values."""
    v = np.array([x for x in values if not math.isnan(x)], dtype=float)
    if v.size == 0:
        return Stat(math.nan, math.nan, 0)
    std = float(v.std(ddof=ddof)) if v.size > ddof else math.nan
    return Stat(float(v.mean()), std, int(v.size))


@dataclass(frozen=True)
class CellMetrics:
    """One (method, task) cell: every field a ``Stat`` across training seeds."""

    method: str
    task: str
    plan: tuple[str, ...]
    train_seeds: tuple[int, ...]
    n_trials: int
    subtask_rates: tuple[Stat, ...]
    carry_grasp: Stat
    carry_transport: Stat
    lh_mean: Stat
    lh_strict: Stat
    time_all: Stat
    time_success: Stat
    fall_rate: Stat
    timeout_rate: Stat
    sgr: Stat
    egr: Stat
    egr_strict: Stat
    foot_slide: Stat
    pelvis_tilt: Stat


_SEED_STATS = (
    "carry_grasp",
    "carry_transport",
    "lh_mean",
    "lh_strict",
    "time_all",
    "time_success",
    "fall_rate",
    "timeout_rate",
    "sgr",
    "foot_slide",
    "pelvis_tilt",
)


def aggregate(
    seeds: Sequence[SeedMetrics], reference_task: str = REFERENCE_TASK, ddof: int = DEFAULT_DDOF
) -> list[CellMetrics]:
    """Cells (sorted by method, task) from per-seed metrics; EGR pairs seeds by train_seed."""
    by_key = {(s.method, s.task, s.train_seed): s for s in seeds}
    cells: dict[tuple[str, str], list[SeedMetrics]] = defaultdict(list)
    for s in seeds:
        cells[(s.method, s.task)].append(s)
    out = []
    for (method, task), group in sorted(cells.items()):
        plans = {s.plan for s in group}
        if len(plans) != 1:
            raise ValueError(f"cell ({method}, {task}) mixes plans {sorted(plans)}")
        egr, egr_strict = [], []
        if task.startswith("lh"):
            for s in group:
                ref = by_key.get((method, reference_task, s.train_seed))
                if ref is not None:
                    egr.append(ratio(s.lh_mean, ref.lh_mean))
                    egr_strict.append(ratio(s.lh_strict, ref.lh_strict))
        plan = group[0].plan
        out.append(
            CellMetrics(
                method=method,
                task=task,
                plan=plan,
                train_seeds=tuple(s.train_seed for s in group),
                n_trials=sum(s.n for s in group),
                subtask_rates=tuple(mean_std([s.subtask_rates[i] for s in group], ddof) for i in range(len(plan))),
                egr=mean_std(egr, ddof),
                egr_strict=mean_std(egr_strict, ddof),
                **{f: mean_std([getattr(s, f) for s in group], ddof) for f in _SEED_STATS},
            )
        )
    return out


def summarize(
    records: Iterable[EpisodeRecord],
    time_cap_s: float = DEFAULT_TIME_CAP_S,
    reference_task: str = REFERENCE_TASK,
    ddof: int = DEFAULT_DDOF,
) -> list[CellMetrics]:
    """Records -> cells: ``aggregate(per_seed(records))``."""
    return aggregate(per_seed(records, time_cap_s), reference_task, ddof)


def find_cell(cells: Sequence[CellMetrics], method: str, task: str) -> CellMetrics | None:
    """The (method, task) cell, or None."""
    return next((c for c in cells if c.method == method and c.task == task), None)


def skill_rates(cells: Sequence[CellMetrics], method: str, source: str = REFERENCE_TASK) -> dict[str, Stat]:
    """Per-skill success of a method, as in the paper's Table 1.

    ``source`` is an LH task (default "lh1"): the rate of each skill's first
    occurrence in that task's plan (the paper's Table 1 skill rows, whose mean
    is its LH1 value). ``source="single"`` reads each skill from its own
    single-skill task cell (task name == skill). Missing skills are absent.
    """
    if source == "single":
        return {
            k: c.subtask_rates[0]
            for k in ("follow", "carry", "climb", "sit")
            if (c := find_cell(cells, method, k)) is not None
        }
    cell = find_cell(cells, method, source)
    if cell is None:
        return {}
    out: dict[str, Stat] = {}
    for skill, st in zip(cell.plan, cell.subtask_rates):
        out.setdefault(skill, st)
    return out
