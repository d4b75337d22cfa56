"""Foot sliding and pelvis tilt of the evaluation (alas.eval.motion): closed forms, the standing contacts against
MuJoCo's C engine, a hand-built episode, and the values reaching the episode records and the cells."""

from __future__ import annotations

import math

import mujoco
import pytest
import torch
from conftest import compose_cfg

import alas.envs
from alas.envs.humanoid import BODY_NAMES, FOOT_BODIES
from alas.envs.scene import SLOT_ID
from alas.eval.metrics import summarize
from alas.eval.motion import MotionStats, sliding_speed, tilt_deg
from alas.eval.records import EpisodeRecord, RecordError


def axis_quat(axis: tuple[float, float, float], deg: float) -> torch.Tensor:
    h = math.radians(deg) / 2
    return torch.tensor([math.cos(h), *(math.sin(h) * a for a in axis)])


def test_tilt_and_sliding_closed_forms():
    q = torch.stack([axis_quat((1, 0, 0), 30), axis_quat((0, 1, 0), -12), axis_quat((0, 0, 1), 70)])
    assert tilt_deg(q).tolist() == pytest.approx([30.0, 12.0, 0.0], abs=1e-4)
    # a yaw then a 20 deg pitch about the body's own y axis: 20 deg of tilt, whatever the yaw
    yaw, pitch = axis_quat((0, 0, 1), 50), axis_quat((0, 1, 0), 20)
    w1, v1, w2, v2 = yaw[0], yaw[1:], pitch[0], pitch[1:]
    both = torch.cat([(w1 * w2 - v1 @ v2)[None], w1 * v2 + w2 * v1 + torch.linalg.cross(v1, v2)])
    assert tilt_deg(both[None]).item() == pytest.approx(20.0, abs=1e-4)
    before = torch.zeros(1, 2, 3)
    after = torch.tensor([[[0.03, 0.04, 0.5], [0.0, 0.0, 0.0]]])  # 5 cm across, and a lift that does not count
    assert sliding_speed(before, after, 0.1)[0].tolist() == pytest.approx([0.5, 0.0])


@pytest.fixture(scope="module")
def carry_env():
    return alas.envs.make_env(compose_cfg("task=carry"), 3, "cpu", seed=0)


def test_standing_feet_match_mujoco_contacts(carry_env):
    """After a few control steps of the standing pose, each world's foot bodies on support equal those that MuJoCo's
    C engine finds at the same state (a foot geom touching a geom of neither the humanoid nor the box)."""
    env = carry_env
    for _ in range(5):
        env.step(torch.zeros(env.num_envs, env.num_actions))
    stats = MotionStats(env)
    m = env.sim.mj_model
    d = mujoco.MjData(m)
    human = {m.body(b).id for b in BODY_NAMES}
    g0 = int(env.ids.slot_geom_start[SLOT_ID["box"]])
    box = range(g0, g0 + int(env.ids.slot_ngeom[SLOT_ID["box"]]))
    foot_of = {m.body(b).id: i for i, b in enumerate(FOOT_BODIES)}
    got = stats.on_support()
    for w in range(env.num_envs):
        d.qpos[:], d.qvel[:] = env.sim.qpos[w].numpy(), env.sim.qvel[w].numpy()
        mujoco.mj_forward(m, d)
        want = [False] * len(FOOT_BODIES)
        for c in d.contact[: d.ncon]:
            for a, b in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                i = foot_of.get(int(m.geom_bodyid[a]))
                if i is not None and int(m.geom_bodyid[b]) not in human and b not in box:
                    want[i] = True
        assert got[w].tolist() == want, w
        assert any(want)  # standing: at least one foot is down


def test_a_hand_built_episode(carry_env):
    """World 0: both ankles on the floor slide 1 cm per step along x (0.3 m/s at 30 Hz), the toes in the air, the
    pelvis pitched 30 deg; world 1: the left ankle lifts during the first step and the right one stands on the box
    (neither counts), the pelvis upright; world 2 ends its episode at the second step. The done step's own terms
    belong to no episode."""
    env = carry_env
    s = env.sim
    m = s.mj_model
    floor = int(env.ids.floor_geom)
    box = int(env.ids.slot_geom_start[SLOT_ID["box"]])
    ankles = [m.body(b).id for b in ("L_Ankle", "R_Ankle")]
    foot_geom = [next(g for g in range(m.ngeom) if m.geom_bodyid[g] == a) for a in ankles]
    pelvis = m.body("Pelvis").id

    def set_contacts(rows):
        s.contact_geom[: len(rows)] = torch.tensor([[g, o] for _, g, o in rows], dtype=s.contact_geom.dtype)
        s.contact_worldid[: len(rows)] = torch.tensor([w for w, _, _ in rows], dtype=s.contact_worldid.dtype)
        s.nacon[0] = len(rows)

    both = [(w, g, floor) for w in (0, 2) for g in foot_geom]
    set_contacts(both + [(1, foot_geom[0], floor), (1, box, foot_geom[1])])
    s.xpos[:, ankles] = 0.0
    s.xquat[:, pelvis] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    s.xquat[0, pelvis] = axis_quat((0, 1, 0), 30)
    s.xpos[:, [m.body(b).id for b in ("L_Toe", "R_Toe")]] = 0.0  # they never touch: never counted
    stats = MotionStats(env)  # the starting state
    steps = []
    for k in range(3):
        s.xpos[0, ankles, 0] += 0.01
        s.xpos[2, ankles, 0] += 0.05
        set_contacts(both + [(1, box, foot_geom[1])])  # world 1's left foot is in the air now
        steps.append(stats.step(torch.tensor([False, False, k == 1])))
    out = steps[-1]  # nothing finished at the last step
    assert torch.isnan(out["foot_slide"]).all() and torch.isnan(out["pelvis_tilt"]).all()
    ended = steps[1]
    assert math.isnan(ended["foot_slide"][0]) and math.isnan(ended["foot_slide"][1])
    # world 2: its first step counted (1.5 m/s, upright); the done step's 5 cm did not
    assert ended["foot_slide"][2].item() == pytest.approx(0.05 / env.dt)
    assert ended["pelvis_tilt"][2].item() == pytest.approx(0.0, abs=1e-4)
    assert stats.slide_sum[0].item() == pytest.approx(3 * 2 * 0.01 / env.dt)  # three steps, two ankles
    assert stats.slide_steps.tolist() == [6.0, 0.0, 2.0]  # world 2 restarted after its done step
    assert (stats.tilt_sum[0] / stats.steps[0]).item() == pytest.approx(30.0, abs=1e-3)
    done = stats.step(torch.tensor([True, True, False]))
    assert done["foot_slide"][0].item() == pytest.approx(0.01 / env.dt)
    assert done["pelvis_tilt"][0].item() == pytest.approx(30.0, abs=1e-3)
    assert math.isnan(done["foot_slide"][1]) and done["pelvis_tilt"][1].item() == pytest.approx(0.0, abs=1e-4)


def test_values_reach_records_and_cells():
    base = dict(task="follow", plan=["follow"], success_time_s=[None], fall=False, timeout=True, total_time_s=10.0)
    base |= dict(seed=0, scene_id=0, world=0, episode=1, method="m", outcome=[0.0])
    recs = [
        EpisodeRecord(**base, trial=0, foot_slide_m_s=0.1, pelvis_tilt_deg=4.0),
        EpisodeRecord(**base, trial=1, foot_slide_m_s=0.3, pelvis_tilt_deg=8.0),
        EpisodeRecord(**base, trial=2),  # not measured: left out of the means
    ]
    assert EpisodeRecord.from_json(recs[0].to_json()) == recs[0]
    (cell,) = summarize(recs)
    assert cell.foot_slide.mean == pytest.approx(0.2) and cell.pelvis_tilt.mean == pytest.approx(6.0)
    with pytest.raises(RecordError, match="foot_slide_m_s: expected None or a finite value >= 0"):
        EpisodeRecord(**base, trial=3, foot_slide_m_s=math.nan)
