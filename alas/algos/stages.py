"""The three-stage ALAS training protocol (paper Sec. 3.4) on top of the project's PPO and runner.

:class:`StageRunner` picks the stage of every iteration from ``stages.iterations = [s1, s2, s3]``
(iterations ``[0, s1)`` are stage 1, ``[s1, s1 + s2)`` stage 2, the rest stage 3) and hands it to
:class:`StagePPO` before each update. Per stage:

1. **Pre-training.** The encoders (Phi_env, Phi_self) and their pre-training heads (Decoder_env, f_pred) learn
   only from L_env and L_self: with ``actor.detach_encoders`` set, the actor projects detached encoder outputs, so
   the PPO loss trains P_env, P_self, fusion, transformer and heads but sends no gradient into the encoders. L_env
   and L_self read the z_env / z_self of the same forward (which keep their gradient): the encoders run once per
   mini-batch.

   - L_env = MSE(Decoder_env(z_env), env_input) on the normalised env window (N, T, d_env).
   - L_self = MSE(f_pred(z_self(w_t)[:, -1]), sg(z'_self(w_{t+1})[:, -1])) + VICReg variance/covariance of
     z_self(w_t). w_t is the window ending at env step t; the predicted quantity is the target encoder's latent
     of the window ending at t + 1 at its LAST token (the only token whose bidirectional context contains frame
     t + 1, which w_t has not seen). The next window is ``storage.observations[i + 1]`` (the observation after
     the last step for i = S - 1); samples with ``dones[i]`` set are masked (their next window is a reset).
     z'_self is the online encoder (``target: stop_grad``) or an EMA copy (``target: ema``, updated once per
     update); targets are computed once per update for the whole rollout, before the first mini-batch.
   - ``data: on_policy`` adds both terms to every PPO mini-batch; ``data: offline`` keeps the last
     ``offline_rollouts`` rollouts of stage 1 and, after the last stage-1 update, trains the encoders and heads
     on them alone for ``offline_epochs`` epochs with their own Adam (the policy that collected them is the one
     PPO trained on the untrained encoders during stage 1). The buffer is not checkpointed: a run resumed inside
     stage 1 pre-trains on the rollouts collected after the resume.

2. **Fusion optimisation.** Encoders and their heads: ``requires_grad=False`` and removed from the optimizer;
   actor observation normalisers frozen. With ``policy_init: distill`` the stage opens with
   ``algo.teacher.iterations`` distillation updates from ``algo.teacher`` (:mod:`alas.algos.teacher`; the teacher
   is off in stage 1), then the losses below; ``ppo`` (the paper) has no such opening. Loss: L_task + lambda_q
   (C + lambda_d I(z_env, z_self)), C the normalised fusion consistency of
   :func:`~alas.algos.stage_losses.fusion_consistency_loss`. I(z_env, z_self) has no trainable input here (both z
   come from frozen encoders): it is logged but moves nothing.

3. **Joint optimisation.** Everything trainable again (the encoders re-enter the optimizer with fresh Adam
   moments); L_task + lambda_d I + lambda_1 R1 + lambda_2 R2 + lambda_3 R3, R1/R2 anchored at theta* = the
   encoder weights when stage 1 ended (the initial weights if s1 = 0), R3 per ``diversity`` mode.

Variants: A1 (``branches=self``) and A2 (``env``) have one encoder: only its L_env or L_self, R1 or R2; no MI, no
fusion terms. A3 (``fusion=concat``) has no f_cross / f_gate / f_moe: no consistency term and no R3. A term whose
inputs are absent, or whose weight is 0, is skipped (not computed, not logged).

Optimizer layout (so checkpoints load by index): group 0 = every actor/critic parameter outside the encoders and
their heads, in ``chain(actor, critic)`` order; group 1 = the encoders and heads, present except in stage 2.
Checkpoints gain a ``"stages"`` entry (stage, theta*, the normaliser-frozen flag, the EMA target);
:meth:`StagePPO.load` re-applies the stage BEFORE loading the optimizer, so a resume mid-stage continues with the
same frozen set, optimizer layout and reference weights.
"""

from __future__ import annotations

import copy
from itertools import chain
from typing import Any

import torch
import torch.nn as nn
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from alas.algos import stage_losses as L
from alas.algos.ppo import PPO
from alas.algos.runner import Runner
from alas.models.alas_policy import STREAMS, ALASActor
from alas.models.mutual_info import gaussian_mutual_information

STAGES = (1, 2, 3)
POLICY_INITS = ("ppo", "distill")
_AUX = "_stage1_aux"
"""Private observation key carrying the L_self targets through rsl_rl's mini-batch generator (popped again)."""


def stage_of(iteration: int, budgets: list[int]) -> int:
    """Stage (1, 2, 3) of the 0-based ``iteration`` for per-stage ``budgets`` [s1, s2, s3]; past the end: 3."""
    s1, s2 = budgets[0], budgets[0] + budgets[1]
    return 1 if iteration < s1 else 2 if iteration < s2 else 3


def stream_inputs(actor: ALASActor, obs: TensorDict) -> dict[str, torch.Tensor]:
    """The normalised encoder inputs ``env_input`` / ``self_input`` (N, T, ·) of ``obs``
    (:meth:`ALASActor.encoder_inputs`), without running the encoders, fusion or transformer."""
    return actor.encoder_inputs(obs[actor.self_group], obs[actor.env_group])


def pretrained_modules(actor: ALASActor) -> dict[str, nn.Module]:
    """Encoders and their pre-training heads present in ``actor`` (frozen in stage 2, trained by L_env/L_self)."""
    names = ("env_encoder", "env_decoder", "env_delta_decoder", "self_encoder", "self_predictor", "self_decoder")
    return {n: getattr(actor, n) for n in names if hasattr(actor, n)}


class StagePPO(PPO):
    """PPO whose loss terms, trainable set and normaliser updates follow the current stage (module docstring).

    Invariants: ``stage`` in (1, 2, 3) and never decreases; in stage 2 no parameter of :func:`pretrained_modules`
    requires grad or is in the optimizer and the actor normalisers do not update; ``reference`` holds theta* from
    the first transition out of stage 1 on.
    """

    def __init__(
        self,
        actor: ALASActor,
        critic: nn.Module,
        storage: RolloutStorage,
        stage_cfg: dict,
        obs_fields: dict[str, list[int]] | None = None,
        **kwargs: Any,
    ) -> None:
        """``stage_cfg``: ``cfg/stages/default.yaml`` as a dict; ``obs_fields``: the field sizes of the ``self`` and
        ``env`` observation frames in order (``alas.envs.observations``), needed by ``recon_weighting: field |
        error``; other arguments as :class:`~alas.algos.ppo.PPO`."""
        super().__init__(actor, critic, storage, **kwargs)
        if not isinstance(self.actor, ALASActor):
            raise ValueError(f"StagePPO needs an ALASActor, got {type(self.actor).__name__}.")
        if stage_cfg["diversity"] not in L.DIVERSITY_MODES:
            raise ValueError(f"stages.diversity must be one of {L.DIVERSITY_MODES}, got '{stage_cfg['diversity']}'.")
        budgets, frozen = stage_cfg["iterations"], stage_cfg["freeze_normalizers"]
        if len(budgets) != 3 or min(budgets) < 0 or not set(frozen) <= set(STAGES):
            raise ValueError(
                f"stages.iterations must be 3 budgets >= 0 and stages.freeze_normalizers a subset of "
                f"{STAGES}, got {budgets} / {frozen}."
            )
        stage_cfg.setdefault("policy_init", "ppo")  # configs saved before the key: the paper's path
        if stage_cfg["policy_init"] not in POLICY_INITS:
            raise ValueError(f"stages.policy_init must be one of {POLICY_INITS}, got '{stage_cfg['policy_init']}'.")
        if stage_cfg["policy_init"] == "distill":
            if self.teacher is None:
                raise ValueError(
                    "stages.policy_init=distill needs a teacher: algo.teacher.path or algo.teacher.skills.<skill>"
                )
            self.teacher.mode = "distill"
        pre = stage_cfg["pretrain"]
        if pre["data"] not in ("on_policy", "offline") or pre["target"] not in ("stop_grad", "ema"):
            raise ValueError(f"stages.pretrain.data / target: got '{pre['data']}' / '{pre['target']}'.")
        # keys absent from configs saved before they existed mean "off"
        pre.setdefault("self_recon", 0.0)
        pre.setdefault("env_delta", 0.0)
        pre.setdefault("learning_rate", None)
        pre.setdefault("recon_weighting", "feature")
        self._recon_fields = self._reconstruction_fields(pre["recon_weighting"], obs_fields)
        if pre["self_recon"] > 0 and hasattr(self.actor, "self_encoder") and not hasattr(self.actor, "self_decoder"):
            raise ValueError(
                "stages.pretrain.self_recon > 0 needs a self decoder: set model.self_decoder_hidden_dims "
                "(e.g. [128]) or stages.pretrain.self_recon=0."
            )
        if pre["env_delta"] > 0 and hasattr(self.actor, "env_encoder") and not hasattr(self.actor, "env_delta_decoder"):
            raise ValueError(
                "stages.pretrain.env_delta > 0 needs an env delta decoder: set "
                "model.env_delta_decoder_hidden_dims (e.g. [128]) or stages.pretrain.env_delta=0."
            )
        self.stage_cfg = stage_cfg
        self.stage = 1
        self.reference: dict[str, dict[str, torch.Tensor]] = {}
        self.ema_encoder: nn.Module | None = None
        if pre["target"] == "ema" and hasattr(self.actor, "self_encoder"):
            self.ema_encoder = copy.deepcopy(self.actor.self_encoder).requires_grad_(False)
        self.pretrain_due = False
        """Set by the runner for the last stage-1 iteration: run the offline encoder epochs after this update."""
        self._offline_buffer: list[tuple[TensorDict, torch.Tensor]] = []
        self._last_obs: TensorDict | None = None
        self._aux: TensorDict | None = None
        self._apply_stage(1)

    # ------------------------------------------------------------------ stage switching
    def set_stage(self, stage: int) -> None:
        """Enter ``stage``; leaving stage 1 stores theta* (the encoder weights now)."""
        if stage not in STAGES or stage < self.stage:
            raise ValueError(f"cannot go from stage {self.stage} to stage {stage} (stages only advance).")
        if stage == self.stage:
            return
        if not self.reference:
            self.reference = {
                k: {n: p.detach().clone() for n, p in enc.named_parameters()}
                for k, enc in self.actor.encoders().items()
            }
        self._apply_stage(stage)

    def _apply_stage(self, stage: int) -> None:
        """Trainable set, optimizer layout, normaliser freeze and encoder-output detach (stage 1) of ``stage``."""
        self.stage = stage
        self.actor.detach_encoders = stage == 1
        pre = [p for m in pretrained_modules(self.actor).values() for p in m.parameters()]
        for p in pre:
            p.requires_grad_(stage != 2)
            p.grad = None
        self.actor.freeze_normalizers(stage in self.stage_cfg["freeze_normalizers"])
        if self.teacher is not None and self.stage_cfg["policy_init"] == "distill":
            self.teacher.active = stage >= 2  # stage 2 opens with the distillation updates
        pre_ids = {id(p) for p in pre}
        rest = [p for p in chain(self.actor.parameters(), self.critic.parameters()) if id(p) not in pre_ids]
        groups = [(rest, self.learning_rate)] + ([(pre, self.encoder_learning_rate())] if stage != 2 else [])
        old = self.optimizer
        self.optimizer = type(old)([{"params": g, "lr": lr} for g, lr in groups], **old.defaults)
        for p in chain(*(g for g, _ in groups)):
            if p in old.state:
                self.optimizer.state[p] = old.state[p]

    # ------------------------------------------------------------------ stage 1: L_env, L_self
    def _target_encoder(self) -> nn.Module:
        return self.ema_encoder if self.ema_encoder is not None else self.actor.self_encoder

    def _self_targets(self, obs: TensorDict, last_obs: TensorDict, dones: torch.Tensor) -> TensorDict:
        """L_self targets of a rollout ``obs`` (S, N): latent (S, N, D) of the window after each step and validity.

        The window after step i is ``obs[i + 1]`` (``last_obs`` for i = S - 1); ``dones`` (S, N, 1) marks steps
        whose next window is a reset (invalid).
        """
        groups = list(self.actor.input_groups)
        nxt = torch.cat([obs[1:].select(*groups), last_obs.select(*groups).unsqueeze(0)], dim=0)
        with torch.no_grad():
            x = stream_inputs(self.actor, nxt.flatten(0, 1))["self_input"]
            z = self._target_encoder()(x)[:, -1].reshape(*obs.batch_size, -1)
        return TensorDict({"target": z, "valid": dones.squeeze(-1) == 0}, batch_size=obs.batch_size)

    def attach_self_targets(self) -> None:
        """Stage 1, on-policy, with L_self on: put the stored rollout's L_self targets into the storage (under a
        private key that :meth:`_minibatch_loss` pops), so that every mini-batch carries its samples' targets; a
        no-op otherwise."""
        if self.stage != 1 or self.stage_cfg["pretrain"]["data"] != "on_policy" or not self._needs_targets():
            return
        st = self.storage
        st.observations[_AUX] = self._self_targets(st.observations, self._last_obs, st.dones)

    def _reconstruction_fields(self, mode: str, obs_fields: dict[str, list[int]] | None) -> dict[str, torch.Tensor]:
        """Field-average maps (:func:`~alas.algos.stage_losses.field_average`) of each stream's reconstruction
        (``env_input`` / ``self_input``, in the routing of :data:`~alas.models.alas_policy.STREAMS`); empty for
        ``feature`` (plain MSE)."""
        if mode not in L.RECON_WEIGHTINGS:
            raise ValueError(f"stages.pretrain.recon_weighting must be one of {L.RECON_WEIGHTINGS}, got '{mode}'.")
        if mode == "feature":
            return {}
        if not obs_fields or not {"self", "env"} <= set(obs_fields):
            raise ValueError(
                f"stages.pretrain.recon_weighting={mode} needs the env's observation field sizes "
                "(obs_fields with 'self' and 'env'); this env gives none: use recon_weighting=feature."
            )
        a = self.actor
        dims = {
            "self": self.storage.observations[a.self_group].shape[-1],
            "env": self.storage.observations[a.env_group].shape[-1],
        }  # per-frame widths of the two groups
        bad = {g: (sum(obs_fields[g]), dims[g]) for g in dims if sum(obs_fields[g]) != dims[g]}
        if bad:
            sums = ", ".join(f"{g}: fields sum to {n}, frame has {d}" for g, (n, d) in bad.items())
            raise ValueError(
                f"stages.pretrain.recon_weighting={mode}: the env's obs_fields do not add up to its frames ({sums})"
            )
        return {
            k: L.field_average([n for g in gs for n in obs_fields[g]]).to(self.device)
            for k, gs in STREAMS[a.branches].items()
        }

    def _pretrain_terms(
        self, obs: TensorDict, aux: TensorDict | None, feats: dict[str, torch.Tensor] | None = None
    ) -> dict[str, torch.Tensor]:
        """Weighted L_env and L_self (prediction, variance, covariance) of a batch ``obs`` (B,) with targets ``aux``.

        ``feats``: the actor's features of a forward whose first B rows are ``obs`` (the PPO mini-batch, before any
        symmetry-augmented rows); their ``*_input`` and ``z_*`` are used instead of running the encoders again.
        """
        cfg = self.stage_cfg["pretrain"]
        b = obs.batch_size[0]
        if feats is not None:
            inputs = {k: feats[k][:b] for k in ("env_input", "self_input") if k in feats}
            latent = {k: feats[z][:b] for k, z in (("env_input", "z_env"), ("self_input", "z_self")) if k in inputs}
        else:
            inputs = stream_inputs(self.actor, obs)
            latent = {}
        z = lambda k, enc: latent[k] if k in latent else enc(inputs[k])  # noqa: E731
        terms: dict[str, torch.Tensor] = {}
        recon = lambda k, dec, lat, target: L.reconstruction_loss(  # noqa: E731  (target: a view of stream k)
            dec(lat), target, cfg["recon_weighting"], self._recon_fields.get(k)
        )
        if "env_input" in inputs and (cfg["env_recon"] > 0 or cfg["env_delta"] > 0):
            x, z_env = inputs["env_input"], z("env_input", self.actor.env_encoder)
            if cfg["env_recon"] > 0:
                terms["env_recon"] = cfg["env_recon"] * recon("env_input", self.actor.env_decoder, z_env, x)
            if cfg["env_delta"] > 0:  # token t decodes frame t minus frame t-1 (t >= 1): the scene's motion
                terms["env_delta"] = cfg["env_delta"] * recon(
                    "env_input", self.actor.env_delta_decoder, z_env[:, 1:], x[:, 1:] - x[:, :-1]
                )
        if "self_input" in inputs and (
            cfg["self_pred"] > 0 or cfg["variance"] > 0 or cfg["covariance"] > 0 or cfg["self_recon"] > 0
        ):
            z_self = z("self_input", self.actor.self_encoder)
            if cfg["self_recon"] > 0:
                terms["self_recon"] = cfg["self_recon"] * recon(
                    "self_input", self.actor.self_decoder, z_self, inputs["self_input"]
                )
            if cfg["self_pred"] > 0 and aux is not None:
                pred = self.actor.self_predictor(z_self[:, -1])
                terms["self_pred"] = cfg["self_pred"] * L.prediction_loss(pred, aux["target"], aux["valid"])
            if cfg["variance"] > 0:
                terms["self_variance"] = cfg["variance"] * L.variance_loss(z_self, cfg["variance_target"])
            if cfg["covariance"] > 0:
                terms["self_covariance"] = cfg["covariance"] * L.covariance_loss(z_self)
        return terms

    def _needs_targets(self) -> bool:
        return hasattr(self.actor, "self_encoder") and self.stage_cfg["pretrain"]["self_pred"] > 0

    def _update_ema(self) -> None:
        if self.ema_encoder is None:
            return
        decay = self.stage_cfg["pretrain"]["ema_decay"]
        with torch.no_grad():
            for e, p in zip(self.ema_encoder.parameters(), self.actor.self_encoder.parameters()):
                e.lerp_(p, 1.0 - decay)

    def _offline_pretrain(self) -> dict[str, float]:
        """Encoder-only epochs over the buffered stage-1 rollouts; returns the mean of each term.

        Distributed: each rank trains on its own buffer with gradients averaged over ranks, so the encoders stay
        identical (every rank runs the same number of steps: same buffer length, worlds and mini-batch count).
        """
        cfg = self.stage_cfg["pretrain"]
        params = [p for m in pretrained_modules(self.actor).values() for p in m.parameters()]
        optimizer = torch.optim.Adam(params, lr=cfg["offline_learning_rate"])
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(cfg["offline_epochs"]):
            for obs, last_obs, dones in self._offline_buffer:
                flat = obs.flatten(0, 1)
                aux = self._self_targets(obs, last_obs, dones).flatten(0, 1) if self._needs_targets() else None
                size = flat.batch_size[0] // cfg["offline_mini_batches"]
                perm = torch.randperm(size * cfg["offline_mini_batches"], device=self.device)
                for idx in perm.split(size):
                    terms = self._pretrain_terms(flat[idx], None if aux is None else aux[idx])
                    optimizer.zero_grad()
                    sum(terms.values()).backward()
                    self.reduce_gradients(params)
                    nn.utils.clip_grad_norm_(params, self.max_grad_norm)
                    optimizer.step()
                    steps += 1
                    for k, v in terms.items():
                        sums[f"offline_{k}"] = sums.get(f"offline_{k}", 0.0) + v.item()
            self._update_ema()
        self._offline_buffer.clear()
        return {k: v / max(steps, 1) for k, v in sums.items()}

    def encoder_learning_rate(self) -> float:
        """Adam step size of the pre-trained modules' parameter group: in stage 1 ``pretrain.learning_rate`` when
        set (their loss is L_env / L_self alone, which PPO's KL trust region says nothing about), else PPO's."""
        lr = self.stage_cfg["pretrain"]["learning_rate"]
        return self.learning_rate if self.stage != 1 or lr is None else float(lr)

    def apply_learning_rate(self) -> None:
        """PPO's step size for every group but the pre-trained modules' (group 1 when present), which gets
        :meth:`encoder_learning_rate`."""
        super().apply_learning_rate()
        if len(self.optimizer.param_groups) > 1:
            self.optimizer.param_groups[1]["lr"] = self.encoder_learning_rate()

    # ------------------------------------------------------------------ PPO hooks
    def compute_returns(self, obs: TensorDict) -> None:
        """rsl_rl's GAE; also keeps ``obs`` (the window after the rollout's last step) for the L_self targets."""
        self._last_obs = obs
        super().compute_returns(obs)

    def update(self) -> dict[str, float]:
        """PPO update of the current stage (stage 1 adds the L_self targets to the stored rollout first)."""
        st = self.storage
        offline = self.stage_cfg["pretrain"]["data"] == "offline"
        if self.stage == 1 and offline:
            groups = list(self.actor.input_groups)
            self._offline_buffer.append(
                (st.observations.select(*groups).clone(), self._last_obs.select(*groups).clone(), st.dones.clone())
            )
            del self._offline_buffer[: -self.stage_cfg["pretrain"]["offline_rollouts"]]
        else:
            self.attach_self_targets()
        try:
            stats = super().update()
        finally:
            if _AUX in st.observations.keys():
                del st.observations[_AUX]
        if self.stage == 1:
            if offline and self.pretrain_due:
                stats.update(self._offline_pretrain())
            if not offline:
                self._update_ema()
        return stats

    def _minibatch_loss(self, batch: RolloutStorage.Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Pops the private L_self targets off the batch before PPO (and symmetry augmentation) sees it."""
        self._aux = None
        if _AUX in batch.observations.keys():
            self._aux = batch.observations[_AUX]
            batch.observations = batch.observations.exclude(_AUX)
        return super()._minibatch_loss(batch)

    def extra_losses(self, batch: RolloutStorage.Batch, original_batch_size: int) -> dict[str, torch.Tensor]:
        """The weighted auxiliary terms of the current stage for the (un-augmented) mini-batch."""
        obs = batch.observations[:original_batch_size]
        if self.stage == 1:
            if self.stage_cfg["pretrain"]["data"] != "on_policy":
                return {}
            return self._pretrain_terms(obs, self._aux, self.batch_features)
        cfg = self.stage_cfg
        if self.batch_features is not None:  # the actor's pass on this mini-batch (inside _minibatch_loss)
            f = {k: v[:original_batch_size] for k, v in self.batch_features.items()}
        else:
            f = self.actor.encode(*self.actor.windows(obs))
        terms: dict[str, torch.Tensor] = {}
        mi_weight = cfg["mutual_info"] * (cfg["fusion_quality"] if self.stage == 2 else 1.0)
        if self.stage == 2 and cfg["fusion_quality"] > 0 and "f_cross" in f:
            terms["fusion_consistency"] = cfg["fusion_quality"] * L.fusion_consistency_loss(
                f["f_cross"], f["f_env"], f["f_self"]
            )
        if mi_weight > 0 and "z_env" in f and "z_self" in f:
            terms["mutual_info"] = mi_weight * gaussian_mutual_information(f["z_env"], f["z_self"], cfg["mi_shrinkage"])
        if self.stage == 3:
            terms.update(self.regularizers())
            if cfg["diversity"] != "off" and cfg["diversity_weight"] > 0 and "f_cross" in f:
                terms["diversity"] = cfg["diversity_weight"] * L.diversity_loss(
                    [f["f_cross"], f["f_gate"], f["f_moe"]], cfg["diversity"]
                )
        return terms

    def regularizers(self) -> dict[str, torch.Tensor]:
        """Weighted R1 (``preserve_env``) and R2 (``preserve_self``) against theta*, for the encoders present."""
        terms = {}
        for key, name in (("env", "preserve_env"), ("self", "preserve_self")):
            if key in self.reference and self.stage_cfg[name] > 0:
                enc = self.actor.encoders()[key]
                terms[name] = self.stage_cfg[name] * L.preservation_loss(enc, self.reference[key])
        return terms

    # ------------------------------------------------------------------ distributed
    def broadcast_parameters(self) -> None:
        """rsl_rl's broadcast of rank 0's models plus the stage state every rank must share: the EMA target
        (initialised from each rank's own random encoder) and theta* (already equal when the weights are)."""
        super().broadcast_parameters()
        tensors = [] if self.ema_encoder is None else list(self.ema_encoder.state_dict().values())
        tensors += [t for ref in self.reference.values() for t in ref.values()]
        for tensor in tensors:
            torch.distributed.broadcast(tensor, src=0)

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> dict:
        """rsl_rl's dict plus ``"stages"``: stage, theta* per encoder, normaliser-frozen flag, EMA target."""
        state = super().save()
        state["stages"] = {
            "stage": self.stage,
            "reference": self.reference,
            "normalizers_frozen": self.actor.normalizer.frozen,
            "ema_encoder": None if self.ema_encoder is None else self.ema_encoder.state_dict(),
        }
        return state

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        """Re-enter the saved stage (frozen set, optimizer layout, theta*) first, then rsl_rl's load."""
        saved = loaded_dict.get("stages")
        if saved is not None:
            self.reference = saved["reference"]
            if self.ema_encoder is not None and saved["ema_encoder"] is not None:
                self.ema_encoder.load_state_dict(saved["ema_encoder"])
            self._apply_stage(saved["stage"])
            self.actor.freeze_normalizers(saved["normalizers_frozen"])
        return super().load(loaded_dict, load_cfg, strict)


class StageRunner(Runner):
    """:class:`~alas.algos.runner.Runner` that sets the stage of each iteration and logs it.

    TensorBoard (per iteration ``it``): ``Train/stage`` and, for adaptive fusion, ``Fusion/alpha``, ``Fusion/beta``,
    ``Fusion/gamma`` as they are at the start of the update of ``it``; the stage's loss terms appear as
    ``Loss/<term>`` through the PPO loss dict.
    """

    alg: StagePPO

    def before_update(self, it: int) -> None:
        budgets = self.alg.stage_cfg["iterations"]
        self.alg.set_stage(stage_of(it, budgets))
        self.alg.pretrain_due = it == budgets[0] - 1
        writer = self.logger.writer
        if writer is None:
            return
        writer.add_scalar("Train/stage", self.alg.stage, it)
        fusion = getattr(self.alg.actor, "fusion", None)
        if fusion is not None and hasattr(fusion, "weights"):
            for name, w in zip(("alpha", "beta", "gamma"), fusion.weights.tolist()):
                writer.add_scalar(f"Fusion/{name}", w, it)
