"""Carry's weld grasp (alas.envs.grasp): absent by default; the weld pose it writes is one that MuJoCo's own
constraint finds satisfied; a welded physics step equals MuJoCo's C engine; the switching rules; a held box stays
welded; an unknown mode is a clear error."""

from __future__ import annotations

import copy

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import torch
import warp as wp
from conftest import compose_cfg
from test_env import carry_phases

import alas.envs
from alas.envs.grasp import WELD_HANDS
from alas.envs.scene import build_scene_spec

N = 4


def weld_env(*overrides: str, seed: int = 0):
    cfg = compose_cfg("task=carry", "task.skills.carry.grasp=weld", *carry_phases(approach=0.5, held=0.5), *overrides)
    return alas.envs.make_env(cfg, N, "cpu", seed=seed)


@pytest.fixture(scope="module")
def env_weld():
    env = weld_env(seed=3)
    assert env.held_start.any() and not env.held_start.all()  # both kinds of start in the fixture
    return env


def c_model_of_world(env, w: int) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """MuJoCo C model and data of world ``w``: its per-world sizes, masses and weld poses, its state, welds on as in
    the world."""
    m = copy.deepcopy(env.mj_model)
    for f in env.sim.cfg.per_world_fields:
        getattr(m, f)[...] = env.sim.model_field(f)[w].numpy().reshape(getattr(m, f).shape)
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)  # recomputes the welds' data from qpos0: the world's goes in after it
    m.eq_data[...] = env.sim.model_field("eq_data")[w].numpy()
    s = env.sim
    d.qpos[:], d.qvel[:], d.ctrl[:] = s.qpos[w].numpy(), s.qvel[w].numpy(), s.ctrl[w].numpy()
    d.mocap_pos[:], d.mocap_quat[:] = s.mocap_pos[w].numpy(), s.mocap_quat[w].numpy()
    d.eq_active[:] = env.grasp.eq_active[w].numpy()
    d.qacc_warmstart[:] = wp.to_torch(s.d.qacc_warmstart)[w].numpy()  # Newton's start (sim.qacc_smooth=false)
    return m, d


def test_physical_grasp_is_the_default_and_adds_no_constraint():
    assert compose_cfg("task=carry").task.skills.carry.grasp == "physical"
    assert build_scene_spec().compile().neq == 0
    m = build_scene_spec(grasp_welds=True).compile()
    assert m.neq == 2 and not m.eq_active0.any()
    assert (m.eq_type == mujoco.mjtEq.mjEQ_WELD).all()
    assert [m.body(i).name for i in m.eq_obj1id] == list(WELD_HANDS)
    assert [m.body(i).name for i in m.eq_obj2id] == ["box", "box"]


def test_unknown_grasp_mode_names_the_key():
    with pytest.raises(ValueError, match=r"task.skills.carry.grasp='glue': expected one of physical \| weld"):
        alas.envs.make_env(compose_cfg("task=carry", "task.skills.carry.grasp=glue"), 1, "cpu", seed=0)


def test_held_starts_weld_at_a_pose_mujocos_constraint_finds_satisfied(env_weld):
    """After the first reset exactly the held starts are welded; MuJoCo's C engine, given a welded world's state and
    weld data, computes zero residual (position and rotation) on all 12 weld rows."""
    env = env_weld
    assert torch.equal(env.grasp.engaged, env.held_start)
    for w in torch.nonzero(env.held_start).flatten().tolist():
        m, d = c_model_of_world(env, w)
        mujoco.mj_forward(m, d)
        rows = d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        assert rows.sum() == 12
        np.testing.assert_allclose(d.efc_pos[: d.nefc][rows], 0.0, atol=2e-5)


def test_a_welded_control_step_matches_the_c_engine(env_weld):
    """One control step (4 physics substeps) of every world, welded or not, against mj_step from the same state with
    the same welds on: box and hand positions within 3 mm (float32 against float64, hands squeezing the box; with
    mujoco_warp 4.0, 1 cm: one held start of the fixture ends 7.7 mm from the C engine there, 2.3 mm with 4.1). The
    same step in the C engine with the welds off puts the box more than 3 cm elsewhere relative to the left hand,
    so the comparison sees the welds."""
    env = env_weld
    s = env.sim
    welded = env.grasp.engaged.clone()
    refs = [c_model_of_world(env, w) for w in range(N)]
    free = [c_model_of_world(env, w) for w in range(N)]
    for _, d in free:
        d.eq_active[:] = False
    s.step()
    box = env.ids.box_qpos
    hands = [env.mj_model.body(h).id for h in WELD_HANDS]

    def control_step(m, d):
        for _ in range(s.cfg.decimation):
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)  # mj_step leaves xpos at the start of its last substep
        return d.qpos[box : box + 3], d.xpos[hands]

    atol = 1e-2 if mjw.__version__.startswith("4.0.") else 3e-3
    for w in range(N):
        box_c, hands_c = control_step(*refs[w])
        np.testing.assert_allclose(s.qpos[w, box : box + 3].numpy(), box_c, atol=atol)
        np.testing.assert_allclose(s.xpos[w, hands].numpy(), hands_c, atol=atol)
        if welded[w]:
            box_f, hands_f = control_step(*free[w])
            rel_warp = s.qpos[w, box : box + 3].numpy() - s.xpos[w, hands[0]].numpy()
            assert np.abs(rel_warp - (box_f - hands_f[0])).max() > 0.03


def test_switching_rules():
    env = weld_env(seed=1)
    g = env.grasp
    yes, no = torch.ones(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool)
    far, near = torch.tensor([5.0, 0.0, 0.0]).expand(N, 3), torch.tensor([0.1, 0.1, 0.2]).expand(N, 3)
    high, beside = torch.tensor([0.1, 0.1, 0.3]).expand(N, 3), torch.tensor([0.2, 0.1, 0.0]).expand(N, 3)

    g.update(no, yes, far, no, no)  # leaving the Carry subtask lets go
    assert not g.engaged.any() and not g.eq_active.any()
    g.update(yes, no, far, no, no)  # one hand or none on the box: no grasp
    assert not g.engaged.any()
    g.update(yes, yes, far, no, no)  # both hands on the box (resting or not): welded at the current relative pose
    assert g.engaged.all() and g.eq_active.all()
    rel_pos, rel_quat = g.relative_pose()
    data = g.eq_data[:, g.eq_ids]
    torch.testing.assert_close(data[..., 3:6], rel_pos)
    torch.testing.assert_close(data[..., 6:10], rel_quat)
    assert not data[..., 0:3].any()
    torch.testing.assert_close(g.gap0, g._hand_gap())
    g.update(yes, no, far, no, no)  # losing contact alone does not let go
    assert g.engaged.all()
    assert (g.tol, g.release) == (pytest.approx(0.2), pytest.approx(0.25))
    g.update(yes, yes, high, no, no)  # over the target but 0.3 m above its resting height: held
    g.update(yes, yes, beside, no, no)  # low but 0.22 m (XY) off the target: held
    assert g.engaged.all()
    g.update(yes, yes, near, no, no)  # within tol of the target, 0.2 m above its rest: let go, no new grasp
    assert not g.engaged.any()
    g.update(yes, yes, near, no, no)
    assert not g.engaged.any()
    g.update(yes, yes, high, no, no)  # lifted again over the target (hands on it): still no new grasp
    assert not g.engaged.any()
    g.update(yes, yes, beside, no, no)  # off the target by more than tol: the hands grasp it again
    assert g.engaged.all()
    g.update(yes, yes, far, no, no)
    assert g.engaged.all()
    g.gap0 -= g.open_dist + 0.01  # the hands spread beyond the grasp: let go, and no grasp while spread
    g.update(yes, yes, far, no, no)
    assert not g.engaged.any()
    g.update(yes, yes, far, no, no)
    assert not g.engaged.any()
    g.update(yes, yes, far, yes, no)  # a reset forgets the last grasp's spread
    assert g.engaged.all()
    g.update(no, yes, far, no, no)
    g.update(yes, no, far, no, yes)  # a held episode that is not starting now does not grasp again
    assert not g.engaged.any()
    g.update(yes, no, far, yes, yes)  # a held start grasps whatever the contacts say
    assert g.engaged.all()
    torch.testing.assert_close(g.gap0, g._hand_gap())


def test_a_held_box_stays_welded_in_the_holding_pose():
    """1.5 s of the holding pose from held starts: the welds stay on, the episodes go on, and the box stays within
    4 cm of its welded pose in each hand's frame with mujoco_warp 4.1 (the hands' contacts push it off before it
    settles: at most 3.7 cm at the default physics), 6 cm with 4.0 (5.1 cm)."""
    env = weld_env(*carry_phases(held=1.0))
    g = env.grasp
    assert g.engaged.all()
    kind = env.layouts.box_kind[env.layout]
    hold = (env.carry_start.hold_q[kind] - env.stand_q) / env.action_map.scale
    episode = env.episode.clone()
    for _ in range(45):
        env.step(hold)
    assert torch.equal(env.episode, episode) and g.engaged.all()
    rel_pos, _ = g.relative_pose()
    bound = 0.06 if mjw.__version__.startswith("4.0.") else 0.04
    assert (rel_pos - g.eq_data[:, g.eq_ids, 3:6]).norm(dim=-1).max() < bound


def test_box_surface_distance_against_hand_computed_points():
    """A 0.4 x 0.6 x 0.2 m box at (1, 2, 0.5) turned 90 deg about z (its x axis along world y): the centre and a
    point inside are 0 from it; 0.5 m along world x is 0.5 m along the box's -y, 0.2 beyond its 0.3 half extent;
    a point off an edge is the norm of the two excesses."""
    from alas.envs.grasp import box_surface_distance
    from alas.envs.rotations import yaw_quat

    pos, quat = torch.tensor([[1.0, 2.0, 0.5]]), yaw_quat(torch.tensor([torch.pi / 2]))
    half = torch.tensor([[0.2, 0.3, 0.1]])
    points = torch.tensor([[[1.0, 2.0, 0.5], [1.25, 2.1, 0.55], [1.5, 2.0, 0.5], [1.0, 2.5, 0.8]]])
    expect = torch.tensor([[0.0, 0.0, 0.2, (0.3**2 + 0.2**2) ** 0.5]])
    torch.testing.assert_close(box_surface_distance(points, pos, quat, half), expect)


@pytest.mark.parametrize("reach", [0.0, 3.0])
def test_weld_reach_starts_the_weld_without_contact(reach):
    """At-box starts, one step of the standing pose: no hand touches the box, so only a reach that covers both
    wrists (3 m: every world) starts the welds; without it none does."""
    env = weld_env(*carry_phases(at_box=1.0), f"task.skills.carry.weld_reach={reach}")
    assert not env.grasp.engaged.any()
    env.step(torch.zeros(N, env.num_actions))
    assert not env._last_flags.hand_box.any()  # no contact: the reach alone decides
    assert bool(env.grasp.engaged.all()) == (reach > 0) and bool(env.grasp.engaged.any()) == (reach > 0)
