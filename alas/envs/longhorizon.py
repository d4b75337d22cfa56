"""Task plans as data, and the batched state machine that runs them.

A plan is a tuple of skills (``layouts.PLANS``); each subtask's object comes
from the world's layout. LH1 "Sit on chair": follow, carry, climb, sit; LH2
"Sit on sofa": follow, carry, follow, sit; LH3 "Go to bed": follow, carry,
follow, climb, sit. A single skill is a plan of one.

Rules (per world): subtasks run in order; the next starts at the step the
current one succeeds. A fall, a skill failure or a subtask time-out ends the
attempt as a failure (terminal); a carry that grasped but did not transport
scores 0.5 and also ends the sequence. Reaching the episode limit (120 s for
LH plans) is a time-out, bootstrapped by PPO. Progress reward
``(k + r_k) / K`` grows with the plan, so idling in an early subtask never pays;
completing the plan pays the value of staying at full progress (``StepOutcome.reward``),
so lingering short of the last success never pays either.

``trained`` marks the subtasks that training visits (the paper's protocol trains LH1 on Follow and
Carry only and reaches Climb and Sit compositionally): in training, succeeding at the last trained
subtask before an untrained one completes the attempt, and no world starts inside an untrained one.
Evaluation runs the whole plan.

With ``sim.env_kernels`` the Warp kernel ``alas.envs.kernels.plan`` runs the env's plan step (``advance`` and
``StepOutcome.reward``); this module is its reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from alas.envs.tasks import SKILL_ID

EPISODE_KEYS = ("done", "outcome", "success_time", "fall", "timeout", "total_time", "layout", "trial", "episode")


@dataclass
class PlanState:
    k: torch.Tensor  # (N,) long, index of the current subtask (K once the plan is complete)
    outcome: torch.Tensor  # (N, K) float in {0, 0.5, 1}
    success_time: torch.Tensor  # (N, K) s since the episode start (NaN: not succeeded)


@dataclass
class StepOutcome:
    advanced: torch.Tensor  # (N,) the current subtask succeeded this step
    completed: torch.Tensor  # (N,) the last subtask succeeded this step
    failed: torch.Tensor  # (N,) fall / skill failure / subtask time-out this step
    time_out: torch.Tensor  # (N,) the episode time limit was reached (not a failure)
    done: torch.Tensor  # (N,) the attempt ended (completed, failed or timed out)
    subtask_ended: torch.Tensor  # (N,) a subtask ended this step (success or failure)
    subtask_succeeded: torch.Tensor  # (N,) ... and it succeeded
    ended_skill: torch.Tensor  # (N,) skill id of that subtask
    k_before: torch.Tensor  # (N,) subtask index at the start of the step
    num_subtasks: int

    def progress_reward(self, r_skill: torch.Tensor) -> torch.Tensor:
        """(k + r_k) / K with the subtask index before this step's advance."""
        return (self.k_before.float() + r_skill) / self.num_subtasks

    def reward(
        self,
        r_skill: torch.Tensor,
        task: float,
        alive: float,
        subtask_bonus: float,
        completion_bonus: float,
        success_gamma: float,
    ) -> torch.Tensor:
        """(N,) plan reward of this step: ``task * (k + r_k) / K + alive``, ``subtask_bonus`` when a subtask
        succeeds and, when the plan completes, ``completion_bonus + (task + alive) / (1 - success_gamma)``.

        ``alive`` is paid every step, so that ending the episode early (a fall) forfeits a positive stream even
        while the regularisers outweigh the skill reward. Completing ends the episode. Without the last term a
        world that lingers just short of success keeps earning up to ``task + alive`` per step until its time limit
        (~``(task + alive) / (1 - gamma)`` discounted), which pays more than finishing; with it, finishing is worth
        at least as much as staying at full progress forever.
        """
        return (
            task * self.progress_reward(r_skill)
            + alive
            + subtask_bonus * self.advanced.float()
            + (completion_bonus + (task + alive) / (1.0 - success_gamma)) * self.completed.float()
        )


class Plan:
    """The plan of a task; ``skill_ids`` (K,) lives on ``device`` so stepping never copies from the host."""

    def __init__(self, skills: tuple[str, ...], device="cpu", trained: tuple[str, ...] | None = None):
        """``trained``: the skills training visits (None: all); subtasks of other skills end a training attempt."""
        bad = [s for s in skills if s not in SKILL_ID]
        if not skills or bad:
            raise ValueError(f"task.plan={list(skills)}: unknown skills {bad}; expected a list of {list(SKILL_ID)}")
        self.skills = tuple(skills)
        self.num_subtasks = len(skills)
        self.skill_ids = torch.tensor([SKILL_ID[s] for s in skills], dtype=torch.long, device=device)
        trained = self.skills if trained is None else tuple(trained)
        if not trained or trained[0] != self.skills[0] or set(trained) - set(self.skills):
            raise ValueError(
                f"task.train_subtasks={list(trained)}: expected skills of the plan {list(self.skills)} "
                f"starting with its first, {self.skills[0]!r}"
            )
        trained_k = [s in trained for s in self.skills]
        # (K,) subtask k is trained; (K,) a success at k completes a training attempt (the plan's end or an untrained
        # subtask next)
        self.trained = torch.tensor(trained_k, dtype=torch.bool, device=device)
        self.last_trained = torch.tensor(
            [trained_k[k] and (k == self.num_subtasks - 1 or not trained_k[k + 1]) for k in range(self.num_subtasks)],
            dtype=torch.bool,
            device=device,
        )

    def new_state(self, n: int, device) -> PlanState:
        k = self.num_subtasks
        return PlanState(
            torch.zeros(n, dtype=torch.long, device=device),
            torch.zeros(n, k, device=device),
            torch.full((n, k), float("nan"), device=device),
        )

    def current_skill(self, st: PlanState) -> torch.Tensor:
        """(N,) skill id of the current subtask (the last one once complete)."""
        return self.skill_ids[st.k.clamp(max=self.num_subtasks - 1)]

    def reset(self, st: PlanState, mask: torch.Tensor, start: torch.Tensor) -> None:
        """Worlds in ``mask`` restart at subtask ``start`` (N,); earlier subtasks count as done."""
        k = torch.arange(self.num_subtasks, device=st.k.device)
        st.k.copy_(torch.where(mask, start, st.k))
        before = (k[None] < start[:, None]).float()
        st.outcome.copy_(torch.where(mask[:, None], before, st.outcome))
        st.success_time.copy_(torch.where(mask[:, None], torch.where(before > 0, 0.0, float("nan")), st.success_time))

    def sample_start(self, u: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """(N,) start subtask from uniforms ``u`` (N,) and probabilities ``weights`` (K,)."""
        cdf = weights.cumsum(0)
        return torch.searchsorted(cdf, (u * cdf[-1]).contiguous()[:, None]).squeeze(1).clamp(max=self.num_subtasks - 1)

    def advance(
        self, st: PlanState, success, fail, grasped, ep_time, sub_t, limit, episode_s: float, training: bool = False
    ) -> StepOutcome:
        """Apply one step's success / failure (N,) bools to the plan state (in place); ``training``: a success at
        the last trained subtask completes the attempt."""
        k0 = st.k.clone()
        n = k0.shape[0]
        idx = torch.arange(n, device=k0.device)
        kc = k0.clamp(max=self.num_subtasks - 1)
        skill = self.skill_ids[kc]
        active = k0 < self.num_subtasks
        succ = success & active
        timeout_sub = (sub_t > limit) & active & ~succ
        failed = (fail | timeout_sub) & active & ~succ
        # a carry that ends with a grasp but no transport scores 0.5, also when the episode limit ends it
        # (single-skill Carry: episode_s equals the subtask limit, so its attempts end that way)
        ended = failed | ((ep_time >= episode_s) & active & ~succ)
        half = ended & grasped & (skill == SKILL_ID["carry"])
        out_k = torch.where(succ, 1.0, torch.where(half, 0.5, st.outcome[idx, kc]))
        st.outcome[idx, kc] = out_k
        st.success_time[idx, kc] = torch.where(succ, ep_time, st.success_time[idx, kc])
        st.k.copy_(k0 + succ.long())
        completed = succ & ((st.k == self.num_subtasks) | (training & self.last_trained[kc]))
        time_out = (ep_time >= episode_s) & ~completed & ~failed
        done = completed | failed | time_out
        return StepOutcome(
            advanced=succ,
            completed=completed,
            failed=failed,
            time_out=time_out,
            done=done,
            subtask_ended=succ | failed,
            subtask_succeeded=succ,
            ended_skill=skill,
            k_before=k0,
            num_subtasks=self.num_subtasks,
        )

    def episode_extras(self, st: PlanState, out: StepOutcome, done, fall, layout, trial, episode, ep_time) -> dict:
        """Episode-record tensors for all worlds; rows where ``done`` is false are not finished attempts."""
        return {
            "done": done.clone(),
            "outcome": st.outcome.clone(),
            "success_time": st.success_time.clone(),
            "fall": fall & done & ~out.completed,
            "timeout": out.time_out & done,
            "total_time": ep_time.clone(),
            "layout": layout.clone(),
            "trial": trial.clone(),
            "episode": episode.clone(),
        }
