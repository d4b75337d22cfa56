"""The paper's published numbers (Tables 1-3 of alas_paper.tex) and a consistency check.

Values are transcribed verbatim from the .tex as ``PaperValue(mean, std)``
(std None where the paper gives none). Table 2 subtask columns follow
``TABLE2_SLOTS``; a slot is None where the paper prints "-" (LH2 has no climb).

``check_paper`` recomputes, from the published subtask rates, the quantities
the paper derives by formula (LH Success = mean of subtask rates, SGR, EGR) and
a few cross-table identities. Published values have 2 decimals, so each input
x stands for the interval [x - 0.005, x + 0.005]; a published derived value is
*consistent* when its own interval overlaps the interval the formula gives
from the input intervals (interval arithmetic). Known results: LH Success and
EGR reproduce for CML/TokenHSI/ALAS, while the HLR/PULSE LH Success values,
all Table 2 LH3 SGR values, the Table 3 "Full" LH (0.58 vs Table 2's 0.59) and
the PULSE/HLR times above the 120 s limit do not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from alas.eval.metrics import DEFAULT_TIME_CAP_S

PAPER_PLANS = {
    "lh1": ("follow", "carry", "climb", "sit"),
    "lh2": ("follow", "carry", "follow", "sit"),
    "lh3": ("follow", "carry", "follow", "climb", "sit"),
}
TABLE1_ROWS = ("follow", "carry", "climb", "sit", "lh1")
TABLE2_SLOTS = ("follow", "carry", "follow", "climb", "sit")
TABLE3_TASK = "lh3"
HALF_UNIT = 0.005  # half of the last printed digit of a 2-decimal value


@dataclass(frozen=True)
class PaperValue:
    """A published mean ± std (std None when the paper prints no std)."""

    mean: float
    std: float | None = None


def _pv(mean: float, std: float | None = None) -> PaperValue:
    return PaperValue(mean, std)


# Table 1: success rates, LH1 task, 10 seeds.
TABLE1: dict[str, dict[str, PaperValue]] = {
    "CML": {
        "follow": _pv(0.95, 0.03),
        "carry": _pv(0.25, 0.08),
        "climb": _pv(0.00, 0.00),
        "sit": _pv(0.00, 0.00),
        "lh1": _pv(0.30, 0.07),
    },
    "TokenHSI": {
        "follow": _pv(1.00, 0.01),
        "carry": _pv(1.00, 0.02),
        "climb": _pv(0.19, 0.06),
        "sit": _pv(0.01, 0.02),
        "lh1": _pv(0.55, 0.09),
    },
    "ALAS": {
        "follow": _pv(0.98, 0.02),
        "carry": _pv(0.97, 0.03),
        "climb": _pv(0.51, 0.04),
        "sit": _pv(0.42, 0.05),
        "lh1": _pv(0.72, 0.04),
    },
}


@dataclass(frozen=True)
class Table2Row:
    """One method on one LH task; ``subtasks`` aligned with ``TABLE2_SLOTS``."""

    subtasks: tuple[PaperValue | None, ...]
    time_s: PaperValue
    lh: PaperValue
    sgr: PaperValue
    egr: PaperValue


TABLE2: dict[str, dict[str, Table2Row]] = {
    "lh2": {
        "HLR": Table2Row(
            (_pv(0.91, 0.05), _pv(0.42, 0.09), _pv(0.10, 0.03), None, _pv(0.00, 0.00)),
            _pv(115.2, 12.4),
            _pv(0.28, 0.08),
            _pv(0.00, 0.00),
            _pv(0.62, 0.10),
        ),
        "PULSE": Table2Row(
            (_pv(0.88, 0.06), _pv(0.35, 0.11), _pv(0.08, 0.04), None, _pv(0.00, 0.00)),
            _pv(128.5, 15.1),
            _pv(0.21, 0.07),
            _pv(0.00, 0.00),
            _pv(0.55, 0.12),
        ),
        "TokenHSI": Table2Row(
            (_pv(1.00, 0.01), _pv(0.56, 0.08), _pv(0.13, 0.03), None, _pv(0.01, 0.02)),
            _pv(99.0, 8.5),
            _pv(0.42, 0.09),
            _pv(0.01, 0.02),
            _pv(0.76, 0.07),
        ),
        "ALAS": Table2Row(
            (_pv(1.00, 0.01), _pv(0.96, 0.03), _pv(0.67, 0.05), None, _pv(0.16, 0.05)),
            _pv(85.0, 6.2),
            _pv(0.70, 0.05),
            _pv(0.08, 0.02),
            _pv(0.97, 0.02),
        ),
    },
    "lh3": {
        "HLR": Table2Row(
            (_pv(0.89, 0.06), _pv(0.38, 0.10), _pv(0.15, 0.04), _pv(0.05, 0.03), _pv(0.00, 0.00)),
            _pv(120.8, 14.2),
            _pv(0.25, 0.07),
            _pv(0.45, 0.08),
            _pv(0.58, 0.11),
        ),
        "PULSE": Table2Row(
            (_pv(0.85, 0.08), _pv(0.31, 0.09), _pv(0.12, 0.05), _pv(0.02, 0.02), _pv(0.00, 0.00)),
            _pv(135.2, 18.3),
            _pv(0.18, 0.08),
            _pv(0.38, 0.09),
            _pv(0.50, 0.13),
        ),
        "TokenHSI": Table2Row(
            (_pv(1.00, 0.01), _pv(0.50, 0.07), _pv(0.21, 0.03), _pv(0.20, 0.06), _pv(0.00, 0.00)),
            _pv(102.9, 9.2),
            _pv(0.38, 0.09),
            _pv(0.67, 0.07),
            _pv(0.69, 0.08),
        ),
        "ALAS": Table2Row(
            (_pv(1.00, 0.01), _pv(0.95, 0.03), _pv(0.50, 0.06), _pv(0.40, 0.06), _pv(0.10, 0.04)),
            _pv(97.6, 7.1),
            _pv(0.59, 0.06),
            _pv(0.13, 0.03),
            _pv(0.81, 0.05),
        ),
    },
}


@dataclass(frozen=True)
class Table3Row:
    """One ablation configuration on LH3 (no std published)."""

    config: str
    egr: float
    sgr: float
    lh: float


TABLE3: dict[str, Table3Row] = {
    "Full": Table3Row("ALAS (Full Framework)", 0.81, 0.13, 0.58),
    "A1": Table3Row("w/o Env. Branch", 0.64, 0.12, 0.41),
    "A2": Table3Row("w/o Skill Branch", 0.74, 0.05, 0.38),
    "A3": Table3Row("w/o Adaptive Fusion (Concat)", 0.78, 0.09, 0.48),
}


@dataclass(frozen=True)
class PaperCheck:
    """A published value vs the value its formula gives from other published values.

    ``low``/``high`` bound the recomputed value given 2-decimal rounding of the
    inputs; ``consistent`` is whether [published ± HALF_UNIT] meets [low, high].
    """

    table: str
    task: str
    method: str
    quantity: str
    published: float
    recomputed: float
    low: float
    high: float
    consistent: bool


def _iv(x: float) -> tuple[float, float]:
    return max(0.0, x - HALF_UNIT), x + HALF_UNIT


def _mean_iv(ivs: list[tuple[float, float]]) -> tuple[float, float]:
    return sum(a for a, _ in ivs) / len(ivs), sum(b for _, b in ivs) / len(ivs)


def _div_iv(num: tuple[float, float], den: tuple[float, float]) -> tuple[float, float]:
    if den[0] <= 0:
        return -math.inf, math.inf
    return num[0] / den[1], num[1] / den[0]


def _check(table, task, method, quantity, published, recomputed, bounds) -> PaperCheck:
    lo, hi = bounds
    ok = published + HALF_UNIT >= lo and published - HALF_UNIT <= hi
    return PaperCheck(table, task, method, quantity, published, recomputed, lo, hi, ok)


def paper_sgr(slots: dict[str, float | None]) -> tuple[float, tuple[float, float]]:
    """SGR point value and rounding interval from first-follow/carry/climb/sit rates (None -> 0)."""
    f, c, cl, s = (slots[k] for k in ("follow", "carry", "climb", "sit"))
    zero = (0.0, 0.0)
    num = _mean_iv([_iv(cl) if cl is not None else zero, _iv(s) if s is not None else zero])
    den = _mean_iv([_iv(f), _iv(c)])
    point = ((cl or 0.0) + (s or 0.0)) / (f + c)
    return point, _div_iv(num, den)


def check_paper(time_limit_s: float = DEFAULT_TIME_CAP_S) -> list[PaperCheck]:
    """Every formula-derived published value re-derived from the published inputs.

    Checks: Table 1 LH1 = mean of skills; Table 2 LH Success = mean of its
    subtasks, SGR by formula (first follow, absent climb = 0), EGR = LH /
    Table 1 LH1 (only methods in Table 1), Time <= ``time_limit_s``; Table 3
    "Full" equals Table 2 ALAS LH3 (EGR, SGR, LH) and its EGR = LH / LH1.
    """
    out = []
    for method, rows in TABLE1.items():
        skills = [rows[k].mean for k in ("follow", "carry", "climb", "sit")]
        out.append(
            _check("table1", "lh1", method, "lh", rows["lh1"].mean, sum(skills) / 4, _mean_iv([_iv(x) for x in skills]))
        )
    for task, methods in TABLE2.items():
        for method, row in methods.items():
            present = [v.mean for v in row.subtasks if v is not None]
            out.append(
                _check(
                    "table2",
                    task,
                    method,
                    "lh",
                    row.lh.mean,
                    sum(present) / len(present),
                    _mean_iv([_iv(x) for x in present]),
                )
            )
            first: dict[str, float | None] = {"climb": None, "sit": None}
            for slot, v in zip(TABLE2_SLOTS, row.subtasks):
                if v is not None and first.get(slot) is None:
                    first[slot] = v.mean
            point, bounds = paper_sgr(first)
            out.append(_check("table2", task, method, "sgr", row.sgr.mean, point, bounds))
            if method in TABLE1:
                lh1 = TABLE1[method]["lh1"].mean
                out.append(
                    _check(
                        "table2",
                        task,
                        method,
                        "egr",
                        row.egr.mean,
                        row.lh.mean / lh1,
                        _div_iv(_iv(row.lh.mean), _iv(lh1)),
                    )
                )
            t = row.time_s.mean
            out.append(
                PaperCheck(
                    "table2",
                    task,
                    method,
                    "time_within_limit",
                    t,
                    min(t, time_limit_s),
                    0.0,
                    time_limit_s,
                    t <= time_limit_s,
                )
            )
    full, alas3 = TABLE3["Full"], TABLE2[TABLE3_TASK]["ALAS"]
    for q, pub, other in (
        ("egr", full.egr, alas3.egr.mean),
        ("sgr", full.sgr, alas3.sgr.mean),
        ("lh", full.lh, alas3.lh.mean),
    ):
        out.append(_check("table3", TABLE3_TASK, "Full", f"{q}_equals_table2", pub, other, (other, other)))
    lh1 = TABLE1["ALAS"]["lh1"].mean
    out.append(_check("table3", TABLE3_TASK, "Full", "egr", full.egr, full.lh / lh1, _div_iv(_iv(full.lh), _iv(lh1))))
    return out


def paper_mismatches(time_limit_s: float = DEFAULT_TIME_CAP_S) -> list[PaperCheck]:
    """The ``check_paper`` entries that are not consistent."""
    return [c for c in check_paper(time_limit_s) if not c.consistent]
