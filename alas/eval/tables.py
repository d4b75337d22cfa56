"""Markdown / LaTeX tables laid out like the paper's Tables 1-3, and CSV of cells.

Every table function takes the ``CellMetrics`` list from ``metrics.summarize``
and the methods to show (in column/row order). Values print as "0.98±0.02"
(mean only when a cell has a single seed, "n/a" when undefined, "-" for a
subtask the task does not have). ``with_paper=True`` writes each cell as
"ours (paper)" with the paper's published value; ``paper_names`` maps our
method names to the paper's keys ("ALAS", "TokenHSI", ... for Tables 1-2;
"Full", "A1", ... for Table 3; identity by default); cells with no published
value show "ours (-)". LaTeX output is a bare ``tabular`` with ``\\hline``
rules (no extra packages), "±" written as ``$\\pm$``.
"""

from __future__ import annotations

import csv
import io
import math
from typing import Collection, Mapping, Sequence

from alas.eval import paper
from alas.eval.metrics import REFERENCE_TASK, CellMetrics, Stat, find_cell, skill_rates

_LATEX_ESCAPES = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
}
_SKILL_LABEL = {"follow": "Follow", "carry": "Carry", "climb": "Climb", "sit": "Sit"}


def _pv(v: paper.PaperValue | float | None, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, float)):
        return f"{v:.{digits}f}"
    return f"{v.mean:.{digits}f}" if v.std is None else f"{v.mean:.{digits}f}±{v.std:.{digits}f}"


def _cell(ours: Stat | None, pub, with_paper: bool, digits: int = 2) -> str:
    text = "-" if ours is None else ours.fmt(digits)
    return f"{text} ({_pv(pub, digits)})" if with_paper else text


def align(plan: Sequence[str], slots: Sequence[str] = paper.TABLE2_SLOTS) -> list[int | None]:
    """For each slot, the index of the plan subtask shown there (None: '-').

    Plan subtasks are matched to slots greedily in order; raises ValueError if
    the plan does not fit the slot sequence (e.g. a skill out of order).
    """
    out: list[int | None] = [None] * len(slots)
    j = 0
    for i, skill in enumerate(plan):
        while j < len(slots) and slots[j] != skill:
            j += 1
        if j == len(slots):
            raise ValueError(f"plan {list(plan)} does not fit the columns {list(slots)}")
        out[j] = i
        j += 1
    return out


def _render(
    header: list[str],
    rows: list[list[str]],
    fmt: str,
    rules_before: Collection[int] = (),
    align_spec: str | None = None,
) -> str:
    """Rows as a Markdown or LaTeX table; ``rules_before`` = row indices preceded by \\hline (LaTeX)."""
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    if fmt != "latex":
        raise ValueError(f"fmt must be 'markdown' or 'latex', got {fmt!r}")

    def tex(s: str) -> str:
        return "".join(_LATEX_ESCAPES.get(ch, ch) for ch in s).replace("±", r"$\pm$")

    spec = align_spec or "l" + "c" * (len(header) - 1)
    lines = [rf"\begin{{tabular}}{{{spec}}}", r"\hline", " & ".join(tex(h) for h in header) + r" \\", r"\hline"]
    for i, r in enumerate(rows):
        if i in rules_before:
            lines.append(r"\hline")
        lines.append(" & ".join(tex(c) for c in r) + r" \\")
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def table1(
    cells: Sequence[CellMetrics],
    methods: Sequence[str],
    fmt: str = "markdown",
    with_paper: bool = False,
    paper_names: Mapping[str, str] | None = None,
    skill_source: str = REFERENCE_TASK,
    strict: bool = False,
) -> str:
    """Table 1: rows Follow/Carry/Climb/Sit/LH1, one column per method.

    Skill rows come from ``metrics.skill_rates(cells, m, skill_source)``; the
    LH1 row is the lh1 cell's ``lh_mean`` (``lh_strict`` if ``strict``).
    """
    names = paper_names or {}
    header = ["Task / Skill"] + list(methods)
    rows = []
    for skill in ("follow", "carry", "climb", "sit"):
        row = [_SKILL_LABEL[skill]]
        for m in methods:
            pub = paper.TABLE1.get(names.get(m, m), {}).get(skill)
            row.append(_cell(skill_rates(cells, m, skill_source).get(skill), pub, with_paper))
        rows.append(row)
    row = ["LH1"]
    for m in methods:
        c = find_cell(cells, m, "lh1")
        ours = None if c is None else (c.lh_strict if strict else c.lh_mean)
        row.append(_cell(ours, paper.TABLE1.get(names.get(m, m), {}).get("lh1"), with_paper))
    rows.append(row)
    return _render(header, rows, fmt, rules_before={4})


def table2(
    cells: Sequence[CellMetrics],
    methods: Sequence[str],
    tasks: Sequence[str] = ("lh2", "lh3"),
    fmt: str = "markdown",
    with_paper: bool = False,
    paper_names: Mapping[str, str] | None = None,
    strict: bool = False,
) -> str:
    """Table 2: per task and method, subtasks in ``paper.TABLE2_SLOTS`` columns, Time(s)
    (``time_all``, capped), LH Success (``lh_mean``; ``lh_strict`` and ``egr_strict``
    if ``strict``), SGR, EGR. Missing (method, task) cells are skipped."""
    names = paper_names or {}
    header = (
        ["Exp.", "Method"] + [_SKILL_LABEL[s] for s in paper.TABLE2_SLOTS] + ["Time(s)", "LH Success", "SGR", "EGR"]
    )
    rows, rules = [], set()
    for task in tasks:
        first = True
        for m in methods:
            c = find_cell(cells, m, task)
            if c is None:
                continue
            if first and rows:
                rules.add(len(rows))
            pub = paper.TABLE2.get(task, {}).get(names.get(m, m))
            row = [task.upper() if first else "", m]
            for k, idx in enumerate(align(c.plan)):
                p = None if pub is None else pub.subtasks[k]
                row.append("-" if idx is None else _cell(c.subtask_rates[idx], p, with_paper))
            lh, egr = (c.lh_strict, c.egr_strict) if strict else (c.lh_mean, c.egr)
            row.append(_cell(c.time_all, pub and pub.time_s, with_paper, digits=1))
            row.append(_cell(lh, pub and pub.lh, with_paper))
            row.append(_cell(c.sgr, pub and pub.sgr, with_paper))
            row.append(_cell(egr, pub and pub.egr, with_paper))
            rows.append(row)
            first = False
    return _render(header, rows, fmt, rules_before=rules, align_spec="c|l|" + "c" * 9)


def table3(
    cells: Sequence[CellMetrics],
    methods: Sequence[str],
    labels: Mapping[str, str] | None = None,
    task: str = paper.TABLE3_TASK,
    fmt: str = "markdown",
    with_paper: bool = False,
    paper_names: Mapping[str, str] | None = None,
    strict: bool = False,
) -> str:
    """Table 3: ablations on ``task`` (LH3); rows = methods (ID = method name,
    Configuration = ``labels[m]``), columns EGR, SGR, LH (mean-of-subtasks, or strict)."""
    names, labels = paper_names or {}, labels or {}
    rows = []
    for m in methods:
        c = find_cell(cells, m, task)
        if c is None:
            continue
        pub = paper.TABLE3.get(names.get(m, m))
        lh, egr = (c.lh_strict, c.egr_strict) if strict else (c.lh_mean, c.egr)
        rows.append(
            [
                m,
                labels.get(m, m),
                _cell(egr, pub and pub.egr, with_paper),
                _cell(c.sgr, pub and pub.sgr, with_paper),
                _cell(lh, pub and pub.lh, with_paper),
            ]
        )
    return _render(["ID", "Configuration", "EGR", "SGR", "LH"], rows, fmt, align_spec="c|l|ccc")


_CSV_STATS = (
    "lh_mean",
    "lh_strict",
    "carry_grasp",
    "carry_transport",
    "time_all",
    "time_success",
    "fall_rate",
    "timeout_rate",
    "sgr",
    "egr",
    "egr_strict",
    "foot_slide",
    "pelvis_tilt",
)


def cells_csv(cells: Sequence[CellMetrics]) -> str:
    """CSV text, one row per cell: method, task, plan ('+'-joined), n_seeds, n_trials,
    ``<stat>_mean/_std`` for each scalar stat, then ``subtask<i>_skill/_mean/_std`` up to
    the longest plan (empty where a plan is shorter). NaN prints as 'nan'."""
    width = max((len(c.plan) for c in cells), default=0)
    header = ["method", "task", "plan", "n_seeds", "n_trials"]
    header += [f"{s}_{k}" for s in _CSV_STATS for k in ("mean", "std")]
    header += [f"subtask{i}_{k}" for i in range(width) for k in ("skill", "mean", "std")]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for c in cells:
        row = [c.method, c.task, "+".join(c.plan), len(c.train_seeds), c.n_trials]
        for s in _CSV_STATS:
            st = getattr(c, s)
            row += [_num(st.mean), _num(st.std)]
        for i in range(width):
            if i < len(c.plan):
                row += [c.plan[i], _num(c.subtask_rates[i].mean), _num(c.subtask_rates[i].std)]
            else:
                row += ["", "", ""]
        w.writerow(row)
    return buf.getvalue()


def _num(x: float) -> str:
    return "nan" if math.isnan(x) else repr(float(x))


def write_csv(path, cells: Sequence[CellMetrics]) -> None:
    """Write ``cells_csv(cells)`` to ``path``."""
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(cells_csv(cells))
