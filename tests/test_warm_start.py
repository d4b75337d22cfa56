"""init_from: a new run's actor starts from a trained one (alas/algos/warm_start.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from conftest import train_cfg
from rsl_rl.utils import resolve_callable
from tensordict import TensorDict

import alas.train
from alas.algos.checkpoint import CheckpointError
from alas.algos.warm_start import COUNT_CAP, DEAD_STD, source_actor_state, warm_start

REPO = Path(__file__).resolve().parents[1]
FOLLOW = REPO / "data/checkpoints/follow_mlp/policy_inference.pt"


def fresh_actor(export: Path, widen: int = 0, max_std: float | None = None) -> torch.nn.Module:
    """A randomly initialised actor of the export's recipe (its env group ``widen`` features wider; its action std
    capped at ``max_std`` as ``+model.max_std`` does)."""
    c = torch.load(export, map_location="cpu", weights_only=False)["constructor"]
    shapes = {k: list(s) for k, s in c["obs_shapes"].items()}
    shapes["env"][-1] += widen
    obs = TensorDict({k: torch.zeros(1, *s) for k, s in shapes.items()}, batch_size=[1])
    kw = dict(c["kwargs"])
    if max_std is not None:
        kw["distribution_cfg"] = {**kw["distribution_cfg"], "std_range": (1e-6, max_std)}
    return resolve_callable(c["class_name"])(obs, c["obs_groups"], "actor", c["output_dim"], **kw)


def test_weights_std_and_normaliser_come_from_the_source():
    src = source_actor_state(FOLLOW)
    actor = fresh_actor(FOLLOW)
    reset = warm_start(actor, FOLLOW)
    got = actor.state_dict()
    norm = {k.rsplit(".", 1)[1]: k for k in got if k.startswith("obs_normalizer.")}
    dead = src[norm["_std"]] < DEAD_STD  # (1, d): e.g. the box's pose, never non-zero in Follow
    assert 0 < int(dead.sum()) == reset < dead.numel()
    for k, v in got.items():
        if not k.startswith("obs_normalizer."):
            torch.testing.assert_close(v, src[k], rtol=0, atol=0)  # weights and the action std, exactly (fp16 values)
    for key, fill in (("_mean", 0.0), ("_var", 1.0), ("_std", 1.0)):
        torch.testing.assert_close(got[norm[key]][dead], torch.full_like(got[norm[key]][dead], fill))
        torch.testing.assert_close(got[norm[key]][~dead], src[norm[key]][~dead], rtol=0, atol=0)
    assert int(got[norm["count"]]) == min(int(src[norm["count"]]), COUNT_CAP) == COUNT_CAP
    # a dead feature's new values enter at their own scale: x, not x / (0 + eps)
    x = torch.zeros(1, dead.shape[1])
    x[dead] = 0.7
    out = actor.obs_normalizer(x)
    torch.testing.assert_close(out[dead], torch.full_like(out[dead], 0.7 / (1.0 + actor.obs_normalizer.eps)))


def test_the_action_std_is_clamped_into_the_new_runs_range():
    """The Follow export's learned std (0.55 - 1.06 per joint) starts a run capped at 0.8 at min(std, 0.8) per joint,
    and the policy's distribution has that std."""
    src = source_actor_state(FOLLOW)["distribution.std_param"]
    assert (src > 0.8).any() and (src < 0.8).any()
    actor = fresh_actor(FOLLOW, max_std=0.8)
    warm_start(actor, FOLLOW)
    torch.testing.assert_close(actor.distribution.std_param.detach(), src.clamp(max=0.8), rtol=0, atol=0)
    actor.distribution.update(torch.zeros(2, src.numel()))
    torch.testing.assert_close(actor.distribution.std, src.clamp(max=0.8).expand(2, -1), rtol=0, atol=0)


def test_another_observation_width_fails_naming_the_file():
    with pytest.raises(CheckpointError, match=rf"init_from={FOLLOW}: its actor does not fit this run's(.|\n)*shapes"):
        warm_start(fresh_actor(FOLLOW, widen=3), FOLLOW)
    with pytest.raises(CheckpointError, match=r"init_from=.*nope.pt: no such file"):
        warm_start(fresh_actor(FOLLOW), "nope.pt")


def test_a_run_started_from_a_checkpoint_begins_with_its_actor(tmp_path, fake_make_env):
    """Through the command line (fake env): a run with init_from=<another run's checkpoint> starts at iteration 0,
    its first update begins from the source's weights: with learning_rate 0 its export equals the source actor."""
    alas.train.train(train_cfg(tmp_path / "a", "max_iterations=2"))
    src = source_actor_state(tmp_path / "a" / "model_2.pt")
    summary = alas.train.train(
        train_cfg(
            tmp_path / "b",
            "max_iterations=1",
            f"init_from={tmp_path / 'a' / 'model_2.pt'}",
            "algo.learning_rate=0.0",
            "algo.schedule=fixed",
        )
    )
    assert summary["start_iteration"] == 0 and summary["iteration"] == 1
    got = source_actor_state(tmp_path / "b" / "model_1.pt")
    for k, v in got.items():
        if "normalizer" not in k:
            torch.testing.assert_close(v, src[k], rtol=0, atol=0)
