"""The long-horizon plan state machine (``alas.envs.longhorizon.Plan``) on hand-made step signals."""

from __future__ import annotations

import math

import pytest
import torch

from alas.envs.longhorizon import EPISODE_KEYS, Plan
from alas.envs.tasks import SKILL_ID

LH1 = ("follow", "carry", "climb", "sit")
EPISODE_S = 120.0
LIMIT = 10.0  # s, subtask limit used by these tests


def b(*v):
    return torch.tensor(v, dtype=torch.bool)


def f(*v):
    return torch.tensor(v, dtype=torch.float32)


def advance(plan, st, success, fail=None, grasped=None, ep_time=None, sub_t=None, limit=None, episode_s=EPISODE_S):
    n = st.k.shape[0]
    z = torch.zeros(n, dtype=torch.bool)
    return plan.advance(
        st,
        success,
        z if fail is None else fail,
        z if grasped is None else grasped,
        torch.full((n,), 1.0) if ep_time is None else ep_time,
        torch.full((n,), 0.5) if sub_t is None else sub_t,
        torch.full((n,), LIMIT) if limit is None else limit,
        episode_s,
    )


def test_unknown_skill_raises():
    with pytest.raises(ValueError, match="unknown skills.*'jump'"):
        Plan(("follow", "jump"))
    with pytest.raises(ValueError):
        Plan(())


def test_new_state_and_current_skill():
    plan = Plan(LH1)
    st = plan.new_state(3, "cpu")
    assert st.k.tolist() == [0, 0, 0] and st.outcome.shape == (3, 4) and bool(st.success_time.isnan().all())
    st.k = torch.tensor([0, 2, 4])  # 4 = complete: the last skill stays current
    assert plan.current_skill(st).tolist() == [SKILL_ID["follow"], SKILL_ID["climb"], SKILL_ID["sit"]]


def test_advance_on_success_and_bookkeeping():
    plan = Plan(LH1)
    st = plan.new_state(2, "cpu")
    out = advance(plan, st, b(True, False), ep_time=f(3.0, 3.0))
    assert st.k.tolist() == [1, 0]
    assert out.advanced.tolist() == [True, False] and out.subtask_succeeded.tolist() == [True, False]
    assert out.subtask_ended.tolist() == [True, False]
    assert out.done.tolist() == [False, False] and out.failed.tolist() == [False, False]
    assert out.completed.tolist() == [False, False] and out.time_out.tolist() == [False, False]
    assert out.k_before.tolist() == [0, 0] and out.ended_skill.tolist() == [SKILL_ID["follow"]] * 2
    assert st.outcome.tolist() == [[1, 0, 0, 0], [0, 0, 0, 0]]
    assert st.success_time[0, 0].item() == 3.0 and math.isnan(st.success_time[0, 1].item())
    assert bool(st.success_time[1].isnan().all())
    # world 0 goes through carry, climb, sit; world 1 stays at follow
    for t, skill in ((7.0, "carry"), (9.5, "climb"), (12.25, "sit")):
        out = advance(plan, st, b(True, False), ep_time=f(t, t))
        assert out.ended_skill[0].item() == SKILL_ID[skill]
    assert st.k.tolist() == [4, 0]
    assert out.completed.tolist() == [True, False] and out.done.tolist() == [True, False]
    assert not out.failed.any() and not out.time_out.any()
    assert st.outcome[0].tolist() == [1, 1, 1, 1]
    assert st.success_time[0].tolist() == [3.0, 7.0, 9.5, 12.25]


def test_success_on_the_same_step_as_the_skill_failure_counts_as_success():
    plan = Plan(LH1)
    st = plan.new_state(1, "cpu")
    out = advance(plan, st, b(True), fail=b(True), sub_t=f(LIMIT + 1))
    assert out.advanced.tolist() == [True] and not out.failed.any() and st.k.tolist() == [1]


def test_fall_is_a_terminal_failure():
    plan = Plan(LH1)
    st = plan.new_state(2, "cpu")
    advance(plan, st, b(True, True))  # both in carry
    out = advance(plan, st, b(False, False), fail=b(True, False))  # the env ORs falls into ``fail``
    assert out.failed.tolist() == [True, False] and out.done.tolist() == [True, False]
    assert out.subtask_ended.tolist() == [True, False] and out.subtask_succeeded.tolist() == [False, False]
    assert out.ended_skill[0].item() == SKILL_ID["carry"]
    assert not out.time_out.any() and not out.completed.any()
    assert st.k.tolist() == [1, 1]  # no advance
    assert st.outcome[0].tolist() == [1, 0, 0, 0]  # no grasp: carry scores 0


def test_subtask_time_out_is_a_terminal_failure():
    plan = Plan(LH1)
    st = plan.new_state(3, "cpu")
    out = advance(plan, st, b(False, False, False), sub_t=f(LIMIT - 0.1, LIMIT, LIMIT + 0.05))
    assert out.failed.tolist() == [False, False, True]  # strictly beyond the limit
    assert out.done.tolist() == [False, False, True] and not out.time_out.any()
    # per-world limits
    out = advance(plan, st, b(False, False, False), sub_t=f(5.0, 5.0, 5.0), limit=f(4.9, 5.1, 5.1))
    assert out.failed.tolist() == [True, False, False]


def test_carry_failure_after_a_grasp_scores_half_and_ends():
    plan = Plan(LH1)
    st = plan.new_state(4, "cpu")
    # worlds 0-2 in carry, world 3 still in follow
    advance(plan, st, b(True, True, True, False))
    grasped = b(True, True, False, True)
    out = advance(
        plan,
        st,
        b(False, False, False, False),
        fail=b(True, False, True, True),
        grasped=grasped,
        sub_t=f(1.0, LIMIT + 1, 1.0, 1.0),
    )
    assert out.failed.tolist() == [True, True, True, True] and out.done.all()
    assert st.outcome[:, 1].tolist() == [
        0.5,
        0.5,
        0.0,
        0.0,
    ]  # grasp + failure / grasp + time-out / no grasp / not carry
    assert st.outcome[:, 0].tolist() == [1, 1, 1, 0]  # a grasped flag in follow never scores
    assert st.k.tolist() == [1, 1, 1, 0]  # the sequence ends there: nothing later is credited
    assert st.outcome[:, 2:].sum().item() == 0


def test_episode_time_limit_is_a_time_out_not_a_failure():
    plan = Plan(LH1)
    st = plan.new_state(3, "cpu")
    advance(plan, st, b(False, True, False))
    st.k[2] = 3
    out = advance(plan, st, b(False, False, True), ep_time=f(EPISODE_S, EPISODE_S - 0.1, EPISODE_S))
    assert out.time_out.tolist() == [True, False, False]  # world 2 completed on the last step: not a time-out
    assert out.failed.tolist() == [False, False, False]
    assert out.completed.tolist() == [False, False, True]
    assert out.done.tolist() == [True, False, True]
    # a failure on the time-limit step is a failure, not a time-out
    st = plan.new_state(1, "cpu")
    out = advance(plan, st, b(False), fail=b(True), ep_time=f(EPISODE_S + 1))
    assert out.failed.tolist() == [True] and out.time_out.tolist() == [False]


def test_completed_worlds_stay_inactive():
    plan = Plan(("sit",))
    st = plan.new_state(1, "cpu")
    out = advance(plan, st, b(True))
    assert out.completed.tolist() == [True] and st.k.tolist() == [1]
    out = advance(plan, st, b(True), fail=b(True), sub_t=f(100.0))  # no further advance / failure once done
    assert st.k.tolist() == [1] and not out.advanced.any() and not out.failed.any()
    assert st.outcome.tolist() == [[1.0]]


def test_progress_reward():
    plan = Plan(LH1)
    st = plan.new_state(3, "cpu")
    st.k = torch.tensor([0, 2, 3])
    out = advance(plan, st, b(False, True, True))  # the reward uses the index before this step's advance
    r = f(0.5, 0.25, 1.0)
    assert out.progress_reward(r).tolist() == pytest.approx([0.5 / 4, 2.25 / 4, 4.0 / 4])


def test_completing_pays_more_than_lingering_short_of_success():
    """Hand-computed: the completing step pays task (k + r)/K + bonuses + task / (1 - gamma); a world that stays
    one step short of success at a perfect skill reward earns task per step, < task / (1 - gamma) discounted."""
    task, sub_bonus, done_bonus, gamma = 1.0, 2.0, 5.0, 0.99
    plan = Plan(("follow",))
    st = plan.new_state(2, "cpu")
    out = advance(plan, st, b(True, False))
    rew = out.reward(f(0.8, 1.0), task, 0.0, sub_bonus, done_bonus, gamma).tolist()
    assert rew == pytest.approx([0.8 + 2.0 + 5.0 + 100.0, 1.0])  # 100 = 1 / (1 - 0.99) > any lingering return
    # the alive reward is paid every step, and completing also pays for the alive stream it ends
    rew = out.reward(f(0.8, 1.0), task, 0.3, sub_bonus, done_bonus, gamma).tolist()
    assert rew == pytest.approx([0.8 + 0.3 + 2.0 + 5.0 + 130.0, 1.3])
    # in a plan, only the last subtask's success adds the completion terms
    plan = Plan(LH1)
    st = plan.new_state(2, "cpu")
    st.k = torch.tensor([1, 3])
    out = advance(plan, st, b(True, True))
    rew = out.reward(f(0.5, 0.5), task, 0.0, sub_bonus, done_bonus, gamma).tolist()
    assert rew == pytest.approx([1.5 / 4 + 2.0, 3.5 / 4 + 2.0 + 5.0 + 100.0])


def test_reset_into_a_later_subtask_marks_earlier_ones_done():
    plan = Plan(LH1)
    st = plan.new_state(3, "cpu")
    advance(plan, st, b(True, True, True), ep_time=f(2.0, 2.0, 2.0))
    plan.reset(st, b(True, False, True), torch.tensor([2, 0, 0]))
    assert st.k.tolist() == [2, 1, 0]
    assert st.outcome.tolist() == [[1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]]
    assert st.success_time[0, :2].tolist() == [0.0, 0.0] and bool(st.success_time[0, 2:].isnan().all())
    assert st.success_time[1, 0].item() == 2.0  # unmasked world untouched
    assert bool(st.success_time[2].isnan().all())


@pytest.mark.parametrize(
    "weights, u, expect",
    [
        ((0.1, 0.2, 0.3, 0.4), (0.05, 0.15, 0.29, 0.31, 0.59, 0.61, 0.99, 0.0), (0, 1, 1, 2, 2, 3, 3, 0)),
        ((1.0, 0.0, 0.0, 0.0), (0.0, 0.5, 0.999999), (0, 0, 0)),  # single-start plans never start mid-plan
        ((0.0, 0.0, 2.0, 2.0), (0.01, 0.49, 0.51, 0.999999), (2, 2, 3, 3)),  # unnormalised weights
    ],
)
def test_sample_start_respects_weights(weights, u, expect):
    plan = Plan(LH1)
    got = plan.sample_start(torch.tensor(u), torch.tensor(weights))
    assert got.tolist() == list(expect)


def test_sample_start_frequencies():
    plan = Plan(LH1)
    w = torch.tensor([0.4, 0.1, 0.2, 0.3])
    u = (torch.arange(10000, dtype=torch.float32) + 0.5) / 10000
    counts = torch.bincount(plan.sample_start(u, w), minlength=4).float() / 10000
    torch.testing.assert_close(counts, w, atol=2e-3, rtol=0)


def test_episode_extras():
    plan = Plan(LH1)
    st = plan.new_state(3, "cpu")
    advance(plan, st, b(True, True, False))
    out = advance(
        plan,
        st,
        b(False, False, False),
        fail=b(True, False, False),
        grasped=b(True, False, False),
        ep_time=f(5.0, 120.0, 2.0),
    )
    fall = b(True, False, False)
    ext = plan.episode_extras(
        st,
        out,
        out.done,
        fall,
        torch.tensor([4, 5, 6]),
        torch.tensor([0, 1, 2]),
        torch.tensor([1, 1, 1]),
        f(5.0, 120.0, 2.0),
    )
    assert set(ext) == set(EPISODE_KEYS)
    assert ext["done"].tolist() == [True, True, False]
    assert ext["fall"].tolist() == [True, False, False]
    assert ext["timeout"].tolist() == [False, True, False]
    assert ext["outcome"][0].tolist() == [1, 0.5, 0, 0]
    assert ext["layout"].tolist() == [4, 5, 6] and ext["total_time"].tolist() == [5.0, 120.0, 2.0]
    st.outcome.zero_()  # the record is a copy
    assert ext["outcome"][0, 0].item() == 1.0


def test_carry_grasped_when_the_episode_limit_ends_it_scores_half():
    """Single-skill Carry: episode_s (20 s) equals the carry subtask limit, so a grasp-but-no-transport
    attempt ends by the episode limit (a time-out, not a failure) and must still score 0.5."""
    plan = Plan(("carry",))
    st = plan.new_state(3, "cpu")
    out = advance(
        plan,
        st,
        b(False, False, True),
        grasped=b(True, False, True),
        ep_time=f(20.0, 20.0, 20.0),
        sub_t=f(20.0, 20.0, 20.0),
        limit=f(20.0, 20.0, 20.0),
        episode_s=20.0,
    )
    assert out.time_out.tolist() == [True, True, False] and not out.failed.any()
    assert st.outcome[:, 0].tolist() == [0.5, 0.0, 1.0]
    # before the limit nothing is scored yet
    st = plan.new_state(1, "cpu")
    advance(plan, st, b(False), grasped=b(True), ep_time=f(19.9), episode_s=20.0)
    assert st.outcome.tolist() == [[0.0]]


def test_untrained_subtasks_end_a_training_attempt_but_not_an_evaluation():
    """LH1 with train_subtasks [follow, carry] (the paper's protocol): in training, the carry success completes the
    attempt (done, completion bonus); in evaluation the plan goes on to climb."""
    plan = Plan(("follow", "carry", "climb", "sit"), trained=("follow", "carry"))
    assert plan.trained.tolist() == [True, True, False, False]
    assert plan.last_trained.tolist() == [False, True, False, False]
    outs = {}
    for training in (True, False):
        st = plan.new_state(2, "cpu")
        plan.reset(st, torch.ones(2, dtype=torch.bool), torch.tensor([0, 1]))
        succ = torch.tensor([True, True])  # world 0 finishes follow, world 1 carry
        z = torch.zeros(2, dtype=torch.bool)
        outs[training] = plan.advance(
            st, succ, z, z, torch.zeros(2), torch.zeros(2), torch.ones(2), 120.0, training=training
        )
        assert st.k.tolist() == [1, 2]
    assert outs[True].completed.tolist() == [False, True] and outs[True].done.tolist() == [False, True]
    assert outs[False].completed.tolist() == [False, False] and not outs[False].done.any()


@pytest.mark.parametrize("trained", [("carry",), ("follow", "jump"), ()])
def test_bad_train_subtasks_raise(trained):
    with pytest.raises(ValueError, match="train_subtasks"):
        Plan(("follow", "carry", "climb", "sit"), trained=trained)


@pytest.mark.parametrize("warmup", [1, 3])
def test_success_ema_skips_the_attempts_of_the_warm_up(warmup):
    """EnvLog: attempts that start within the first ``warmup_steps`` control steps (all worlds start together, and
    only failures can end attempts early) leave the success EMA alone; from then on every ended subtask moves it by
    5 % towards the step's rate. With a warm-up of 1 only the first attempts are skipped; with 3, the retries that
    start after steps 1 and 2 too."""
    from alas.envs.env_log import EnvLog

    plan = Plan(("follow",))
    log = EnvLog(plan, None, 1.0, 0.0, 2, "cpu", warmup_steps=warmup, log_every=1)
    st = plan.new_state(2, "cpu")
    z = torch.zeros(2, dtype=torch.bool)

    def step(success, fail):
        plan.reset(st, torch.ones(2, dtype=torch.bool), torch.zeros(2, dtype=torch.long))
        out = plan.advance(
            st, torch.tensor(success), torch.tensor(fail), z, torch.zeros(2), torch.zeros(2), torch.ones(2), 12.0
        )
        log.update(out, out.done)

    for _ in range(warmup):  # attempts that start at steps 0 .. warmup - 1: one success, one failure, not counted
        step([True, False], [False, True])
        assert log.success_ema[0].item() == 0.0
    step([True, False], [False, True])  # the first counted attempts: one success, one failure -> rate 0.5
    assert log.success_ema[0].item() == pytest.approx(0.05 * 0.5)
    step([True, True], [False, False])
    assert log.success_ema[0].item() == pytest.approx(0.95 * 0.025 + 0.05)
