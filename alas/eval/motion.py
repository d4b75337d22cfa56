"""Motion-quality measures of an evaluation rollout, per episode: foot sliding and pelvis tilt.

- **Foot sliding** (m/s): the mean horizontal speed of a foot body (``FOOT_BODIES``: each ankle and toe) over the
  control steps in which it stands on something. A body stands when one of its geoms has a MuJoCo contact with a
  geom outside the humanoid other than the box (floor, furniture, walls). Its speed is its horizontal displacement
  over the control step divided by the step's duration, counted in a step where it touched at the step's start and
  its end (one that lands or lifts within the step is not sliding; a heel lifting about a planted toe moves the
  ankle, not the toe). NaN for an episode with no such step.
- **Pelvis tilt** (deg): the mean over the episode's control steps of the angle between the pelvis' up axis and
  world up.

Both read the simulator after every ``env.step``; a world reset in that step already holds its next episode,
so an episode's values cover its steps up to the one before it ended. Evaluation only: training never runs this.
"""

from __future__ import annotations

import math

import torch

from alas.envs.humanoid import BODY_NAMES, FOOT_BODIES
from alas.envs.scene import SLOT_ID


def tilt_deg(quat: torch.Tensor) -> torch.Tensor:
    """(N,) angle (deg) between the body's up axis and world +z for its world quaternions ``quat`` (N, 4) (w, x, y,
    z; unit): acos(1 - 2 (x^2 + y^2))."""
    up_z = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)
    return torch.rad2deg(torch.acos(up_z.clamp(-1.0, 1.0)))


def sliding_speed(before: torch.Tensor, after: torch.Tensor, dt: float) -> torch.Tensor:
    """(N, F) horizontal speed (m/s) of the bodies whose positions (N, F, 3) moved from ``before`` to ``after`` in
    ``dt`` seconds."""
    return torch.linalg.norm(after[..., :2] - before[..., :2], dim=-1) / dt


class MotionStats:
    """Per-world running sums of the current episode and its values when it ends (module docstring)."""

    def __init__(self, env):
        sim, m = env.sim, env.sim.mj_model
        dev, n = sim.device, sim.num_envs
        feet = [m.body(b).id for b in FOOT_BODIES]
        human = {m.body(b).id for b in BODY_NAMES}
        foot_of = torch.full((m.ngeom,), -1, dtype=torch.long)  # index into FOOT_BODIES, -1: not a foot geom
        support = torch.ones(m.ngeom, dtype=torch.bool)  # geoms a foot may stand on
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            support[g] = body not in human
            if body in feet:
                foot_of[g] = feet.index(body)
        g0, k = int(env.ids.slot_geom_start[SLOT_ID["box"]]), int(env.ids.slot_ngeom[SLOT_ID["box"]])
        support[g0 : g0 + k] = False
        self.sim, self.dt, self.n = sim, float(env.dt), n
        self.foot_of, self.support = foot_of.to(dev), support.to(dev)
        self.feet = torch.tensor(feet, device=dev)
        self.pelvis = m.body("Pelvis").id
        z = lambda *s: torch.zeros(*s, device=dev)  # noqa: E731
        self.slide_sum, self.slide_steps, self.tilt_sum, self.steps = z(n), z(n), z(n), z(n)
        self.prev_pos = sim.xpos[:, self.feet].clone()  # (N, F, 3), F = len(FOOT_BODIES)
        self.prev_on = self.on_support()  # (N, F)

    def on_support(self) -> torch.Tensor:
        """(N, F) bool: each foot body has a contact with a support geom now."""
        s = self.sim
        rows = torch.arange(s.contact_geom.shape[0], device=s.contact_geom.device) < s.nacon[0]
        g0, g1 = s.contact_geom[:, 0].long(), s.contact_geom[:, 1].long()
        out = torch.zeros(self.n, len(FOOT_BODIES), dtype=torch.bool, device=s.contact_geom.device)
        for foot, other in ((g0, g1), (g1, g0)):
            body = self.foot_of[foot]
            hit = rows & (body >= 0) & self.support[other]
            out[s.contact_worldid[hit].long(), body[hit]] = True
        return out

    def step(self, done: torch.Tensor) -> dict[str, torch.Tensor]:
        """After an ``env.step`` whose ``done`` (N,) worlds were reset: this step's terms join each world's sums, the
        finished worlds' episode values are returned as ``foot_slide`` (m/s) and ``pelvis_tilt`` (deg), (N,) each
        (NaN where a world has not finished or, for sliding, had no standing step), and their sums restart."""
        s = self.sim
        pos, on = s.xpos[:, self.feet], self.on_support()
        keep = (~done).float()
        standing = (self.prev_on & on).float() * keep[:, None]  # (N, F)
        speed = sliding_speed(self.prev_pos, pos, self.dt)
        self.slide_sum += (speed * standing).sum(-1)
        self.slide_steps += standing.sum(-1)
        self.tilt_sum += tilt_deg(s.xquat[:, self.pelvis]) * keep
        self.steps += keep
        nan = torch.full_like(self.steps, math.nan)
        out = {
            "foot_slide": torch.where(done & (self.slide_steps > 0), self.slide_sum / self.slide_steps, nan),
            "pelvis_tilt": torch.where(done & (self.steps > 0), self.tilt_sum / self.steps, nan),
        }
        for acc in (self.slide_sum, self.slide_steps, self.tilt_sum, self.steps):
            acc.masked_fill_(done, 0.0)
        self.prev_pos, self.prev_on = pos.clone(), on
        return out
