"""PNG figures of the evaluation (matplotlib, Agg backend, imported lazily).

* ``plot_skill_bars``: the paper's skill comparison figure, grouped bars of
  Follow/Carry/Climb/Sit/LH1 success per method, error bars = std across seeds.
* ``plot_generalisation``: EGR and SGR per method on LH2/LH3 (two panels).
* ``plot_learning_curves``: scalars from TensorBoard event directories, one
  subplot per tag, one line per run directory.

Each function writes ``path`` and returns it; NaN values are drawn as missing
bars (height 0, no error bar). Learning curves of training runs from the shell:

    python -m alas.eval.plots runs/a runs/b --tags Train/mean_reward /success/follow --out curves.png
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from alas.eval.metrics import REFERENCE_TASK, CellMetrics, Stat, find_cell, skill_rates


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _val(st: Stat | None) -> tuple[float, float]:
    if st is None or math.isnan(st.mean):
        return 0.0, 0.0
    return st.mean, 0.0 if math.isnan(st.std) else st.std


def _grouped_bars(ax, groups: Sequence[str], series: dict[str, list[Stat | None]]) -> None:
    width = 0.8 / max(len(series), 1)
    for k, (name, stats) in enumerate(series.items()):
        vals = [_val(s) for s in stats]
        xs = [i + (k - (len(series) - 1) / 2) * width for i in range(len(groups))]
        ax.bar(xs, [v for v, _ in vals], width, yerr=[e for _, e in vals], capsize=3, label=name)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups)
    ax.legend(fontsize="small")


def plot_skill_bars(
    cells: Sequence[CellMetrics], methods: Sequence[str], path: str | Path, skill_source: str = REFERENCE_TASK
) -> Path:
    """Grouped bars: Follow, Carry, Climb, Sit (``metrics.skill_rates``) and LH1 (``lh_mean``)."""
    plt = _pyplot()
    groups = ["Follow", "Carry", "Climb", "Sit", "LH1"]
    series = {}
    for m in methods:
        rates = skill_rates(cells, m, skill_source)
        lh1 = find_cell(cells, m, "lh1")
        series[m] = [rates.get(s) for s in ("follow", "carry", "climb", "sit")] + [lh1 and lh1.lh_mean]
    fig, ax = plt.subplots(figsize=(7, 4))
    _grouped_bars(ax, groups, series)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def plot_generalisation(
    cells: Sequence[CellMetrics], methods: Sequence[str], path: str | Path, tasks: Sequence[str] = ("lh2", "lh3")
) -> Path:
    """Two panels (EGR, SGR), groups = tasks, bars = methods, error bars = std."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, metric in zip(axes, ("egr", "sgr")):
        series = {m: [getattr(c, metric) if (c := find_cell(cells, m, t)) else None for t in tasks] for m in methods}
        _grouped_bars(ax, [t.upper() for t in tasks], series)
        ax.set_title(metric.upper())
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def read_scalars(logdir: str | Path, tags: Sequence[str]) -> dict[str, tuple[list[int], list[float]]]:
    """{tag: (steps, values)} of scalar tags in one TensorBoard run directory.

    Raises KeyError listing the available tags when a tag is absent.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})  # 0 = keep every point
    acc.Reload()
    available = acc.Tags()["scalars"]
    out = {}
    for tag in tags:
        if tag not in available:
            raise KeyError(f"tag {tag!r} not in {logdir}; scalar tags: {sorted(available)}")
        events = acc.Scalars(tag)
        out[tag] = ([e.step for e in events], [e.value for e in events])
    return out


def plot_learning_curves(
    logdirs: str | Path | Sequence[str | Path],
    tags: Sequence[str],
    path: str | Path,
    labels: Sequence[str] | None = None,
) -> Path:
    """One subplot per tag (stacked vertically), one line per run directory."""
    plt = _pyplot()
    runs = [logdirs] if isinstance(logdirs, (str, Path)) else list(logdirs)
    labels = list(labels) if labels is not None else [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"{len(labels)} labels for {len(runs)} runs")
    data = [read_scalars(run, tags) for run in runs]
    fig, axes = plt.subplots(len(tags), 1, figsize=(7, 2.5 * len(tags)), squeeze=False)
    for ax, tag in zip(axes[:, 0], tags):
        for scalars, label in zip(data, labels):
            ax.plot(*scalars[tag], label=label)
        ax.set_title(tag)
        ax.set_xlabel("step")
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def main(argv: Sequence[str] | None = None) -> None:
    import argparse

    p = argparse.ArgumentParser(description="Learning curves (one subplot per tag) of TensorBoard run directories.")
    p.add_argument("logdirs", nargs="+", help="run directories holding events.out.tfevents.*")
    p.add_argument("--tags", nargs="+", default=["Train/mean_reward", "Train/mean_episode_length"])
    p.add_argument("--labels", nargs="+", default=None, help="one legend label per run directory")
    p.add_argument("--out", default="learning_curves.png")
    args = p.parse_args(argv)
    print(plot_learning_curves(args.logdirs, args.tags, args.out, args.labels))


if __name__ == "__main__":
    main()
