"""Adversarial motion prior (AMP, Peng et al. 2021, with TokenHSI's settings) as an extension of the project's PPO.

Built the way rsl_rl 5.5.1 builds its RND extension (``rsl_rl.extensions.rnd``): the algorithm constructs
:class:`AMP` from a config dict (``amp_cfg``, the ``prior`` node of ``cfg/prior/amp.yaml``), every
``process_env_step`` adds its reward, every mini-batch of ``update`` takes one step of its own optimiser, and the
update returns the means of its terms.

- **Observations.** After each env step the features of the env's ``amp_frame()`` (:mod:`alas.motion.amp_obs`)
  that some clip moves (``features``, :func:`~alas.motion.amp_obs.moving_features`: d of the 166) are appended
  to every world's window of the last K frames (:class:`~alas.motion.amp_obs.FrameWindow`, oldest first; a world
  reset by that step restarts its window from its new start frame). A window is one discriminator sample (K d,).
- **Discriminator.** An MLP D (``hidden_dims``, ``activation``, one linear output) on windows normalised by an
  ``EmpiricalNormalization`` (updated once per update, before the discriminator steps, with an epoch's worth of
  the rollout's windows and as many expert windows). Least-squares GAN loss with
  targets +1 for expert and -1 for policy windows, a gradient penalty on the expert windows (w.r.t. the normalised
  input), weight decay of the logit layer (``logit_reg``) and of all weights (``weight_decay``):
  ``L = E_e[(D - 1)^2] + E_p[(D + 1)^2] + grad_penalty E_e[|dD/dx|^2] + logit_reg |W_out|^2
  + weight_decay sum |W|^2``. Its own Adam (``learning_rate``).
- **Samples per discriminator step** (one per PPO mini-batch): ``n = min(batch_size, PPO mini-batch size)`` windows
  of the current rollout, ``n`` from the replay buffer of earlier rollouts (none while it is empty), ``n`` expert
  windows: a clip drawn with probability proportional to its number of K-frame windows (~ its length), a uniform
  start frame. After the update a random ``replay_keep`` fraction of the rollout's windows enters the replay
  buffer (FIFO, ``replay_size`` windows, sampled uniformly).
- **Reward.** ``r_style = max(0, 1 - 0.25 (D - 1)^2)`` per world and step, and the PPO reward is
  ``task_weight r_task + style_weight r_style``. A world reset by the step shows its next start, not the end of the
  episode the transition belongs to: that transition keeps the world's previous style reward.
- **Reference-state initialisation** (``reference_starts`` > 0): :mod:`alas.motion.reference_starts`, attached to
  the env by :meth:`AMP.attach`.

Windows are float32 on the algorithm's device: the rollout keeps S x N of them and the replay ``replay_size``, each
K x d floats (4.0 KB at K = 10 with the bundled clips' d = 101). Nothing in a rollout step syncs with the host.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn as nn
from rsl_rl.modules import MLP, EmpiricalNormalization

from alas.motion.amp_obs import FrameWindow, clip_features, moving_features

PRIOR_NAMES = ("none", "amp")
"""Values of the ``prior`` config group (``cfg/prior/<name>.yaml``)."""


def amp_config(run_cfg: dict | None) -> dict | None:
    """The ``prior`` node of a resolved run config as :class:`AMP`'s keyword arguments; None for ``prior: none`` or a
    config without a ``prior`` node."""
    prior = (run_cfg or {}).get("prior")
    if prior is None or prior["name"] == "none":
        return None
    if prior["name"] != "amp":
        raise ValueError(f"prior={prior['name']}: expected one of {' | '.join(PRIOR_NAMES)}")
    return {k: v for k, v in prior.items() if k != "name"}


def style_reward(d: torch.Tensor) -> torch.Tensor:
    """AMP's style reward ``max(0, 1 - 0.25 (d - 1)^2)`` of discriminator outputs ``d`` (any shape)."""
    return torch.clamp(1.0 - 0.25 * (d - 1.0).square(), min=0.0)


def lsgan_loss(d_expert: torch.Tensor, d_policy: torch.Tensor) -> torch.Tensor:
    """Least-squares GAN loss ``E[(d_expert - 1)^2] + E[(d_policy + 1)^2]`` (outputs of shape (B,) or (B, 1))."""
    return (d_expert - 1.0).square().mean() + (d_policy + 1.0).square().mean()


def gradient_penalty(outputs: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
    """``E[|dD/dx|^2]``: the mean over rows of the squared gradient norm of ``outputs`` (B,) or (B, 1), D of each row
    of ``inputs`` (B, D) (a leaf that requires grad), with the graph kept so that the penalty can be differentiated
    w.r.t. D's parameters."""
    (grad,) = torch.autograd.grad(outputs.sum(), inputs, create_graph=True)
    return grad.square().sum(-1).mean()


class ReplayBuffer:
    """A FIFO ring of the newest ``capacity`` rows of width ``dim`` on ``device``, sampled uniformly with
    replacement. The fill level is a host int (insert sizes are host ints), so nothing syncs with the device."""

    def __init__(self, capacity: int, dim: int, device: str | torch.device = "cpu"):
        if capacity < 1:
            raise ValueError(f"replay buffer capacity must be >= 1, got {capacity}")
        self.data = torch.zeros(capacity, dim, device=device)  # (C, dim)
        self.capacity, self.head, self.filled = capacity, 0, 0

    def __len__(self) -> int:
        return self.filled

    def insert(self, x: torch.Tensor) -> None:
        """Append the rows of ``x`` (B, dim), oldest first; beyond ``capacity`` the oldest rows are overwritten."""
        x = x[-self.capacity :]
        idx = (self.head + torch.arange(x.shape[0], device=self.data.device)) % self.capacity
        self.data[idx] = x
        self.head = (self.head + x.shape[0]) % self.capacity
        self.filled = min(self.capacity, self.filled + x.shape[0])

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, dim) rows drawn uniformly (with replacement) from the filled part."""
        if self.filled == 0:
            raise ValueError("cannot sample an empty replay buffer")
        idx = torch.randint(self.filled, (n,), device=self.data.device, generator=generator)
        return self.data[idx]


class ExpertWindows:
    """K-frame windows of expert features: ``clips`` is a list of (F_c, d) per-frame features; a window starts at
    any frame f of a clip with f + K <= F_c, all starts equally likely (so a clip is drawn in proportion to its
    F_c - K + 1 windows). Clips shorter than K frames are left out."""

    def __init__(self, clips: list[torch.Tensor], window: int, names: list[str] | None = None):
        names = names or [str(i) for i in range(len(clips))]
        kept = [(n, c) for n, c in zip(names, clips) if c.shape[0] >= window]
        if not kept:
            raise ValueError(
                f"no motion clip has the {window} frames of an AMP window (clips: "
                f"{', '.join(f'{n} ({c.shape[0]})' for n, c in zip(names, clips))})"
            )
        self.frames = torch.cat([c for _, c in kept])  # (F, d), the clips back to back
        ends = torch.cumsum(torch.tensor([c.shape[0] for _, c in kept]), 0)
        self.starts = torch.cat([torch.arange(e - c.shape[0], e - window + 1) for (_, c), e in zip(kept, ends)]).to(
            self.frames.device
        )  # (W,) valid first frames
        self.window = window
        self.names = [n for n, _ in kept]

    @property
    def num_windows(self) -> int:
        return self.starts.shape[0]

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, K d) windows, oldest frame first, drawn uniformly over all valid starts."""
        first = self.starts[torch.randint(self.num_windows, (n,), device=self.frames.device, generator=generator)]
        idx = first[:, None] + torch.arange(self.window, device=self.frames.device)  # (n, K)
        return self.frames[idx].flatten(1)


class AMP(nn.Module):
    """The discriminator, its normaliser and optimiser, the windows and the buffers (module docstring).

    Constructed by :class:`alas.algos.ppo.PPO` from ``amp_cfg`` plus the rollout size (``num_envs`` worlds x
    ``num_steps`` steps); :meth:`attach` binds the env (frame source, expert clips at the env's rate, reference
    starts) before the first step. State dict: the discriminator (``discriminator.*``), the normaliser
    (``normalizer.*``) and the indices of the frame features it sees (``features``, set by the clips); the Adam
    state is :attr:`optimizer`'s. The windows, the last style rewards and the replay buffer are
    :meth:`runtime_state`, which full checkpoints keep with ``exact_resume`` (then a resumed run is bit-identical to
    one that never stopped); otherwise a resumed run refills them.
    """

    def __init__(
        self,
        num_envs: int,
        num_steps: int,
        clips: str,
        window: int,
        hidden_dims: list[int],
        activation: str,
        learning_rate: float,
        batch_size: int,
        grad_penalty: float,
        logit_reg: float,
        weight_decay: float,
        replay_size: int,
        replay_keep: float,
        task_weight: float,
        style_weight: float,
        reference_starts: float,
        exact_resume: bool = False,
        device: str = "cpu",
    ):
        super().__init__()
        if not 0.0 <= replay_keep <= 1.0 or not 0.0 <= reference_starts <= 1.0 or batch_size < 1:
            raise ValueError(
                f"prior.replay_keep and prior.reference_starts must lie in [0, 1] and prior.batch_size "
                f"be >= 1, got {replay_keep}, {reference_starts}, {batch_size}"
            )
        self.device = device
        self.num_envs, self.num_steps, self.window_size = num_envs, num_steps, window
        self.clip_source, self.reference_fraction = clips, float(reference_starts)
        self.batch_size, self.replay_keep = batch_size, replay_keep
        self.grad_penalty, self.logit_reg, self.weight_decay = grad_penalty, logit_reg, weight_decay
        self.task_weight, self.style_weight = task_weight, style_weight
        self.exact_resume = bool(exact_resume)
        from alas.motion.clips import DEFAULT_FPS, load_clips

        self._clips = load_clips(clips, DEFAULT_FPS)  # attach reuses them for an env at that rate
        frames = torch.cat([clip_features(c) for c in self._clips])  # (F, FRAME_DIM)
        self.register_buffer("features", moving_features(frames).to(device))  # (d',) frame features a clip moves
        dim = window * self.features.numel()
        self.discriminator = MLP(dim, 1, hidden_dims, activation).to(device)
        self.normalizer = EmpiricalNormalization(shape=[dim], until=int(1.0e8)).to(device)
        self.optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=learning_rate)
        self.window = FrameWindow(num_envs, window, self.features.numel(), device)
        self.rollout = torch.zeros(num_steps, num_envs, dim, device=device)  # (S, N, K d) this rollout's windows
        self.replay = ReplayBuffer(replay_size, dim, device)
        self.expert: ExpertWindows | None = None
        self.frame_source: Callable[[], torch.Tensor] | None = None
        self._step = 0
        self._last_style = torch.zeros(num_envs, device=device)
        self._reward_sums = torch.zeros(2, device=device)  # task, style: sums over the rollout of per-step means

    # ------------------------------------------------------------------ set-up
    def attach(self, env) -> None:
        """Bind ``env``: its ``amp_frame()`` is the frame source (the windows start from its current state), the
        expert clips are loaded at its control rate ``1 / env.dt`` (30 Hz for envs without ``dt``), and with
        ``reference_starts`` > 0 its fresh Follow starts draw clip frames (:mod:`alas.motion.reference_starts`)."""
        from alas.motion.clips import DEFAULT_FPS, load_clips

        if not callable(getattr(env, "amp_frame", None)):
            raise ValueError(
                f"prior=amp needs an env with amp_frame() (alas.envs.hsi_env.HSIEnv); {type(env).__name__} has none"
            )
        dt = getattr(env, "dt", None)
        fps = DEFAULT_FPS if dt is None else 1.0 / float(dt)
        clips = self._clips if math.isclose(fps, DEFAULT_FPS) else load_clips(self.clip_source, fps)
        self.expert = ExpertWindows(
            [clip_features(c, device=self.device)[:, self.features] for c in clips],
            self.window_size,
            [c.name for c in clips],
        )
        self.frame_source = lambda: env.amp_frame()[:, self.features]
        self.window.reset(self.frame_source().to(self.device))
        if self.reference_fraction > 0:
            from alas.motion import reference_starts

            reference_starts.attach(env, clips, self.reference_fraction)

    # ------------------------------------------------------------------ rollout
    def discriminate(self, windows: torch.Tensor) -> torch.Tensor:
        """(B,) discriminator outputs of raw windows (B, K d) (normalised here)."""
        return self.discriminator(self.normalizer(windows)).squeeze(-1)

    def observe(self, task_rewards: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
        """After an env step: append the env's frame to the windows, store them in the rollout, and return the mixed
        reward ``task_weight task_rewards + style_weight r_style`` (N,)."""
        if self.frame_source is None:
            raise RuntimeError("AMP.attach(env) must be called before the first env step")
        windows = self.window.push(self.frame_source().to(self.device), dones).flatten(1)  # (N, K d)
        self.rollout[self._step % self.num_steps].copy_(windows)
        self._step += 1
        style = torch.where(dones.bool(), self._last_style, style_reward(self.discriminate(windows)))
        self._last_style.copy_(style)
        self._reward_sums += torch.stack([task_rewards.float().mean(), style.mean()])
        return self.task_weight * task_rewards + self.style_weight * style

    # ------------------------------------------------------------------ update
    def update_normalization(self, n: int) -> None:
        """Before an update's discriminator steps: one update of the normaliser with ``n`` (at most the rollout's)
        random windows of the rollout and as many expert windows, so that the discriminator trains on the
        statistics that the next rollout's style rewards use."""
        flat = self.rollout.flatten(0, 1)
        n = max(1, min(n, flat.shape[0]))
        policy = flat[torch.randperm(flat.shape[0], device=flat.device)[:n]]
        self.normalizer.update(torch.cat([policy, self.expert.sample(n)]))

    def discriminator_step(
        self, mini_batch_size: int, reduce: Callable[[list[nn.Parameter]], None] | None = None
    ) -> dict[str, torch.Tensor]:
        """One optimiser step of the discriminator on fresh samples (module docstring); ``reduce`` averages the
        gradients over ranks. Returns the detached terms: ``amp_discriminator`` (the least-squares loss),
        ``amp_grad_penalty`` (E_e |dD/dx|^2, unweighted) and the mean outputs ``AMP/expert_output`` and
        ``AMP/policy_output``."""
        n = max(1, min(self.batch_size, mini_batch_size))
        flat = self.rollout.flatten(0, 1)
        policy = flat[torch.randint(flat.shape[0], (n,), device=flat.device)]
        if len(self.replay):
            policy = torch.cat([policy, self.replay.sample(n)])
        expert = self.expert.sample(n)
        x_e = self.normalizer(expert).requires_grad_(True)
        d_p = self.discriminator(self.normalizer(policy)).squeeze(-1)
        d_e = self.discriminator(x_e).squeeze(-1)
        disc = lsgan_loss(d_e, d_p)
        gp = gradient_penalty(d_e, x_e)
        weights = [m.weight for m in self.discriminator if isinstance(m, nn.Linear)]
        loss = (
            disc
            + self.grad_penalty * gp
            + self.logit_reg * weights[-1].square().sum()
            + self.weight_decay * sum(w.square().sum() for w in weights)
        )
        self.optimizer.zero_grad()
        loss.backward()
        if reduce is not None:
            reduce(list(self.discriminator.parameters()))
        self.optimizer.step()
        return {
            "amp_discriminator": disc.detach(),
            "amp_grad_penalty": gp.detach(),
            "AMP/expert_output": d_e.detach().mean(),
            "AMP/policy_output": d_p.detach().mean(),
        }

    def finish_update(self) -> dict[str, torch.Tensor]:
        """After the update's discriminator steps: a random ``replay_keep`` fraction of the rollout's windows enters
        the replay buffer; returns the rollout's mean per-step rewards ``Reward/task`` and ``Reward/style`` (device
        scalars) and restarts their sums."""
        flat = self.rollout.flatten(0, 1)
        keep = min(self.replay.capacity, math.ceil(self.replay_keep * flat.shape[0]))
        if keep:
            self.replay.insert(flat[torch.randperm(flat.shape[0], device=flat.device)[:keep]])
        means = self._reward_sums / max(self._step, 1)
        self._reward_sums = torch.zeros_like(self._reward_sums)
        self._step = 0
        return {"Reward/task": means[0], "Reward/style": means[1]}

    # ------------------------------------------------------------------ exact resume
    def runtime_state(self) -> dict:
        """Between updates: the frame windows (N, K, d), the last style rewards (N,) and the filled replay rows with
        the ring's head (copies)."""
        r = self.replay
        return {
            "windows": self.window.buf.clone(),
            "last_style": self._last_style.clone(),
            "replay": r.data[: r.filled].clone(),
            "replay_head": r.head,
        }

    def load_runtime_state(self, state: dict) -> bool:
        """Restore :meth:`runtime_state`; False (nothing restored) when it was saved for another world count, window
        or replay size."""
        r = self.replay
        saved = state["replay"]
        if (
            state["windows"].shape != self.window.buf.shape
            or saved.shape[0] > r.capacity
            or saved.shape[1:] != r.data.shape[1:]
        ):
            return False
        self.window.buf.copy_(state["windows"])
        self._last_style.copy_(state["last_style"])
        r.filled, r.head = state["replay"].shape[0], int(state["replay_head"])
        r.data[: r.filled] = state["replay"].to(r.data.device)
        return True

    def forward(self, *args, **kwargs):
        raise RuntimeError("AMP has no forward; use discriminate(windows) or observe(task_rewards, dones)")
