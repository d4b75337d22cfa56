"""The ALAS actor (dual encoder -> projections -> adaptive fusion -> shared transformer -> Gaussian head) and its
shared-trunk critic (paper Sec. 3).

Token layout of the shared transformer: ``[CLS, f_fused_0, ..., f_fused_{T-1}]`` + a learned positional embedding
(T + 1, d_model). The read-out is the CLS output (N, d_model): it attends to every time step with learned weights
instead of privileging the current frame as a last-token read-out would (the current frame is still identifiable
through its positional embedding).

Shared critic mechanism: rsl_rl builds actor and critic separately and optimises
``chain(actor.parameters(), critic.parameters())``. :attr:`ALASActor.cnns` returns a :class:`TrunkRef`, a plain
(non-``nn.Module``) handle on the actor. With ``algorithm.share_cnn_encoders=True`` (set by
:func:`alas.models.build_model_cfg`), rsl_rl's ``PPO.construct_algorithm`` passes ``actor.cnns`` to the critic
constructor as ``cnns=``; :class:`ALASSharedCritic` keeps it without registering it, so the trunk parameters are
owned (saved, moved, optimised) by the actor only and appear once in the optimizer. The value loss still trains the
trunk through the critic's forward.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP, HiddenState
from rsl_rl.utils import unpad_trajectories
from tensordict import TensorDict

from alas.models.base import ReadoutTransformer, Stateless, WindowPolicy, fp32_head
from alas.models.encoders import EnvEncoder, SelfEncoder, SelfPredictor, TokenDecoder
from alas.models.fusion import AdaptiveFusion, ConcatFusion
from alas.models.normalization import GroupNormalizer

READOUTS = ("cls", "last")
"""Where the shared transformer is read out: a prepended CLS token, or the current (last) frame's token."""

STREAMS = {  # branches -> encoder input -> the observation streams concatenated into it, in order
    "dual": {"env_input": ("env",), "self_input": ("self",)},  # full ALAS
    "self": {"self_input": ("self", "env")},  # ablation A1: the env observation routed through the self stream
    "env": {"env_input": ("env", "self")},  # ablation A2: the reverse
}
BRANCHES = tuple(STREAMS)


class ALASActor(WindowPolicy):
    """ALAS policy over the ``self`` (N, T, d_self) and ``env`` (N, T, d_env) windows; T >= 2.

    Attributes (present depending on ``branches``): ``env_encoder`` (Phi_env), ``env_decoder``, ``self_encoder``
    (Phi_self), ``self_predictor`` (f_pred), ``self_decoder`` (only with ``self_decoder_hidden_dims``),
    ``env_delta_decoder`` (only with ``env_delta_decoder_hidden_dims``), ``env_proj``
    (P_env), ``self_proj`` (P_self), ``env_skip`` / ``self_skip`` (only with ``input_skip``), ``fusion``,
    ``cls_token`` (only with ``readout="cls"``); always ``pos_embedding``, ``transformer`` (phi), ``head``,
    ``distribution``, ``normalizer``.

    ``input_skip``: each stream's token also gets a linear embedding of its own normalised input frame,
    ``f_env = P_env(z_env) + W_env x_env`` and ``f_self = P_self(z_self) + W_self x_self`` (N, T, d_model). The
    streams stay separate up to the fusion; the skip lets the policy read the current state exactly where the
    encoders' latents compress it (see ``cfg/model/alas.yaml``).

    ``readout``: "cls" prepends a learned token and reads the transformer out there (T + 1 tokens); "last" reads
    it out at the current frame's token (T tokens).
    """

    training_only = ("env_decoder", "env_delta_decoder", "self_decoder", "self_predictor")
    """Submodules only the pre-training losses use: inference exports leave them out (``alas.algos.export``)."""

    detach_encoders: bool = False
    """Stage 1 (set by :class:`alas.algos.stages.StagePPO`): P_env / P_self read detached z_env / z_self, so the task
    losses send no gradient into the encoders; the returned ``z_env`` / ``z_self`` keep theirs (for L_env, L_self)."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        self_group: str = "self",
        env_group: str = "env",
        branches: str = "dual",
        fusion: str = "adaptive",
        d_model: int = 128,
        conv_channels: int = 32,
        conv_kernel_sizes: tuple[int, ...] | list[int] = (1, 3, 5),
        env_attn_heads: int = 4,
        decoder_hidden_dims: tuple[int, ...] | list[int] = (128,),
        env_delta_decoder_hidden_dims: tuple[int, ...] | list[int] | None = None,
        rnn_type: str = "gru",
        rnn_impl: str = "cudnn",
        rnn_hidden_size: int = 64,
        predictor_hidden_dims: tuple[int, ...] | list[int] = (128,),
        self_decoder_hidden_dims: tuple[int, ...] | list[int] | None = None,
        cross_heads: int = 4,
        gate_hidden_dims: tuple[int, ...] | list[int] = (192,),
        num_experts: int = 4,
        expert_hidden_dim: int = 128,
        transformer_layers: int = 2,
        transformer_heads: int = 4,
        transformer_ff_dim: int = 256,
        dropout: float = 0.0,
        head_hidden_dims: tuple[int, ...] | list[int] = (256, 128),
        activation: str = "elu",
        attention: str = "sdpa",
        readout: str = "cls",
        input_skip: bool = False,
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
    ) -> None:
        """Args: see ``cfg/model/alas.yaml`` for every width. ``fusion`` is "adaptive" or "concat" (A3) for
        ``branches="dual"`` and must be "none" for the single-stream ablations."""
        super().__init__(
            obs, obs_groups, obs_set, output_dim, (self_group, env_group), obs_normalization, distribution_cfg
        )
        if branches not in BRANCHES:
            raise ValueError(f"branches must be one of {BRANCHES}, got '{branches}'.")
        if (branches == "dual") != (fusion in ("adaptive", "concat")) or fusion not in ("adaptive", "concat", "none"):
            raise ValueError(f"fusion '{fusion}' does not fit branches '{branches}'.")
        if self.window < 2:
            raise ValueError(f"ALAS needs per-time tokens (T >= 2) for attention over time, got T={self.window}.")
        if readout not in READOUTS:
            raise ValueError(f"readout must be one of {READOUTS}, got '{readout}'.")
        self.readout = readout
        self.self_group, self.env_group, self.branches, self.d_model = self_group, env_group, branches, d_model
        d_self, d_env = self.obs_shapes[self_group][-1], self.obs_shapes[env_group][-1]

        if branches in ("dual", "env"):
            env_in = d_env + (d_self if branches == "env" else 0)
            self.env_encoder = EnvEncoder(
                env_in, conv_channels, conv_kernel_sizes, env_attn_heads, activation, attention
            )
            self.env_decoder = TokenDecoder(self.env_encoder.latent_dim, env_in, decoder_hidden_dims, activation)
            if env_delta_decoder_hidden_dims is not None:
                self.env_delta_decoder = TokenDecoder(
                    self.env_encoder.latent_dim, env_in, env_delta_decoder_hidden_dims, activation
                )
            self.env_proj = nn.Linear(self.env_encoder.latent_dim, d_model)
            if input_skip:
                self.env_skip = nn.Linear(env_in, d_model)
        if branches in ("dual", "self"):
            self_in = d_self + (d_env if branches == "self" else 0)
            self.self_encoder = SelfEncoder(self_in, rnn_hidden_size, rnn_type, rnn_impl=rnn_impl)
            self.self_predictor = SelfPredictor(self.self_encoder.latent_dim, predictor_hidden_dims, activation)
            if self_decoder_hidden_dims is not None:
                self.self_decoder = TokenDecoder(
                    self.self_encoder.latent_dim, self_in, self_decoder_hidden_dims, activation
                )
            self.self_proj = nn.Linear(self.self_encoder.latent_dim, d_model)
            if input_skip:
                self.self_skip = nn.Linear(self_in, d_model)
        if fusion == "adaptive":
            self.fusion = AdaptiveFusion(
                d_model, cross_heads, gate_hidden_dims, num_experts, expert_hidden_dim, activation, attention
            )
        elif fusion == "concat":
            self.fusion = ConcatFusion(d_model)

        if readout == "cls":
            self.cls_token = nn.Parameter(torch.zeros(1, 1, d_model))
        self.pos_embedding = nn.Parameter(0.02 * torch.randn(1, self.window + (readout == "cls"), d_model))
        self.transformer = ReadoutTransformer(
            d_model, transformer_layers, transformer_heads, transformer_ff_dim, dropout, attention
        )
        self._build_head(d_model, head_hidden_dims, activation)

    @property
    def cnns(self) -> TrunkRef:
        """Handle passed by rsl_rl to the critic when ``share_cnn_encoders`` is set (see module docstring)."""
        return TrunkRef(self)

    def encoders(self) -> dict[str, nn.Module]:
        """The pre-trained encoders present in this variant: {"env": Phi_env, "self": Phi_self} (subset)."""
        return {k: getattr(self, f"{k}_encoder") for k in ("env", "self") if hasattr(self, f"{k}_encoder")}

    def encoder_inputs(self, x_self: torch.Tensor, x_env: torch.Tensor) -> dict[str, torch.Tensor]:
        """Raw windows (N, T, d_self), (N, T, d_env) -> the normalised encoder inputs ``env_input`` / ``self_input``
        (N, T, ·) of this variant, each the concatenation of the streams ``STREAMS[branches]`` names, in order."""
        n = {"self": self.normalizer(self.self_group, x_self), "env": self.normalizer(self.env_group, x_env)}
        return {
            k: n[s[0]] if len(s) == 1 else torch.cat([n[g] for g in s], dim=-1)
            for k, s in STREAMS[self.branches].items()
        }

    def encode(self, x_self: torch.Tensor, x_env: torch.Tensor) -> dict[str, torch.Tensor]:
        """Raw windows (N, T, d_self), (N, T, d_env) -> intermediate features.

        Keys (present per variant): ``env_input`` / ``self_input`` (normalised encoder inputs, (N, T, ·); for A1/A2
        the concatenation routed into the single stream), ``z_env`` (N, T, C*K), ``z_self`` (N, T, 2h), ``f_env``,
        ``f_self``, ``f_fused`` (N, T, d_model), for adaptive fusion ``f_cross``, ``f_gate``, ``f_moe``
        (N, T, d_model) and ``router`` (N, T, num_experts); always ``h`` (N, d_model), the read-out.
        """
        out = self.encoder_inputs(x_self, x_env)
        if "env_input" in out:
            out["z_env"] = self.env_encoder(out["env_input"])
            out["f_env"] = self.env_proj(out["z_env"].detach() if self.detach_encoders else out["z_env"])
            if hasattr(self, "env_skip"):
                out["f_env"] = out["f_env"] + self.env_skip(out["env_input"])
        if "self_input" in out:
            out["z_self"] = self.self_encoder(out["self_input"])
            out["f_self"] = self.self_proj(out["z_self"].detach() if self.detach_encoders else out["z_self"])
            if hasattr(self, "self_skip"):
                out["f_self"] = out["f_self"] + self.self_skip(out["self_input"])
        if self.branches == "dual":
            out.update(self.fusion(out["f_env"], out["f_self"]))
        else:
            out["f_fused"] = out["f_env"] if self.branches == "env" else out["f_self"]
        fused = out["f_fused"]
        if self.readout == "cls":
            tokens = torch.cat([self.cls_token.expand(fused.shape[0], -1, -1), fused], dim=1) + self.pos_embedding
            out["h"] = self.transformer(tokens)
        else:
            out["h"] = self.transformer(fused + self.pos_embedding, index=-1)
        return out

    def latent(self, x_self: torch.Tensor, x_env: torch.Tensor) -> torch.Tensor:
        """(N, T, d_self), (N, T, d_env) -> read-out (N, d_model).

        Keeps :meth:`encode`'s features in ``last_features`` (replaced by every call): PPO hands them to the shared
        critic (:meth:`ALASSharedCritic.value_from_latent`) and the stage losses of the same batch, instead of
        running the trunk again for each (see ``alas.algos.ppo.PPO.take_actor_features``).
        """
        out = self.encode(x_self, x_env)
        self.last_features = out
        return out["h"]

    def features(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        """:meth:`encode` plus the pre-training heads: ``env_recon`` = Decoder_env(z_env) (N, T, d of env_input),
        target ``env_input``; ``self_pred`` = f_pred(z_self) (N, T, 2h), the predicted latent of the NEXT step;
        with a self decoder ``self_recon`` (N, T, d of self_input), target ``self_input``."""
        out = self.encode(obs[self.self_group], obs[self.env_group])
        if "z_env" in out:
            out["env_recon"] = self.env_decoder(out["z_env"])
        if "z_self" in out:
            out["self_pred"] = self.self_predictor(out["z_self"])
            if hasattr(self, "self_decoder"):
                out["self_recon"] = self.self_decoder(out["z_self"])
        return out


class TrunkRef:
    """Plain-object handle on an :class:`ALASActor`: holding it does not register the actor's parameters."""

    def __init__(self, actor: ALASActor) -> None:
        self.actor = actor


class ALASSharedCritic(Stateless, nn.Module):
    """Value head on the actor's shared transformer read-out: V = MLP([h; normalised extra critic groups]).

    Extra groups are the groups of the critic set the actor does not read (e.g. ``critic`` (N, d_critic)); they must
    be 1D. Gets the trunk through ``cnns`` (a :class:`TrunkRef`, see the module docstring); owns only the value head
    and the extra groups' normaliser.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        cnns: TrunkRef | None = None,
        hidden_dims: tuple[int, ...] | list[int] = (256, 128),
        activation: str = "elu",
        obs_normalization: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(cnns, TrunkRef):
            raise ValueError(
                "ALASSharedCritic needs the actor's trunk: set algorithm.share_cnn_encoders=True (build_model_cfg "
                "does) so that PPO.construct_algorithm passes cnns=actor.cnns."
            )
        self._trunk = cnns
        actor = cnns.actor
        missing = [g for g in actor.input_groups if g not in obs_groups[obs_set]]
        if missing:
            raise ValueError(f"The shared critic's set '{obs_set}' lacks the actor groups {missing}.")
        self.extra_groups = [g for g in obs_groups[obs_set] if g not in actor.input_groups]
        for g in self.extra_groups:
            if obs[g].dim() != 2:
                raise ValueError(f"Extra critic group '{g}' must be (N, d), got {tuple(obs[g].shape)}.")
        self.normalizer = GroupNormalizer({g: obs[g].shape[-1] for g in self.extra_groups}, obs_normalization)
        extra_dim = sum(obs[g].shape[-1] for g in self.extra_groups)
        self.value_head = MLP(actor.d_model + extra_dim, output_dim, hidden_dims, activation)

    @property
    def actor(self) -> ALASActor:
        """The actor whose trunk this critic reads (not a registered submodule)."""
        return self._trunk.actor

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: HiddenState = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        """-> value (N, output_dim)."""
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        return self.value_from_latent(self.actor.encode(*self.actor.windows(obs))["h"], obs)

    def value_from_latent(self, h: torch.Tensor, obs: TensorDict) -> torch.Tensor:
        """The value (N, output_dim) of ``obs`` given the actor's read-out ``h`` (N, d_model) of the same ``obs``."""
        return fp32_head(self.value_head, torch.cat([h] + [self.normalizer(g, obs[g]) for g in self.extra_groups], -1))

    def update_normalization(self, obs: TensorDict) -> None:
        """Update the extra groups' statistics only (the actor updates its own normalisers)."""
        self.normalizer.update(obs)

    def freeze_normalizers(self, frozen: bool = True) -> None:
        self.normalizer.freeze(frozen)
