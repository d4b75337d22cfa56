"""tools/bench_stability.py: the unstable-reset count, the binomial interval, and the humanoid's damping/armature
parameters (at their defaults the model is bitwise unchanged)."""

import json
import math

import mujoco
import numpy as np
import pytest
import torch
from conftest import load_tool

from alas.envs.humanoid import (
    ACTUATED_BODIES,
    PD_GROUP_OF_KIND,
    HumanoidCfg,
    _kind,
    add_floor_and_options,
    build_humanoid_spec,
)

bench = load_tool("bench_stability")


def _arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if not name.startswith("_") and isinstance(value := getattr(model, name), np.ndarray):
            out[name] = value
    return out


def _differing(a: dict, b: dict) -> set[str]:
    return {k for k in a if a[k].shape != b[k].shape or a[k].tobytes() != b[k].tobytes()}


def _model(**fields) -> mujoco.MjModel:
    return add_floor_and_options(build_humanoid_spec(HumanoidCfg(**fields))).compile()


def _group(body: str):
    return HumanoidCfg().pd[PD_GROUP_OF_KIND[_kind(body)]]


# ---------------------------------------------------------------------------------------------------- interval
@pytest.mark.parametrize("n", [1, 7, 51_200, 1_000_000])
def test_interval_at_zero_and_all_events_is_the_closed_form(n):
    a2 = 0.025
    assert bench.binomial_interval(0, n) == (0.0, pytest.approx(1 - a2 ** (1 / n), rel=1e-12))
    assert bench.binomial_interval(n, n) == (pytest.approx(a2 ** (1 / n), rel=1e-12), 1.0)


@pytest.mark.parametrize("k, n", [(1, 10), (5, 100), (3, 51_200), (170, 9_600)])
def test_interval_bounds_put_alpha_half_in_each_binomial_tail(k, n):
    """Clopper-Pearson: P(X >= k | lo) = P(X <= k | hi) = 0.025, the tails summed exactly with math.comb."""
    lo, hi = bench.binomial_interval(k, n)

    def pmf(i, p):
        return math.exp(math.log(math.comb(n, i)) + i * math.log(p) + (n - i) * math.log1p(-p))

    upper_tail_at_lo = 1.0 - sum(pmf(i, lo) for i in range(k))
    lower_tail_at_hi = sum(pmf(i, hi) for i in range(k + 1))
    assert upper_tail_at_lo == pytest.approx(0.025, rel=1e-6)
    assert lower_tail_at_hi == pytest.approx(0.025, rel=1e-6)
    assert lo < k / n < hi


def test_interval_rejects_impossible_counts():
    with pytest.raises(ValueError):
        bench.binomial_interval(3, 2)
    with pytest.raises(ValueError):
        bench.binomial_interval(0, 0)


# ---------------------------------------------------------------------------------------------------- counting
def test_a_diverged_world_counts_once_and_a_standing_world_never():
    """World 0 is given an absurd qvel (1e4 in every DoF): the simulator resets it after the next control step and
    the count is 1, in the same step as the env's /termination/unstable log. World 1 stands under zero actions."""
    env = bench.build_env("sit", [], 2, "cpu", pool_size=16)
    counter = bench.StabilityCounter(env)
    zero = torch.zeros(env.num_envs, env.num_actions)
    env.sim.qvel[0] = 1e4
    _, _, dones, _ = counter.step(zero)
    assert env.sim.unstable.tolist() == [True, False]
    assert float(env.log_buf["/termination/unstable"]) == 0.5
    assert bool(dones[0])
    for _ in range(14):
        counter.step(zero)
    t = counter.totals()
    assert t["control_steps"] == 15
    assert t["unstable"] == 1 == int(env.sim.unstable_count.sum())
    assert env.sim.unstable_count.tolist() == [1, 0]
    assert t["falls"] == 0  # 0.5 s of the stand pose: nobody falls


def test_run_cell_rates_and_cli_json(tmp_path):
    out = tmp_path / "s.json"
    bench.main(
        [
            "--device",
            "cpu",
            "--layouts",
            "follow",
            "--worlds",
            "2",
            "--steps",
            "3",
            "--warmup",
            "1",
            "--std",
            "1",
            "--uniform",
            "--variant",
            "f5",
            "sim.pd_natural_freq=5",
            "sim.decimation=3",
            "--out",
            str(out),
        ]
    )
    rows = json.loads(out.read_text())["rows"]
    assert [r["actions"] for r in rows] == ["std1", "uniform"]
    for r in rows:
        assert r["world_steps"] == 6 and r["substeps_per_control_step"] == 3  # the override, not the default
        assert r["unstable_per_M"] == 1e6 * r["unstable"] / 6
        lo, hi = bench.binomial_interval(r["unstable"], 6)
        assert (r["unstable_per_M_lo"], r["unstable_per_M_hi"]) == (1e6 * lo, 1e6 * hi)


def test_random_actions_modes():
    gen = torch.Generator().manual_seed(0)
    u = bench.random_actions("uniform", (1000, 69), 5.0, gen, "cpu")
    assert u.abs().max() <= 5.0 and u.abs().max() > 4.9
    g = bench.random_actions("std3", (1000, 69), 5.0, gen, "cpu")
    assert g.std().item() == pytest.approx(3.0, rel=0.02)
    with pytest.raises(ValueError):
        bench.random_actions("gauss", (1, 1), 1.0, gen, "cpu")


def test_sim_overrides_reach_the_env_model():
    """``sim.joint_damping_frac`` / ``sim.pd_natural_freq`` reach the compiled humanoid through ``make_env``."""
    env = bench.build_env(
        "sit", ["sim.iterations=5", "sim.joint_damping_frac=0.5", "sim.pd_natural_freq=5"], 1, "cpu", pool_size=16
    )
    assert env.sim.cfg.iterations == 5
    m = env.mj_model
    for body in ACTUATED_BODIES:
        for axis in "xyz":
            dof = m.jnt_dofadr[m.joint(f"{body}_{axis}").id]
            assert m.dof_damping[dof] == 0.5 * _group(body).kd
            assert m.dof_armature[dof] == pytest.approx(_group(body).kp / (2 * math.pi * 5.0) ** 2, rel=1e-15)


# ---------------------------------------------------------------------------------------------------- humanoid
def test_new_humanoid_parameters_at_their_defaults_leave_the_model_bitwise_unchanged():
    default = _arrays(_model())
    explicit = _arrays(_model(joint_damping_frac=0.0, pd_natural_freq=10.0))
    assert _differing(default, explicit) == set()
    assert not default["dof_damping"].any()


def test_joint_damping_frac_changes_only_the_hinge_damping_by_the_closed_form():
    base, m = _arrays(_model()), _model(joint_damping_frac=0.35)
    assert _differing(base, _arrays(m)) == {"dof_damping"}
    assert not m.dof_damping[:6].any()  # the free root is undamped
    for body in ACTUATED_BODIES:
        for axis in "xyz":
            assert m.dof_damping[m.jnt_dofadr[m.joint(f"{body}_{axis}").id]] == pytest.approx(
                0.35 * _group(body).kd, rel=1e-15
            )


def test_pd_natural_freq_changes_the_armature_by_the_closed_form_and_what_compile_derives_from_it():
    base, m = _arrays(_model()), _model(pd_natural_freq=5.0)
    # compile-time quantities of the mass matrix (which holds the armature) change with it
    assert _differing(base, _arrays(m)) == {
        "dof_armature",
        "dof_M0",
        "dof_invweight0",
        "body_invweight0",
        "actuator_acc0",
    }
    assert not m.dof_armature[:6].any()
    for body in ACTUATED_BODIES:
        for axis in "xyz":
            assert m.dof_armature[m.jnt_dofadr[m.joint(f"{body}_{axis}").id]] == pytest.approx(
                _group(body).kp / (2 * math.pi * 5.0) ** 2, rel=1e-15
            )
