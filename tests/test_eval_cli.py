"""Evaluation CLI (alas.eval.run), extras -> records (alas.eval.episodes) and alas.play, on the fake env.

The fake (tests/fake_env.py ``EpisodeFakeEnv``) finishes trial t after 2 + t % 3 steps with the known result
``scheduled_trial(t, plan)``, so every number in the outputs is known in advance.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import fake_env
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import alas.config
import alas.envs
import alas.train
from alas.algos.checkpoint import CheckpointError
from alas.eval import read_jsonl, run
from alas.eval.episodes import EpisodeCollector, episode_records
from alas.eval.render import Recording

REPO = Path(__file__).resolve().parents[1]
TASKS = ("lh1", "lh2", "lh3", "follow", "carry", "climb", "sit")
NAN = float("nan")


@pytest.fixture(scope="module")
def cfg_dir(tmp_path_factory) -> Path:
    """Stand-ins for the task/ and sim/ groups (searched after cfg/)."""
    d = tmp_path_factory.mktemp("cfg")
    (d / "task").mkdir()
    (d / "sim").mkdir()
    for t in TASKS:
        (d / "task" / f"{t}.yaml").write_text(f"name: {t}\niterations: 100\n")
    (d / "sim" / "default.yaml").write_text("num_envs_gpu: 4096\nnum_envs_cpu: 8\n")
    return d


@pytest.fixture(scope="module")
def runs(cfg_dir, tmp_path_factory) -> dict[int, Path]:
    """Run directories of 1-iteration mlp trainings on the fake env, training seeds 0 and 1."""
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(alas.envs, "make_env", fake_env.make_env, raising=False)
        for seed in (0, 1):
            d = tmp_path_factory.mktemp(f"run_s{seed}")
            cfg = alas.config.compose_config(
                [
                    f"hydra.searchpath=[file://{cfg_dir}]",
                    "task=lh1",
                    "model=mlp",
                    "device=cpu",
                    "num_envs=8",
                    f"run_dir={d}",
                    "log_interval=1000",
                    "max_iterations=1",
                    f"seed={seed}",
                ]
            )
            alas.train.train(cfg)
            out[seed] = d
    return out


@pytest.fixture(autouse=True)
def eval_env(monkeypatch):
    monkeypatch.setattr(alas.envs, "make_env", fake_env.make_eval_env, raising=False)


def eval_cfg(cfg_dir, tmp_path, *overrides):
    with initialize_config_dir(config_dir=alas.config.CFG_DIR, version_base="1.3"):
        return compose(
            "eval",
            overrides=[
                "device=cpu",
                "trials_per_seed=5",
                "num_envs=3",
                "tasks=[lh1,lh2,follow]",
                f"out_dir={tmp_path / 'out'}",
                "learning_curve_tags=[Loss/value]",
                *overrides,
            ],
        )


def evaluate(cfg_dir, cfg):
    with initialize_config_dir(config_dir=alas.config.CFG_DIR, version_base="1.3"):
        return run.evaluate(cfg, searchpath=[f"file://{cfg_dir}"])


# --------------------------------------------------------------------------- extras -> records


def hand_made_episode(**changes):
    ep = {
        "done": torch.tensor([True, False, True]),
        "outcome": torch.tensor([[1.0, 0.5], [1.0, 1.0], [0.0, 0.0]]),
        "success_time": torch.tensor([[2.0, NAN], [1.0, 2.0], [NAN, NAN]]),
        "fall": torch.tensor([False, False, True]),
        "timeout": torch.tensor([True, False, False]),
        "total_time": torch.tensor([120.0, 3.0, 7.5]),
        "layout": torch.tensor([4, 5, 6]),
        "trial": torch.tensor([0, 1, 5]),
        "episode": torch.tensor([0, 0, 1]),
    }
    return {**ep, **changes}


def test_extras_to_records_known_answers():
    recs = episode_records(hand_made_episode(), ("follow", "carry"), "carry_task", seed=7, method="M", train_seed=3)
    assert [(r.world, r.trial, r.episode, r.scene_id) for r in recs] == [(0, 0, 0, 4), (2, 5, 1, 6)]
    a, b = recs
    assert a.outcome == [1.0, 0.5] and a.success_time_s == [2.0, None] and a.timeout and not a.fall
    assert a.total_time_s == 120.0 and (a.task, a.seed, a.method, a.train_seed) == ("carry_task", 7, "M", 3)
    assert b.outcome == [0.0, 0.0] and b.success_time_s == [None, None] and b.fall and b.total_time_s == 7.5
    assert episode_records(hand_made_episode(done=torch.zeros(3, dtype=torch.bool)), ("follow", "carry"), "t", 0) == []


def test_collector_keeps_the_first_trials_once():
    c = EpisodeCollector(3, ("follow", "carry"), "t", seed=0)
    assert c.add(hand_made_episode()) == 1  # trial 5 >= 3 is dropped
    assert not c.complete and c.missing() == [1, 2]
    with pytest.raises(ValueError, match="trial 0 finished twice"):
        c.add(hand_made_episode())
    assert c.add(hand_made_episode(trial=torch.tensor([2, 9, 1]))) == 2
    assert c.complete and [r.trial for r in c.records()] == [0, 1, 2]


def test_bad_extras_fail_clearly():
    with pytest.raises(ValueError, match=r"'outcome'\] has shape \(3, 2\), expected \(N, 3\)"):
        episode_records(hand_made_episode(), ("follow", "carry", "sit"), "t", 0)
    bad = hand_made_episode(success_time=torch.tensor([[NAN, NAN], [1.0, 2.0], [NAN, NAN]]))
    with pytest.raises(ValueError, match=r"world 0 \(trial 0\).*success_time_s"):
        episode_records(bad, ("follow", "carry"), "t", 0)
    ep = hand_made_episode()
    del ep["layout"]
    with pytest.raises(KeyError, match="layout"):
        episode_records(ep, ("follow", "carry"), "t", 0)


# --------------------------------------------------------------------------- end to end


def test_evaluation_writes_every_output_with_known_numbers(cfg_dir, runs, tmp_path):
    ck = {s: d / "model_1.pt" for s, d in runs.items()}
    export = runs[0] / "policy_inference.pt"
    cfg = eval_cfg(
        cfg_dir,
        tmp_path,
        "tasks=[lh1,lh2,lh3,follow]",
        f"methods={{MLP:['{ck[0]}','{ck[1]}'],MLPX:['{export}']}}",
        "+paper_names.MLP=ALAS",
        "+ablation_names.MLP=Full",
    )
    records, sources = evaluate(cfg_dir, cfg)
    files = run.write_outputs(records, cfg, sources, cfg.out_dir)
    out = Path(cfg.out_dir)
    for name in (
        "episodes.jsonl",
        "cells.csv",
        "table1.md",
        "table1.tex",
        "table2.md",
        "table2.tex",
        "table3.md",
        "table3.tex",
        "success_bars.png",
        "generalisation.png",
        "learning_curves.png",
        "summary.md",
        "eval_config.yaml",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
        assert files[name] == out / name
    recs = read_jsonl(out / "episodes.jsonl")
    counts = Counter((r.method, r.train_seed, r.task) for r in recs)
    assert counts == {
        (m, s, t): 5 for m, s in (("MLP", 0), ("MLP", 1), ("MLPX", 0)) for t in ("lh1", "lh2", "lh3", "follow")
    }
    for r in recs:
        want = fake_env.scheduled_trial(r.trial, tuple(r.plan))
        assert (r.world, r.episode, r.seed, r.scene_id) == (r.trial % 3, r.trial // 3, 0, want["layout"])
        assert r.outcome == want["outcome"] and r.fall == want["fall"] and r.timeout == want["timeout"]
        assert r.total_time_s == pytest.approx(want["total_time_s"])
    assert sorted({r.trial for r in recs}) == [0, 1, 2, 3, 4]

    cells = {(c["method"], c["task"]): c for c in _csv(out / "cells.csv")}
    lh1 = cells[("MLP", "lh1")]
    # trials 0-4 of lh1 succeed in 0..4 subtasks; trial 1's carry is grasp-only (0.5)
    assert [float(lh1[f"subtask{i}_mean"]) for i in range(4)] == pytest.approx([0.8, 0.7, 0.4, 0.2])
    assert float(lh1["lh_mean_mean"]) == pytest.approx(0.525) and float(lh1["lh_strict_mean"]) == pytest.approx(0.2)
    assert float(lh1["lh_mean_std"]) == 0.0 and lh1["n_seeds"] == "2" and lh1["n_trials"] == "10"
    assert float(cells[("MLP", "lh2")]["egr_mean"]) == pytest.approx(1.0)
    assert float(cells[("MLP", "follow")]["subtask0_mean"]) == pytest.approx(0.4)  # trials 1, 3 of 0-4
    assert "0.80±0.00 (0.98±0.02)" in (out / "table1.md").read_text()
    assert "ALAS (Full Framework)" in (out / "table3.md").read_text()
    summary = (out / "summary.md").read_text()
    assert "do not follow its formulas" in summary and "| table2 | lh3 | ALAS | sgr |" in summary


class _RecordingPolicy(torch.nn.Module):
    """Zero actions; remembers whether each call asked for a sample."""

    def __init__(self, num_actions: int) -> None:
        super().__init__()
        self.num_actions, self.sampled = num_actions, []

    def forward(self, obs, stochastic_output: bool = False):
        self.sampled.append(stochastic_output)
        return torch.zeros(obs.batch_size[0], self.num_actions)


@pytest.mark.parametrize("actions", ["mean", "sample"])
def test_rollout_uses_the_mean_or_a_sample(actions):
    env = fake_env.EpisodeFakeEnv(2, "follow", held_out=True)
    from alas.eval.episodes import plan_skills

    collector = EpisodeCollector(3, plan_skills(env), "follow", 0, "m", 0)
    policy = _RecordingPolicy(env.num_actions)
    run.rollout(env, policy, collector, sample=actions == "sample")
    assert collector.complete and policy.sampled and set(policy.sampled) == {actions == "sample"}


def test_bad_actions_value_fails_clearly(cfg_dir, runs, tmp_path):
    cfg = eval_cfg(cfg_dir, tmp_path, f"methods={{MLP:['{runs[0] / 'model_1.pt'}']}}", "actions=noisy")
    with pytest.raises(ValueError, match=r"actions must be one of \('mean', 'sample'\), got 'noisy'"):
        evaluate(cfg_dir, cfg)


def _csv(path):
    import csv

    with open(path) as f:
        return list(csv.DictReader(f))


def test_bad_checkpoints_fail_clearly(cfg_dir, runs, tmp_path):
    ck = runs[0] / "model_1.pt"
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match=rf"checkpoint {missing} does not exist"):
        evaluate(cfg_dir, eval_cfg(cfg_dir, tmp_path, f"methods={{MLP:['{ck}','{missing}']}}"))
    with pytest.raises(CheckpointError, match=rf"{ck} is a 'mlp' model, but models.ALAS is 'alas'"):
        evaluate(cfg_dir, eval_cfg(cfg_dir, tmp_path, f"methods={{ALAS:['{ck}']}}"))
    with pytest.raises(
        CheckpointError,
        match=rf"{ck} does not fit the env of task lh1:\n  obs group 'env': "
        r"checkpoint \[3, 4\], env \[3, 6\]",
    ):
        evaluate(
            cfg_dir, eval_cfg(cfg_dir, tmp_path, f"methods={{MLP:['{ck}']}}", "+env_overrides.fake_extra_env_dims=2")
        )
    foreign = tmp_path / "foreign.pt"
    torch.save({"iter": 3}, foreign)
    with pytest.raises(CheckpointError, match=rf"{foreign} is neither an ALAS training checkpoint nor an inference"):
        evaluate(cfg_dir, eval_cfg(cfg_dir, tmp_path, f"methods={{MLP:['{foreign}']}}"))
    with pytest.raises(ValueError, match="both have training seed 0"):
        evaluate(cfg_dir, eval_cfg(cfg_dir, tmp_path, f"methods={{MLP:['{ck}','{runs[0] / 'policy_inference.pt'}']}}"))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "module, override",
    [("alas.eval", "methods={MLP:[/nonexistent/model_1.pt]}"), ("alas.play", "checkpoint=/nonexistent/model_1.pt")],
)
def test_cli_names_a_missing_checkpoint(tmp_path, module, override):
    p = subprocess.run(
        [sys.executable, "-m", module, override],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert p.returncode != 0
    assert "checkpoint /nonexistent/model_1.pt does not exist" in p.stderr
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- play


def test_play_records_and_renders(cfg_dir, runs, tmp_path):
    from alas import play

    ck = runs[0] / "model_1.pt"
    with initialize_config_dir(config_dir=alas.config.CFG_DIR, version_base="1.3"):
        cfg = compose(
            "play",
            overrides=[
                f"hydra.searchpath=[file://{cfg_dir}]",
                f"checkpoint={ck}",
                "task=lh1",
                "world=1",
                "num_envs=3",
                "num_frames=50",
                f"out={tmp_path / 'v.mp4'}",
                "width=64",
                "height=48",
                "device=cpu",
            ],
        )
        try:
            play.play(cfg, searchpath=[f"file://{cfg_dir}"])
            render_error = None
        except RuntimeError as e:
            render_error = str(e)
    # trial 1 of lh1 lasts 3 steps: frames before steps 1, 2, 3 (step 3 ends the attempt)
    rec = Recording.load(tmp_path / "v.npz")
    assert (
        rec.num_frames == 3 and rec.subtask.tolist() == [0, 1, 2] and rec.subtask_names == list(fake_env.PLANS["lh1"])
    )
    assert rec.fps == pytest.approx(10.0) and rec.world == 1 and rec.task == "lh1" and rec.checkpoint == str(ck)
    assert np.diff(rec.qpos[:, 0]) == pytest.approx([0.01, 0.01], abs=1e-6)
    assert np.all(rec.model_fields["geom_rgba"][:, 0] == 0.25)
    import mujoco

    assert mujoco.MjModel.from_xml_path(str(tmp_path / "v.xml")).nq == rec.qpos.shape[1]
    if render_error is not None:
        if "offscreen OpenGL context" in render_error:
            pytest.skip(f"recording checked; no GL backend to render it: {render_error.splitlines()[0]}")
        raise AssertionError(render_error)
    assert (tmp_path / "v.mp4").stat().st_size > 0


def test_play_record_limits_and_scene_xml_hook():
    env = fake_env.EpisodeFakeEnv(2, "follow", held_out=True)
    policy = lambda obs: torch.zeros(2, env.num_actions)  # noqa: E731
    from alas.play import record, scene_xml

    assert record(env, policy, 0, num_frames=1).num_frames == 1
    with pytest.raises(ValueError, match="world=2 but the env has 2 worlds"):
        record(env, policy, 2, num_frames=5)
    env.scene_xml = lambda: "<mujoco/>"
    assert scene_xml(env) == "<mujoco/>"


def test_eval_keeps_the_policys_action_interface():
    """The eval task comes from cfg/ (e.g. LH2 for an LH1 policy), but action_scale, action_clip and the observation
    windows stay the training run's: a policy trained at clip 5 is evaluated at clip 5."""
    from omegaconf import OmegaConf

    train = OmegaConf.to_container(
        alas.config.compose_config(["task=follow", "task.action_clip=3.5", "task.obs.history=4"]), resolve=True
    )
    with initialize_config_dir(config_dir=alas.config.CFG_DIR, version_base="1.3"):
        node = run.task_config("lh2")
    assert float(node.action_clip) != 3.5  # the eval task's own default differs
    cfg = run.env_config(train, node, {}, seed=3, device="cpu", num_envs=2)
    assert cfg.task.name == "lh2" and list(cfg.task.plan) == ["follow", "carry", "follow", "sit"]
    assert float(cfg.task.action_clip) == 3.5 and int(cfg.task.obs.history) == 4
    assert float(cfg.task.action_scale) == float(train["task"]["action_scale"])
    assert float(node.action_clip) != 3.5  # the composed node itself is left alone
    assert cfg.task.skills.carry.grasp == "physical"


def test_eval_keeps_the_grasp_mode_a_policy_was_trained_with():
    """A Carry policy trained with the weld grasp (and its reach) is evaluated with it (LH1 here); an override sets
    another."""
    from omegaconf import OmegaConf

    train = OmegaConf.to_container(
        alas.config.compose_config(["task=carry", "task.skills.carry.grasp=weld", "task.skills.carry.weld_reach=0.1"]),
        resolve=True,
    )
    with initialize_config_dir(config_dir=alas.config.CFG_DIR, version_base="1.3"):
        node = run.task_config("lh1")
    assert node.skills.carry.grasp == "physical" and node.skills.carry.weld_reach == 0.0
    kept = run.env_config(train, node, {}, seed=3, device="cpu", num_envs=2).task.skills.carry
    assert kept.grasp == "weld" and kept.weld_reach == 0.1
    over = {"task": {"skills": {"carry": {"grasp": "physical"}}}}
    assert run.env_config(train, node, over, seed=3, device="cpu", num_envs=2).task.skills.carry.grasp == "physical"
