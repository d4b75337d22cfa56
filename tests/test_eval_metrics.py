"""Tests of alas.eval: records, metrics (hand-computed answers), paper numbers, tables, plots."""

from __future__ import annotations

import csv
import io
import json
import math
import re

import pytest

from alas.eval import metrics, paper, tables
from alas.eval.records import EpisodeRecord, RecordError, read_jsonl, write_jsonl

LH1 = ["follow", "carry", "climb", "sit"]
LH2 = ["follow", "carry", "follow", "sit"]


def rec(task, plan, outcome, total, fall=False, timeout=False, method="m", train_seed=0, episode=0):
    """A record whose success times are spread evenly up to ``total``."""
    n_ok = sum(o == 1.0 for o in outcome)
    times = [total * (i + 1) / max(n_ok, 1) if o == 1.0 else None for i, o in enumerate(outcome)]
    return EpisodeRecord(
        task=task,
        plan=list(plan),
        outcome=list(outcome),
        success_time_s=times,
        fall=fall,
        timeout=timeout,
        total_time_s=total,
        seed=episode,
        scene_id=0,
        world=episode,
        episode=episode,
        method=method,
        train_seed=train_seed,
    )


def lh1_seed0(method="m"):
    return [
        rec("lh1", LH1, [1, 1, 1, 1], 40.0, method=method, episode=0),
        rec("lh1", LH1, [1, 0.5, 0, 0], 30.0, fall=True, method=method, episode=1),
        rec("lh1", LH1, [1, 1, 0, 0], 150.0, timeout=True, method=method, episode=2),  # capped to 120
        rec("lh1", LH1, [0, 0, 0, 0], 10.0, fall=True, method=method, episode=3),
    ]


def lh1_seed1(method="m"):
    return [
        rec("lh1", LH1, [1, 1, 1, 1], 50.0, method=method, train_seed=1, episode=0),
        rec("lh1", LH1, [1, 1, 1, 0], 120.0, timeout=True, method=method, train_seed=1, episode=1),
    ]


def lh2_seed0(method="m"):
    return [
        rec("lh2", LH2, [1, 1, 0, 0], 60.0, timeout=True, method=method, episode=0),
        rec("lh2", LH2, [1, 1, 1, 1], 90.0, method=method, episode=1),
        rec("lh2", LH2, [1, 1, 1, 0], 70.0, fall=True, method=method, episode=2),
    ]


# ---------------------------------------------------------------- records


def test_record_validation_errors():
    with pytest.raises(RecordError) as e:
        rec("lh1", LH1, [0.5, 0, 0, 0], 10.0, fall=True)
    assert e.value.field == "outcome" and "only carry" in str(e.value)
    with pytest.raises(RecordError, match="ended the sequence"):
        rec("lh1", LH1, [1, 0, 1, 0], 10.0, fall=True)
    with pytest.raises(RecordError, match="ended the sequence"):  # grasp-only carry ends it
        rec("lh1", LH1, [1, 0.5, 1, 0], 10.0, fall=True)
    with pytest.raises(RecordError) as e:
        rec("lh1", LH1, [1, 0.7, 0, 0], 10.0)
    assert e.value.field == "outcome"
    with pytest.raises(RecordError) as e:
        rec("lh1", LH1, [1, 1, 1], 10.0)
    assert e.value.field in ("outcome", "success_time_s")
    with pytest.raises(RecordError) as e:
        rec("lh1", ["follow", "jump"], [1, 0], 10.0)
    assert e.value.field == "plan"
    with pytest.raises(RecordError) as e:
        rec("lh1", LH1, [1, 1, 1, 1], 10.0, fall=True)
    assert e.value.field == "fall"
    with pytest.raises(RecordError) as e:
        EpisodeRecord("lh1", LH1, [1, 0, 0, 0], [5.0, 6.0, None, None], True, False, 10.0, 0, 0, 0, 0)
    assert e.value.field == "success_time_s"
    with pytest.raises(RecordError) as e:
        EpisodeRecord("lh1", LH1, [1, 1, 0, 0], [5.0, 12.0, None, None], True, False, 10.0, 0, 0, 0, 0)
    assert e.value.field == "success_time_s"


def test_jsonl_round_trip(tmp_path):
    recs = lh1_seed0() + lh2_seed0("other")
    p = tmp_path / "eps.jsonl"
    write_jsonl(p, recs)
    assert read_jsonl(p) == recs


def test_jsonl_malformed_line_names_file_line_and_field(tmp_path):
    good = lh1_seed0()[0]
    bad = json.loads(good.to_json())
    bad["outcome"] = [1, 1, 0.5, 0]  # 0.5 on climb
    p = tmp_path / "bad.jsonl"
    p.write_text(good.to_json() + "\n\n" + json.dumps(bad) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{p}:3: outcome")):
        read_jsonl(p)
    p.write_text(good.to_json() + "\n{not json\n")
    with pytest.raises(ValueError, match=re.escape(f"{p}:2: <json>")):
        read_jsonl(p)
    missing = json.loads(good.to_json())
    del missing["fall"]
    p.write_text(json.dumps(missing) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{p}:1: fall: missing")):
        read_jsonl(p)
    wrong = json.loads(good.to_json())
    wrong["fall"] = "no"
    p.write_text(json.dumps(wrong) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{p}:1: fall: expected bool")):
        read_jsonl(p)


# ---------------------------------------------------------------- metrics


def test_seed_metrics_hand_computed():
    s = metrics.seed_metrics(lh1_seed0())
    assert s.n == 4
    assert s.subtask_rates == pytest.approx((0.75, 0.625, 0.25, 0.25))  # carry: (1 + .5 + 1 + 0) / 4
    assert s.carry_grasp == pytest.approx(0.75)
    assert s.carry_transport == pytest.approx(0.5)
    assert s.lh_mean == pytest.approx(1.875 / 4)
    assert s.lh_strict == pytest.approx(0.25)
    assert s.time_all == pytest.approx((40 + 30 + 120 + 10) / 4)  # 150 s capped at 120
    assert s.time_success == pytest.approx(40.0)
    assert s.fall_rate == pytest.approx(0.5)
    assert s.timeout_rate == pytest.approx(0.25)
    assert s.sgr == pytest.approx(((0.25 + 0.25) / 2) / ((0.75 + 0.625) / 2))
    capped = metrics.seed_metrics(lh1_seed0(), time_cap_s=35.0)
    assert capped.time_all == pytest.approx((35 + 30 + 35 + 10) / 4)
    assert capped.time_success == pytest.approx(35.0)


def test_seed_metrics_rejects_mixed_group():
    with pytest.raises(ValueError, match="mixed group"):
        metrics.seed_metrics(lh1_seed0() + lh1_seed1())


def test_sgr_uses_first_follow_and_zero_climb():
    s = metrics.seed_metrics(lh2_seed0())
    assert s.subtask_rates == pytest.approx((1.0, 1.0, 2 / 3, 1 / 3))
    # first follow (1.0), not the second (2/3, which would give 0.2); no climb -> 0
    assert s.sgr == pytest.approx(((0 + 1 / 3) / 2) / ((1.0 + 1.0) / 2))
    assert math.isnan(metrics.sgr(["climb"], [1.0]))  # no follow/carry
    assert math.isnan(metrics.sgr(["follow", "carry", "sit"], [0.0, 0.0, 0.0]))
    assert math.isnan(metrics.ratio(1.0, 0.0))


def test_aggregate_mean_std_and_egr():
    recs = lh1_seed0() + lh1_seed1() + lh2_seed0()
    cells = metrics.summarize(recs)
    c1 = metrics.find_cell(cells, "m", "lh1")
    assert c1.train_seeds == (0, 1) and c1.n_trials == 6
    lh = [1.875 / 4, (1 + 1 + 1 + 0.5) / 4]
    assert c1.lh_mean.mean == pytest.approx(sum(lh) / 2)
    assert c1.lh_mean.std == pytest.approx(abs(lh[1] - lh[0]) / math.sqrt(2))  # sample std, ddof=1
    pop = metrics.summarize(recs, ddof=0)
    assert metrics.find_cell(pop, "m", "lh1").lh_mean.std == pytest.approx(abs(lh[1] - lh[0]) / 2)
    assert c1.lh_strict.mean == pytest.approx((0.25 + 0.5) / 2)
    assert c1.subtask_rates[3].mean == pytest.approx((0.25 + 0.5) / 2)
    assert c1.time_success.mean == pytest.approx((40 + 50) / 2)
    assert c1.egr.mean == pytest.approx(1.0) and c1.egr.n == 2
    c2 = metrics.find_cell(cells, "m", "lh2")
    # EGR pairs train seeds: only seed 0 has LH2 -> one value, std NaN
    assert c2.egr.mean == pytest.approx(0.75 / (1.875 / 4)) and c2.egr.n == 1
    assert math.isnan(c2.egr.std)
    assert c2.egr_strict.mean == pytest.approx((1 / 3) / 0.25)
    assert c2.lh_mean.fmt() == "0.75"


def test_egr_divide_by_zero_is_nan_and_skipped():
    recs = [rec("lh1", LH1, [1, 0, 0, 0], 20.0, fall=True)] + lh2_seed0()
    c2 = metrics.find_cell(metrics.summarize(recs), "m", "lh2")
    assert c2.egr.mean == pytest.approx(0.75 / 0.25)
    assert c2.egr_strict.n == 0 and math.isnan(c2.egr_strict.mean)  # LH1 strict success is 0
    assert c2.egr_strict.fmt() == "n/a"


def test_single_skill_task_and_skill_rates():
    recs = [rec("climb", ["climb"], [1], 5.0), rec("climb", ["climb"], [0], 5.0, fall=True)] + lh1_seed0()
    cells = metrics.summarize(recs)
    c = metrics.find_cell(cells, "m", "climb")
    assert math.isnan(c.sgr.mean) and c.egr.n == 0 and math.isnan(c.carry_grasp.mean)
    assert metrics.skill_rates(cells, "m", "single")["climb"].mean == pytest.approx(0.5)
    assert metrics.skill_rates(cells, "m")["carry"].mean == pytest.approx(0.625)


# ---------------------------------------------------------------- paper numbers


def _check(task, method, quantity, table="table2"):
    return next(
        c for c in paper.check_paper() if (c.table, c.task, c.method, c.quantity) == (table, task, method, quantity)
    )


def test_paper_lh_and_egr_recomputed():
    t1 = paper.TABLE1["ALAS"]
    assert round(sum(t1[k].mean for k in ("follow", "carry", "climb", "sit")) / 4, 2) == 0.72
    lh1 = _check("lh1", "ALAS", "lh", table="table1")
    assert lh1.consistent and round(lh1.recomputed, 2) == 0.72
    lh2 = _check("lh2", "ALAS", "lh")
    assert lh2.consistent and round(lh2.recomputed, 2) == 0.70
    egr2 = _check("lh2", "ALAS", "egr")
    assert egr2.consistent and round(egr2.recomputed, 2) == 0.97
    assert _check("lh2", "ALAS", "sgr").consistent  # 0.08 with climb = 0
    assert round(_check("lh2", "ALAS", "sgr").recomputed, 2) == 0.08
    assert _check("lh3", "TokenHSI", "egr").consistent


def test_paper_mismatches_detected():
    bad = {(c.table, c.task, c.method, c.quantity) for c in paper.paper_mismatches()}
    assert ("table2", "lh3", "ALAS", "sgr") in bad
    assert ("table2", "lh3", "TokenHSI", "sgr") in bad
    assert ("table2", "lh2", "ALAS", "sgr") not in bad
    assert ("table3", "lh3", "Full", "lh_equals_table2") in bad  # 0.58 vs 0.59
    assert ("table2", "lh2", "PULSE", "time_within_limit") in bad  # 128.5 s > 120 s
    assert ("table2", "lh2", "HLR", "lh") in bad  # 0.28 vs mean 0.36
    assert not any(m in ("ALAS", "TokenHSI", "CML") and q in ("lh", "egr") for _, _, m, q in bad)
    assert _check("lh3", "ALAS", "sgr").recomputed == pytest.approx(0.25 / 0.975)


# ---------------------------------------------------------------- tables


@pytest.fixture
def cells():
    recs = lh1_seed0("alas") + lh1_seed1("alas") + lh2_seed0("alas") + lh1_seed0("base")
    return metrics.summarize(recs)


def _md_rows(text):
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.strip().splitlines()]


def test_table1_markdown(cells):
    md = tables.table1(cells, ["alas", "base"])
    rows = _md_rows(md)
    assert rows[0] == ["Task / Skill", "alas", "base"]
    lh1 = next(r for r in rows if r[0] == "LH1")
    assert lh1[1] == "0.67±0.29" and lh1[2] == "0.47"  # base has one seed: no std
    follow = next(r for r in rows if r[0] == "Follow")
    assert follow[1] == "0.88±0.18"  # seeds 0.75 and 1.0
    with_p = tables.table1(cells, ["alas"], with_paper=True, paper_names={"alas": "ALAS"})
    assert "0.67±0.29 (0.72±0.04)" in with_p and "(0.51±0.04)" in with_p


def test_table2_and_table3(cells):
    rows = _md_rows(tables.table2(cells, ["alas", "base"], with_paper=True, paper_names={"alas": "ALAS"}))
    assert rows[0][:3] == ["Exp.", "Method", "Follow"] and len(rows[0]) == 11
    assert len(rows) == 3  # header, rule, one LH2 row (no LH3 cells, base has no LH2)
    r = rows[2]
    assert r[0] == "LH2" and r[1] == "alas"
    assert r[2] == "1.00 (1.00±0.01)" and r[4] == "0.67 (0.67±0.05)" and r[5] == "-"
    assert r[7] == "73.3 (85.0±6.2)"  # (60 + 90 + 70) / 3
    assert r[9] == "0.17 (0.08±0.02)" and r[10] == "1.60 (0.97±0.02)"
    t3 = _md_rows(
        tables.table3(
            cells, ["alas"], task="lh2", labels={"alas": "ALAS (Full)"}, with_paper=True, paper_names={"alas": "Full"}
        )
    )
    assert t3[2] == ["alas", "ALAS (Full)", "1.60 (0.81)", "0.17 (0.13)", "0.75 (0.58)"]
    with pytest.raises(ValueError, match="does not fit"):
        tables.align(["sit", "follow"])


def _check_latex(tex, ncols):
    assert tex.count(r"\begin{tabular}") == tex.count(r"\end{tabular}") == 1
    body = tex[tex.index(r"\begin{tabular}") : tex.index(r"\end{tabular}")].splitlines()[1:]
    rows = [line for line in body if line != r"\hline"]
    assert rows, "no rows"
    for line in rows:
        assert line.endswith(r"\\"), line
        assert line.count("&") - line.count(r"\&") == ncols - 1, line
        assert line.count("$") % 2 == 0 and "±" not in line
        assert line.count("{") == line.count("}")


def test_latex_structure(cells):
    t1 = tables.table1(cells, ["alas", "base"], fmt="latex", with_paper=True)
    _check_latex(t1, 3)
    assert r"0.67$\pm$0.29" in t1
    _check_latex(tables.table2(cells, ["alas"], tasks=("lh1", "lh2"), fmt="latex"), 11)
    _check_latex(tables.table3(cells, ["alas", "base"], task="lh1", labels={"base": "w/o x_y & z"}, fmt="latex"), 5)
    assert r"x\_y \& z" in tables.table3(cells, ["base"], task="lh1", labels={"base": "x_y & z"}, fmt="latex")
    with pytest.raises(ValueError):
        tables.table1(cells, ["alas"], fmt="html")


def test_cells_csv(cells, tmp_path):
    rows = list(csv.DictReader(io.StringIO(tables.cells_csv(cells))))
    r = next(r for r in rows if (r["method"], r["task"]) == ("alas", "lh1"))
    assert float(r["lh_mean_mean"]) == pytest.approx((1.875 / 4 + 0.875) / 2)
    assert r["plan"] == "follow+carry+climb+sit" and r["n_seeds"] == "2" and r["n_trials"] == "6"
    assert r["subtask1_skill"] == "carry" and float(r["subtask1_mean"]) == pytest.approx((0.625 + 1) / 2)
    b = next(r for r in rows if (r["method"], r["task"]) == ("base", "lh1"))
    assert b["lh_mean_std"] == "nan"
    tables.write_csv(tmp_path / "cells.csv", cells)
    assert (tmp_path / "cells.csv").read_text() == tables.cells_csv(cells)


# ---------------------------------------------------------------- plots

PNG = b"\x89PNG\r\n\x1a\n"


def test_bar_plots(cells, tmp_path):
    pytest.importorskip("matplotlib")
    from alas.eval import plots

    p = plots.plot_skill_bars(cells, ["alas", "base"], tmp_path / "skills.png")
    assert p.read_bytes()[:8] == PNG
    p = plots.plot_generalisation(cells, ["alas", "base"], tmp_path / "gen.png")
    assert p.read_bytes()[:8] == PNG


def test_learning_curves(tmp_path):
    pytest.importorskip("matplotlib")
    tb = pytest.importorskip("torch.utils.tensorboard")
    from alas.eval import plots

    run = tmp_path / "run0"
    w = tb.SummaryWriter(log_dir=str(run))
    for step in range(5):
        w.add_scalar("reward/mean", float(step), step)
        w.add_scalar("loss/value", 1.0 / (step + 1), step)
    w.close()
    steps, values = plots.read_scalars(run, ["reward/mean"])["reward/mean"]
    assert steps == [0, 1, 2, 3, 4] and values == pytest.approx([0, 1, 2, 3, 4])
    p = plots.plot_learning_curves(run, ["reward/mean", "loss/value"], tmp_path / "curves.png")
    assert p.read_bytes()[:8] == PNG
    with pytest.raises(KeyError, match="reward/mean"):
        plots.read_scalars(run, ["nope"])
    plots.main([str(run), "--tags", "loss/value", "--out", str(tmp_path / "cli.png")])  # python -m alas.eval.plots
    assert (tmp_path / "cli.png").read_bytes()[:8] == PNG
