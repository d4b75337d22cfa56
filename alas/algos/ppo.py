"""PPO with an extension point for extra loss terms, and an optional adversarial motion prior.

:class:`PPO` is rsl_rl 5.5.1's PPO whose ``update`` is split so that subclasses
add loss terms without copying the optimisation loop: override
:meth:`PPO.extra_losses` to return named scalar tensors; each is added to the
PPO loss (already weighted) and its mini-batch mean is reported in the loss
dict as ``Loss/<name>``.

``amp_cfg`` (None: off) adds the adversarial motion prior of :mod:`alas.algos.amp` the way rsl_rl adds RND:
:meth:`PPO.construct_algorithm` binds it to the env, :meth:`PPO.process_env_step` mixes its style reward into the
reward, every mini-batch of :meth:`PPO.update` also takes one discriminator step with its own optimiser, and the
update's dict gains ``amp_discriminator``, ``amp_grad_penalty`` (logged as ``Loss/<name>``) and the tags
``AMP/expert_output``, ``AMP/policy_output``, ``Reward/task``, ``Reward/style`` (keys with a ``/``, written as they
are by the runner). Checkpoints gain ``amp_state_dict`` and ``amp_optimizer_state_dict`` (and ``amp_runtime`` with
``prior.exact_resume``).

Invariant: with ``extra_losses`` returning ``{}`` and no ``amp_cfg``, ``update`` performs exactly
the floating-point operations of ``rsl_rl.algorithms.PPO.update`` in the same
order (tested in ``tests/test_train.py``), so adaptive learning rate, symmetry
augmentation / mirror loss, RND, mixed precision and multi-GPU gradient
reduction behave as upstream.

A trained actor starts PPO at the adaptive schedule's floor rate (``LR_FLOOR``), and the schedule raises it while the
policy's KL stays below half of ``desired_kl``: when the actor is warm-started (:meth:`start_from_floor`, called for
``init_from``) and when PPO takes over from the teacher's distillation updates. Starting a converged actor at
``algo.learning_rate`` instead lets the first mini-batches, before the schedule has cut the rate, take steps far
beyond the trust region.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO as RslPPO
from rsl_rl.env import VecEnv
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils.utils import reduce_gradients_in_buckets
from tensordict import TensorDict

from alas.algos.amp import AMP
from alas.algos.teacher import Teacher

LR_FLOOR, LR_CEIL = 1e-5, 1e-2  # the KL-adaptive learning rate's bounds (rsl_rl's)


class PPO(RslPPO):
    """rsl_rl PPO plus :meth:`extra_losses`, and one trunk pass per batch for critics that share the actor's trunk.

    A critic with ``value_from_latent(h, obs)`` (the ALAS shared critic) gets the read-out ``h`` of the actor's
    forward on the same observations just before (the actor's ``last_features``), in :meth:`act` and in every
    mini-batch, so the trunk runs once instead of twice; :meth:`extra_losses` can read the same features through
    :attr:`batch_features`. The values and gradients are those of running the trunk twice.
    """

    batch_features: dict[str, torch.Tensor] | None = None
    """The actor's features of the current mini-batch (its rows first, then any symmetry-augmented ones)."""

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        storage: RolloutStorage,
        amp_cfg: dict | None = None,
        teacher_cfg: dict | None = None,
        **kwargs,
    ) -> None:
        """``amp_cfg``: :class:`~alas.algos.amp.AMP`'s arguments (the ``prior`` node of ``cfg/prior/amp.yaml``) or
        None for no motion prior; ``teacher_cfg``: ``algo.teacher`` (:mod:`alas.algos.teacher`) or None for no
        teacher; the rest as rsl_rl's PPO."""
        super().__init__(actor, critic, storage, **kwargs)
        self.amp = (
            AMP(storage.num_envs, storage.num_transitions_per_env, device=self.device, **amp_cfg) if amp_cfg else None
        )
        self.teacher = None
        if teacher_cfg is not None:
            obs = storage.observations[0]  # (N, ...) per group: the shapes the teacher must read
            self.teacher = Teacher(**teacher_cfg, obs=obs, num_actions=storage.actions.shape[-1], device=self.device)
        self._from_floor = False  # the next PPO update starts at LR_FLOOR (start_from_floor)

    def start_from_floor(self) -> None:
        """The next PPO update (not a distillation update) starts at ``LR_FLOOR``; only with the adaptive schedule,
        which then raises it (module docstring)."""
        self._from_floor = self.schedule == "adaptive" and self.desired_kl is not None

    def _handing_over(self) -> bool:
        """This update is PPO's first after the teacher's distillation updates (derived from the teacher's count, so
        a run resumed between the two still hands over at the floor)."""
        t = self.teacher
        return t is not None and t.mode == "distill" and t.active and t.iterations > 0 and t.updates == t.iterations

    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> PPO:
        """rsl_rl's construction; the motion prior, if any, is then bound to ``env`` (:meth:`AMP.attach`)."""
        alg = RslPPO.construct_algorithm(obs, env, cfg, device)
        if getattr(alg, "amp", None) is not None:
            alg.amp.attach(env)
        return alg

    def take_actor_features(self) -> dict[str, torch.Tensor] | None:
        """The features the actor kept from its latest forward (None for actors that keep none), released there so
        that a mini-batch's autograd graph does not outlive it."""
        feats = getattr(self.actor, "last_features", None)
        if feats is not None:
            self.actor.last_features = None
        return feats

    def _values(self, obs, feats: dict[str, torch.Tensor] | None, **kw) -> torch.Tensor:
        if feats is not None and hasattr(self.critic, "value_from_latent"):
            return self.critic.value_from_latent(feats["h"], obs)
        return self.critic(obs, **kw)

    def _autocast(self):
        """bf16 autocast of the networks' forward passes when ``use_mixed_precision`` is on (off: a no-op)."""
        return torch.amp.autocast(
            device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
        )

    def act(self, obs: TensorDict) -> torch.Tensor:
        """rsl_rl's ``act``, with the critic reading the actor's trunk output where it can.

        With ``use_mixed_precision`` the rollout's forward runs under the same bf16 autocast as the update's (rsl_rl
        autocasts the update only), so the stored log-probabilities and values come from the numerics the update
        recomputes them with: the first mini-batch's ratio is 1 up to kernel choice, not bf16-vs-fp32 noise.
        """
        self.transition.hidden_states = (self.actor.get_hidden_state(), self.critic.get_hidden_state())
        with self._autocast():
            self.transition.actions = self.actor(obs, stochastic_output=True).detach()
            self.transition.values = self._values(obs, self.take_actor_features()).detach()
        self.transition.actions_log_prob = self.actor.get_output_log_prob(self.transition.actions).detach()
        self.transition.distribution_params = tuple(p.detach() for p in self.actor.output_distribution_params)
        self.transition.observations = obs
        return self.transition.actions

    def process_env_step(self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict) -> None:
        """rsl_rl's step record; with the motion prior the stored reward is ``task_weight rewards + style_weight
        r_style`` (:meth:`AMP.observe`, which reads the env's frame after this step)."""
        if self.amp is not None:
            rewards = self.amp.observe(rewards, dones)
        super().process_env_step(obs, rewards, dones, extras)

    def extra_losses(self, batch: RolloutStorage.Batch, original_batch_size: int) -> dict[str, torch.Tensor]:
        """Additional weighted loss terms for one mini-batch (after symmetry augmentation); none by default."""
        return {}

    def reduce_gradients(self, params: list[nn.Parameter]) -> None:
        """Average the gradients of ``params`` over all ranks (no-op on one process); for optimisers other than
        PPO's (whose gradients :meth:`reduce_parameters` averages). Every rank must pass the same list."""
        if self.is_multi_gpu:
            reduce_gradients_in_buckets(params, self.gpu_world_size, self.grad_reduce_bucket_mb)

    def _adapt_learning_rate(self, batch: RolloutStorage.Batch, distribution_params: tuple[torch.Tensor, ...]) -> None:
        """rsl_rl's KL-adaptive learning rate, averaged over GPUs and decided on rank 0."""
        with torch.inference_mode():
            kl = self.actor.get_kl_divergence(batch.old_distribution_params, distribution_params)  # type: ignore
            kl_mean = torch.mean(kl)
            if self.is_multi_gpu:
                torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                kl_mean /= self.gpu_world_size
            if self.gpu_global_rank == 0:
                if kl_mean > self.desired_kl * 2.0:
                    self.learning_rate = max(LR_FLOOR, self.learning_rate / 1.5)
                elif kl_mean < self.desired_kl / 2.0 and kl_mean > 0.0:
                    self.learning_rate = min(LR_CEIL, self.learning_rate * 1.5)
            if self.is_multi_gpu:
                lr_tensor = torch.tensor(self.learning_rate, device=self.device)
                torch.distributed.broadcast(lr_tensor, src=0)
                self.learning_rate = lr_tensor.item()
            self.apply_learning_rate()

    def apply_learning_rate(self) -> None:
        """Write :attr:`learning_rate` into the optimizer's parameter groups (subclasses may give groups their own)."""
        for param_group in self.optimizer.param_groups:
            param_group["lr"] = self.learning_rate

    def _minibatch_loss(self, batch: RolloutStorage.Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Total loss of one mini-batch and its named terms (PPO's, RND, symmetry, then :meth:`extra_losses`)."""
        original_batch_size = batch.observations.batch_size[0]
        if self.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                adv = batch.advantages
                batch.advantages = (adv - adv.mean()) / (adv.std() + 1e-8)  # type: ignore
        if self.symmetry:
            self.symmetry.augment_batch(batch, original_batch_size)
        distill = self.teacher is not None and self.teacher.distilling()  # no surrogate, entropy or LR step

        with self._autocast():
            self.actor(
                batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[0], stochastic_output=True
            )
            actions_log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore
            self.batch_features = self.take_actor_features()
            values = self._values(
                batch.observations, self.batch_features, masks=batch.masks, hidden_state=batch.hidden_states[1]
            )
            distribution_params = tuple(p[:original_batch_size] for p in self.actor.output_distribution_params)
            entropy = self.actor.output_entropy[:original_batch_size]

            if self.desired_kl is not None and self.schedule == "adaptive" and not distill:
                self._adapt_learning_rate(batch, distribution_params)

            ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))  # type: ignore
            surrogate = -torch.squeeze(batch.advantages) * ratio  # type: ignore
            surrogate_clipped = -torch.squeeze(batch.advantages) * torch.clamp(  # type: ignore
                ratio, 1.0 - self.clip_param, 1.0 + self.clip_param
            )
            surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()

            if self.use_clipped_value_loss:
                value_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                value_losses = (values - batch.returns).pow(2)
                value_losses_clipped = (value_clipped - batch.returns).pow(2)
                value_loss = torch.max(value_losses, value_losses_clipped).mean()
            else:
                value_loss = (batch.returns - values).pow(2).mean()

            if distill:
                loss = self.value_loss_coef * value_loss
            else:
                loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean()
            terms = {"value": value_loss, "surrogate": surrogate_loss, "entropy": entropy.mean()}

            if self.rnd:
                terms["rnd"] = self.rnd.compute_loss(batch.observations[:original_batch_size])  # type: ignore
            if self.symmetry:
                terms["symmetry"] = self.symmetry.compute_loss(self.actor, batch, original_batch_size)
                if self.symmetry.use_mirror_loss:
                    loss = loss + self.symmetry.mirror_loss_coeff * terms["symmetry"]
            for name, term in self.extra_losses(batch, original_batch_size).items():
                loss = loss + term
                terms[name] = term
            if self.teacher is not None and (w := self.teacher.weight_now()) > 0:
                mean = distribution_params[0]  # (B, A) the policy's mean action on the un-augmented rows
                terms["teacher"] = w * self.teacher.loss(batch.observations[:original_batch_size], mean)
                loss = loss + terms["teacher"]
        self.batch_features = None
        return loss, terms

    def update(self) -> dict[str, float]:
        """Optimisation epochs over the rollout; returns the mean of every loss term."""
        if self.actor.is_recurrent or self.critic.is_recurrent:
            generator = self.storage.recurrent_mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
        else:
            generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)

        if self._handing_over():
            self.start_from_floor()
        if self._from_floor and not (self.teacher is not None and self.teacher.distilling()):
            self.learning_rate, self._from_floor = LR_FLOOR, False
            self.apply_learning_rate()
        sums: dict[str, torch.Tensor] = {}
        amp_batch = self.storage.num_envs * self.storage.num_transitions_per_env // self.num_mini_batches
        if self.amp is not None:
            self.amp.update_normalization(min(amp_batch, self.amp.batch_size) * self.num_mini_batches)
        for batch in generator:
            loss, terms = self._minibatch_loss(batch)
            self.optimizer.zero_grad()
            loss.backward()
            if self.rnd:
                self.rnd.optimizer.zero_grad()
                terms["rnd"].backward()
            if self.is_multi_gpu:
                self.reduce_parameters()
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            if self.rnd:
                self.rnd.optimizer.step()
            if self.amp is not None:
                terms.update(self.amp.discriminator_step(amp_batch, self.reduce_gradients))
            for name, term in terms.items():  # summed on the device: no host sync per mini-batch
                sums[name] = sums[name] + term.detach() if name in sums else term.detach()

        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)  # type: ignore
        self.critic.update_normalization(obs)  # type: ignore
        if self.rnd:
            self.rnd.update_normalization(obs)  # type: ignore

        num_updates = self.num_learning_epochs * self.num_mini_batches
        self.storage.clear()
        if self.teacher is not None and self.teacher.active:
            self.teacher.updates += 1
        if not sums:
            return {}
        means = torch.stack([v.float() for v in sums.values()]) / num_updates
        if self.amp is None:
            return dict(zip(sums, means.tolist()))  # one host sync per update
        rollout = self.amp.finish_update()  # already means over the rollout's steps
        values = torch.cat([means, torch.stack(list(rollout.values()))]).tolist()
        return dict(zip([*sums, *rollout], values))

    # ------------------------------------------------------------------ modes, checkpoints, ranks
    def train_mode(self) -> None:
        super().train_mode()
        if self.amp is not None:
            self.amp.train()

    def eval_mode(self) -> None:
        super().eval_mode()
        if self.amp is not None:
            self.amp.eval()

    def save(self) -> dict:
        """rsl_rl's dict plus, with the motion prior, ``amp_state_dict`` (discriminator and normaliser) and
        ``amp_optimizer_state_dict``."""
        state = super().save()
        if self.amp is not None:
            state["amp_state_dict"] = self.amp.state_dict()
            state["amp_optimizer_state_dict"] = self.amp.optimizer.state_dict()
            if self.amp.exact_resume:
                state["amp_runtime"] = self.amp.runtime_state()
        if self.teacher is not None:
            state["teacher_updates"] = self.teacher.updates
        return state

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """rsl_rl's load, then the motion prior's state: the discriminator and its normaliser (``load_cfg["amp"]``,
        default on), its Adam state where the optimizer is loaded. A checkpoint without a discriminator leaves this
        run's untrained one; one with a discriminator loaded into a run without the prior keeps it unused."""
        result = super().load(loaded_dict, load_cfg, strict)
        if self.teacher is not None and result:  # a resumed run continues the teacher's schedule
            self.teacher.updates = int(loaded_dict.get("teacher_updates", 0))
        saved = loaded_dict.get("amp_state_dict")
        if self.amp is None or (load_cfg is not None and not load_cfg.get("amp", True)):
            if saved is not None and self.amp is None:
                print("[alas] the checkpoint's AMP discriminator is not used: this run has prior=none")
            return result
        if saved is None:
            print("[alas] the checkpoint has no AMP discriminator: it starts untrained")
            return result
        self.amp.load_state_dict(saved, strict=strict)
        if (load_cfg is None or load_cfg.get("optimizer")) and "amp_optimizer_state_dict" in loaded_dict:
            self.amp.optimizer.load_state_dict(loaded_dict["amp_optimizer_state_dict"])
        runtime = loaded_dict.get("amp_runtime")
        if runtime is not None and not self.amp.load_runtime_state(runtime):
            print("[alas] the checkpoint's AMP windows and replay buffer are of another size: they start afresh")
        return result

    def broadcast_parameters(self) -> None:
        """rsl_rl's broadcast of rank 0's models, plus the discriminator and its normaliser."""
        super().broadcast_parameters()
        if self.amp is not None:
            for tensor in self.amp.state_dict().values():
                torch.distributed.broadcast(tensor, src=0)
