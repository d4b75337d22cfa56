"""The env's per-step logs for rsl_rl, the per-skill success EMA and the layout curriculum it drives.

Every log value is a scalar tensor on the env's device (rsl_rl's logger averages those of an iteration; nothing is
read on the host here), written every ``task.log_every`` control steps while the success EMA and the curriculum
advance at every step: ``/reward/<skill>_<term>`` (mean over the worlds in that skill), ``/reward/<regulariser>``,
``/reward/alive``, ``/success/<skill>`` (EMA over finished subtasks), ``/success/plan``, ``/follow/tracking_error``,
``/termination/fall``, ``/termination/unstable`` and ``/curriculum``.
"""

from __future__ import annotations

import torch

from alas.envs.longhorizon import Plan, StepOutcome
from alas.envs.tasks import SKILL_ID, SKILLS


class EnvLog:
    """State: ``success_ema`` (len(SKILLS),) per-skill success among finished subtasks (it also weighs the mid-plan
    starts) and ``curriculum`` () the open fraction of the difficulty-sorted layout pool.

    An attempt (episode) that starts within the first ``warmup_steps`` control steps after the env starts (or a run
    resumes) is not counted: all worlds start together, and failures end attempts before any success can (a Follow
    path takes 8 s), so the attempts of that synchronised start, the first and the quick retries after early
    failures alike, would pull the EMA towards 0 for the first seconds of every chunk. One episode length of
    warm-up covers them.

    ``curriculum``: the ``task.curriculum`` config (None: a fixed fraction ``curriculum_start``); ``alive``: the
    per-step survival reward (logged as is); ``log_every``: control steps between two steps whose scalars are due
    (:attr:`due`)."""

    def __init__(
        self,
        plan: Plan,
        curriculum,
        curriculum_start: float,
        alive: float,
        num_envs: int,
        device,
        warmup_steps: int,
        log_every: int,
    ):
        self.curriculum = torch.tensor(float(curriculum_start), device=device)
        self.success_ema = torch.zeros(len(SKILLS), device=device)
        self._counted = torch.zeros(num_envs, dtype=torch.bool, device=device)  # (N,) its attempt started after warm-up
        self._warmup, self._steps = int(warmup_steps), 0  # host ints: no device read per step
        self._log_every = int(log_every)
        self._step = None if curriculum is None else float(curriculum.step)
        self._success_up = None if curriculum is None else float(curriculum.success_up)
        self._first_skill = int(plan.skill_ids[0])  # host int: reading the device tensor per step would sync
        self._skill_range = torch.arange(len(SKILLS), device=device)
        self._alive = torch.tensor(float(alive), device=device)

    def update(self, out: StepOutcome, dones: torch.Tensor) -> None:
        """Advance the success EMA and the curriculum by one control step: ``out`` the plan's step, ``dones`` (N,)
        bool."""
        ended = out.subtask_ended & self._counted
        self._steps += 1  # the attempts that start after this step (the worlds that are done) start at this count
        if self._steps >= self._warmup:
            self._counted = self._counted | dones
        sel = ended[:, None] & (out.ended_skill[:, None] == self._skill_range)  # (N, S)
        rate = (sel & out.subtask_succeeded[:, None]).float().sum(0) / sel.float().sum(0).clamp_min(1)
        # EMA decay 0.95 per control step that ends a subtask of the skill
        self.success_ema = torch.where(sel.any(0), 0.95 * self.success_ema + 0.05 * rate, self.success_ema)
        self._update_curriculum()

    @property
    def due(self) -> bool:
        """After :meth:`update`: this control step's scalars are logged (the first step, then every ``log_every``-th);
        a host count, no device read."""
        return (self._steps - 1) % self._log_every == 0

    def scalars(
        self,
        results: dict,
        skill: torch.Tensor,
        reg: dict,
        out: StepOutcome,
        fall: torch.Tensor,
        unstable: torch.Tensor,
        dones: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """The logs of one control step (after :meth:`update`): ``results`` skill name -> ``SkillStep``, ``skill``
        (N,) the active skill, ``reg`` regulariser -> (N,) reward, ``out`` the plan's step, ``fall`` / ``unstable`` /
        ``dones`` (N,) bool."""
        log = {}
        active = torch.nn.functional.one_hot(skill, len(SKILLS)).float()  # (N, S)
        count = active.sum(0).clamp_min(1)
        for i, name in enumerate(SKILLS):
            if name not in results:
                continue
            terms = results[name].terms
            means = (torch.stack(list(terms.values()), 1) * active[:, i : i + 1]).sum(0) / count[i]
            log.update({f"/reward/{name}_{t}": v for t, v in zip(terms, means.unbind())})
        regs = torch.stack(list(reg.values()), 1).mean(0)
        log.update({f"/reward/{t}": v for t, v in zip(reg, regs.unbind())})
        log["/reward/alive"] = self._alive
        log.update({f"/success/{name}": v for name, v in zip(SKILLS, self.success_ema.unbind())})
        log["/success/plan"] = out.completed.float().sum() / dones.float().sum().clamp_min(1)
        if "follow" in results:
            active_f = (skill == SKILL_ID["follow"]).float()
            err = results["follow"].metrics["tracking_error"]
            log["/follow/tracking_error"] = (err * active_f).sum() / active_f.sum().clamp_min(1)
        log["/termination/fall"] = fall.float().mean()
        log["/termination/unstable"] = unstable.float().mean()
        log["/curriculum"] = self.curriculum
        return log

    def _update_curriculum(self) -> None:
        """Raise the open fraction by ``curriculum.step`` per control step while the success EMA of the plan's first
        skill exceeds ``curriculum.success_up``."""
        if self._step is None:
            return
        up = self.success_ema[self._first_skill] > self._success_up
        self.curriculum = torch.where(up, (self.curriculum + self._step).clamp(max=1.0), self.curriculum)

    def state_dict(self) -> dict:
        return {"curriculum": self.curriculum.clone(), "success_ema": self.success_ema.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.curriculum.copy_(state["curriculum"].to(self.curriculum.device))
        self.success_ema.copy_(state["success_ema"].to(self.success_ema.device))
