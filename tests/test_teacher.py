"""Bootstrapping from an exported teacher (alas.algos.teacher, algo.teacher): the kickstart and distill weight
schedules, the loss against a hand computation, a student that moves towards its teacher (and one without a teacher
that does not), distillation updates that leave the action std and the learning rate alone, the term ending after
its iterations, the count surviving a resume, PPO taking over a trained actor at the floor rate, ALAS's stage-2
distillation, and clear errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from conftest import train_cfg
from tensordict import TensorDict

import alas.envs
import alas.train
from alas.algos.checkpoint import load_checkpoint
from alas.algos.export import load_inference
from alas.algos.ppo import LR_FLOOR
from alas.algos.teacher import Teacher

pytestmark = pytest.mark.usefixtures("fake_make_env")


def scalars(run_dir: Path) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(scope="module")
def teacher_export(tmp_path_factory) -> str:
    """The export of a 3-iteration fake-env run with another seed than the students' (other initial weights)."""
    import fake_env

    mp = pytest.MonkeyPatch()
    mp.setattr(alas.envs, "make_env", fake_env.make_env, raising=False)
    try:
        d = tmp_path_factory.mktemp("teacher")
        summary = alas.train.train(train_cfg(d, "max_iterations=3", "seed=7"))
    finally:
        mp.undo()
    return summary["inference_export"]


def fake_obs(n: int = 64, seed: int = 3) -> TensorDict:
    import fake_env

    return fake_env.FakeEnv(n, seed=seed).get_observations()


def test_weight_falls_linearly_to_zero_and_the_loss_is_the_mean_squared_distance(teacher_export):
    obs = fake_obs()
    t = Teacher(teacher_export, 2.0, 100, obs, 69, "cpu")
    weights = []
    for u in (0, 25, 50, 100, 150):
        t.updates = u
        weights.append(t.weight_now())
    assert weights == [2.0, 1.5, 1.0, 0.0, 0.0]
    assert Teacher(teacher_export, 2.0, 0, obs, 69, "cpu").weight_now() == 0.0
    mean = torch.randn(64, 69)
    want = (mean - load_inference(teacher_export)(obs)).pow(2).mean()
    torch.testing.assert_close(t.loss(obs, mean), want)


def test_distill_keeps_its_weight_until_its_iterations_end(teacher_export):
    t = Teacher(teacher_export, 2.0, 100, fake_obs(), 69, "cpu", mode="distill")
    seen = []
    for u in (0, 50, 99, 100, 150):
        t.updates = u
        seen.append((t.weight_now(), t.distilling()))
    assert seen == [(2.0, True), (2.0, True), (2.0, True), (0.0, False), (0.0, False)]
    t.updates, t.active = 0, False
    assert (t.weight_now(), t.distilling()) == (0.0, False)
    with pytest.raises(ValueError, match="algo.teacher.mode='dagger': expected one of kickstart, distill"):
        Teacher(teacher_export, 1.0, 10, fake_obs(), 69, "cpu", mode="dagger")


def test_per_skill_teachers_cover_the_rows_of_their_skill(teacher_export, tmp_path_factory):
    """skills={follow: A, carry: B}: rows whose newest env frame says follow imitate A, carry rows B, sit rows none
    (no path teacher), and the loss is the mean over the covered rows only; a path teacher covers the rest."""
    import fake_env

    from alas.envs.tasks import SKILL_ID, SKILLS

    mp = pytest.MonkeyPatch()
    mp.setattr(alas.envs, "make_env", fake_env.make_env, raising=False)
    try:
        second = alas.train.train(train_cfg(tmp_path_factory.mktemp("b"), "max_iterations=1", "seed=8"))
    finally:
        mp.undo()
    a, b = load_inference(teacher_export), load_inference(second["inference_export"])
    obs = fake_obs(6)
    skills = ["follow", "follow", "carry", "sit", "carry", "follow"]
    obs["env"][:, -1, : len(SKILLS)] = torch.eye(len(SKILLS))[[SKILL_ID[k] for k in skills]]
    t = Teacher(None, 1.0, 10, obs, 69, "cpu", skills={"follow": teacher_export, "carry": second["inference_export"]})
    target, covered = t.targets(obs)
    assert covered.tolist() == [k != "sit" for k in skills]
    for i, k in enumerate(skills):
        if k != "sit":
            torch.testing.assert_close(target[i], (a if k == "follow" else b)(obs)[i])
    mean = torch.randn(6, 69)
    rows = covered.nonzero().flatten()
    torch.testing.assert_close(t.loss(obs, mean), (mean[rows] - target[rows]).pow(2).mean())
    with_path = Teacher(teacher_export, 1.0, 10, obs, 69, "cpu", skills={"carry": second["inference_export"]})
    target, covered = with_path.targets(obs)
    assert covered.all()
    torch.testing.assert_close(target[3], a(obs)[3])  # sit: the path teacher
    with pytest.raises(ValueError, match=r"algo.teacher.skills: \['swim'\] are not skills"):
        Teacher(None, 1.0, 10, obs, 69, "cpu", skills={"swim": teacher_export})
    with pytest.raises(ValueError, match="give a path or at least one"):
        Teacher(None, 1.0, 10, obs, 69, "cpu")


@pytest.mark.slow
def test_a_student_moves_towards_its_teacher(tmp_path, teacher_export):
    """6 iterations with the teacher (weight 100) bring the student's deterministic actions at least 4x closer to the
    teacher's than 6 iterations of the same run without it (0.07x here); Loss/teacher is logged and falls."""
    teacher = load_inference(teacher_export)
    obs = fake_obs()

    def distance(run_dir: Path) -> float:
        with torch.no_grad():
            return float((load_inference(run_dir / "policy_inference.pt")(obs) - teacher(obs)).pow(2).mean())

    on = ("max_iterations=6", f"algo.teacher.path={teacher_export}", "algo.teacher.weight=100")
    alas.train.train(train_cfg(tmp_path / "with", *on))
    alas.train.train(train_cfg(tmp_path / "without", "max_iterations=6"))
    assert distance(tmp_path / "with") < 0.25 * distance(tmp_path / "without")
    curve = scalars(tmp_path / "with")["Loss/teacher"]
    assert len(curve) == 6 and curve[-1] < 0.5 * curve[0]


@pytest.mark.slow
def test_distillation_moves_the_mean_only_then_ppo_takes_over(tmp_path, teacher_export):
    """mode=distill: 4 distillation updates bring the student at least 4x closer to its teacher than 4 PPO updates
    without it; they leave the action std at its initial value and the learning rate at algo.learning_rate (no
    surrogate, entropy or KL step); the next update is PPO's (the std moves) and logs no teacher term."""
    teacher = load_inference(teacher_export)
    obs = fake_obs()

    def distance(run_dir: Path) -> float:
        with torch.no_grad():
            return float((load_inference(run_dir / "policy_inference.pt")(obs) - teacher(obs)).pow(2).mean())

    def std_and_lr(path: Path) -> tuple[torch.Tensor, float]:
        ck = load_checkpoint(path)
        std = next(v for k, v in ck["actor_state_dict"].items() if k.endswith("std_param"))
        return std, ck["optimizer_state_dict"]["param_groups"][0]["lr"]

    on = (f"algo.teacher.path={teacher_export}", "algo.teacher.mode=distill", "algo.teacher.iterations=4")
    alas.train.train(train_cfg(tmp_path / "with", "max_iterations=4", "save_interval=1", *on))
    alas.train.train(train_cfg(tmp_path / "without", "max_iterations=4"))
    assert distance(tmp_path / "with") < 0.25 * distance(tmp_path / "without")
    std, lr = std_and_lr(tmp_path / "with" / "model_4.pt")
    assert torch.equal(std, torch.full_like(std, 0.5)) and lr == 1.0e-3  # model.init_std and the starting LR
    alas.train.train(
        train_cfg(tmp_path / "with", "max_iterations=5", f"resume={tmp_path / 'with' / 'model_4.pt'}", *on)
    )
    assert not torch.equal(std_and_lr(tmp_path / "with" / "model_5.pt")[0], std)
    assert len(scalars(tmp_path / "with")["Loss/teacher"]) == 4


def test_ppo_starts_a_trained_actor_at_the_floor_rate(tmp_path, teacher_export):
    """With k = epochs x mini-batches KL-adaptive steps per update, each multiplying the rate by at most 1.5: a fresh
    actor's first PPO update ends at algo.learning_rate / 1.5^k or above; a warm-started one's (init_from), and the
    first PPO update after the teacher's distillation, end at LR_FLOOR x 1.5^k or below; the distillation update
    itself keeps algo.learning_rate."""
    few, k = ("algo.num_learning_epochs=1", "algo.num_mini_batches=2", "save_interval=1"), 2

    def lr(run: str, it: int) -> float:
        return load_checkpoint(tmp_path / run / f"model_{it}.pt")["optimizer_state_dict"]["param_groups"][0]["lr"]

    alas.train.train(train_cfg(tmp_path / "fresh", "max_iterations=1", *few))
    alas.train.train(train_cfg(tmp_path / "warm", "max_iterations=1", f"init_from={teacher_export}", *few))
    distill = (f"algo.teacher.path={teacher_export}", "algo.teacher.mode=distill", "algo.teacher.iterations=1")
    alas.train.train(train_cfg(tmp_path / "handover", "max_iterations=2", *distill, *few))
    assert lr("fresh", 1) >= 1.0e-3 / 1.5**k
    assert lr("warm", 1) <= LR_FLOOR * 1.5**k
    assert lr("handover", 1) == 1.0e-3 and lr("handover", 2) <= LR_FLOOR * 1.5**k


@pytest.mark.slow
def test_alas_distills_at_the_start_of_stage_two(tmp_path, teacher_export):
    """stages.policy_init=distill: no teacher in stage 1 (2 iterations), then algo.teacher.iterations=1
    distillation update opening stage 2, then PPO; without a teacher the option fails clearly."""
    staged = ("model=alas", "stages.iterations=[2,2,1]", "algo.num_steps_per_env=8", "stages.policy_init=distill")
    alas.train.train(
        train_cfg(
            tmp_path, "max_iterations=5", f"algo.teacher.path={teacher_export}", "algo.teacher.iterations=1", *staged
        )
    )
    assert [round(v, 9) > 0 for v in scalars(tmp_path)["Loss/teacher"]] == [True]
    assert load_checkpoint(tmp_path / "model_5.pt")["teacher_updates"] == 3  # counted from stage 2 on
    with pytest.raises(ValueError, match="stages.policy_init=distill needs a teacher"):
        alas.train.train(train_cfg(tmp_path / "none", "max_iterations=1", *staged))


def test_the_term_ends_after_its_iterations_and_a_resume_continues_the_count(tmp_path, teacher_export):
    common = (f"algo.teacher.path={teacher_export}", "algo.teacher.iterations=3")
    alas.train.train(train_cfg(tmp_path, "max_iterations=2", *common))
    assert load_checkpoint(tmp_path / "model_2.pt")["teacher_updates"] == 2
    alas.train.train(train_cfg(tmp_path, "max_iterations=5", f"resume={tmp_path / 'model_2.pt'}", *common))
    assert load_checkpoint(tmp_path / "model_5.pt")["teacher_updates"] == 5
    assert len(scalars(tmp_path)["Loss/teacher"]) == 3  # updates 0, 1, 2; from 3 on PPO alone


def test_bad_teachers_fail_clearly(tmp_path, teacher_export):
    with pytest.raises(FileNotFoundError, match="algo.teacher.path=/nonexistent.pt: no such file"):
        Teacher("/nonexistent.pt", 1.0, 10, fake_obs(), 69, "cpu")
    other = fake_obs()
    other["self"] = torch.zeros(64, 3, 7)  # another observation width than the teacher's
    with pytest.raises(ValueError, match=r"algo.teacher.path=.*differs in \{'self'"):
        Teacher(teacher_export, 1.0, 10, other, 69, "cpu")
    with pytest.raises(ValueError, match="outputs 69 actions; this run has 12"):
        Teacher(teacher_export, 1.0, 10, fake_obs(), 12, "cpu")
    with pytest.raises(ValueError, match="algo.teacher needs algo.class_name=alas.algos.ppo:PPO"):
        alas.train.train(
            train_cfg(
                tmp_path,
                "max_iterations=1",
                f"algo.teacher.path={teacher_export}",
                "algo.class_name=rsl_rl.algorithms:PPO",
            )
        )


@pytest.mark.parametrize("overrides", [("model=alas", "stages.iterations=[1,1,1]"), ("model=tokenhsi",)])
@pytest.mark.slow
def test_every_model_can_learn_from_the_teacher(tmp_path, teacher_export, overrides):
    """The staged ALAS model (one iteration per stage) and the TokenHSI-style model get the same bootstrap as the MLP:
    the term is in every update's losses."""
    alas.train.train(
        train_cfg(
            tmp_path, "max_iterations=3", "algo.num_steps_per_env=8", f"algo.teacher.path={teacher_export}", *overrides
        )
    )
    curve = scalars(tmp_path)["Loss/teacher"]
    assert len(curve) == 3 and all(v > 0 for v in curve)


@pytest.mark.parametrize("key", ["init_from", "algo.teacher.path", "algo.teacher.skills.follow"])
def test_sources_trained_at_other_physics_fail_clearly(tmp_path, teacher_export, key):
    """A warm start or teacher trained at the default 60 Hz cannot start a 120 Hz run: the error names the override,
    the file and the differing keys, before any iteration."""
    at_120 = ("sim.timestep=0.008333333333333333", "sim.decimation=4", "sim.pd_natural_freq=null")
    pattern = rf"{re.escape(key)}={re.escape(teacher_export)} was trained at other physics .*sim\.timestep: 0\.0166"
    with pytest.raises(ValueError, match=pattern):
        alas.train.train(train_cfg(tmp_path, "max_iterations=1", f"{key}={teacher_export}", *at_120))
    assert not list(tmp_path.glob("model_*.pt"))


def test_null_drive_fields_are_the_humanoids_own():
    from alas.envs.humanoid import HumanoidCfg
    from alas.train import _physics

    own = HumanoidCfg()
    null = {"timestep": 1 / 120, "decimation": 4, "pd_natural_freq": None, "joint_damping_frac": None}
    explicit = {**null, "pd_natural_freq": own.pd_natural_freq, "joint_damping_frac": own.joint_damping_frac}
    assert _physics(null) == _physics(explicit) == {**explicit, "timestep": 1 / 120, "decimation": 4.0}
    assert _physics(null) != _physics({**null, "pd_natural_freq": 5.0})
