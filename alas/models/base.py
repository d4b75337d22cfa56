"""rsl_rl-5.5.1 model interface for policies that read (N, T, d) observation windows.

rsl_rl's ``MLPModel`` only accepts 1D groups; :class:`WindowPolicy` provides the same public interface (the one PPO
and the runner call: forward / reset / hidden state / output_* / log_prob / KL / update_normalization / as_jit /
as_onnx) for networks over windows, with per-group normalisation (:class:`GroupNormalizer`).
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
from rsl_rl.modules import MLP, HiddenState
from rsl_rl.modules.distribution import Distribution
from rsl_rl.utils import resolve_class, unpad_trajectories
from tensordict import TensorDict

from alas.models.attention import ATTENTION_IMPLS, multihead_attention
from alas.models.normalization import GroupNormalizer


class Stateless:
    """rsl_rl's recurrent-state interface for models without state across env steps (all no-ops)."""

    is_recurrent: bool = False

    def reset(self, dones: torch.Tensor | None = None, hidden_state: HiddenState = None) -> None:
        """No recurrent state across env steps (no-op)."""

    def get_hidden_state(self) -> HiddenState:
        """No recurrent state across env steps."""
        return None

    def detach_hidden_state(self, dones: torch.Tensor | None = None) -> None:
        """No recurrent state across env steps (no-op)."""


def fp32_head(head: nn.Module, h: torch.Tensor) -> torch.Tensor:
    """``head(h)`` in float32 even inside a bf16 autocast region (mixed-precision PPO): action means and values
    keep fp32 resolution (a bf16 value of ~100 is only good to +-0.5), while the trunk that computed ``h`` runs in
    bf16. The heads are small MLPs, so this costs next to nothing."""
    with torch.autocast(device_type=h.device.type, enabled=False):
        return head(h.float())


class WindowPolicy(Stateless, nn.Module):
    """Base of the windowed policies: groups -> ``latent(*windows)`` (N, latent_dim) -> MLP head -> distribution.

    Subclasses build their network after ``super().__init__`` and then call :meth:`_build_head`. ``latent`` takes the
    RAW windows of :attr:`input_groups` in order (each (N, T, d_g)) and normalises them itself, so the exported
    modules include the normalisers. Constructors take rsl_rl's ``(obs, obs_groups, obs_set, output_dim, **kwargs)``,
    so :mod:`alas.algos.export` rebuilds them like any rsl_rl model.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        input_groups: tuple[str, ...],
        obs_normalization: bool,
        distribution_cfg: dict | None,
    ) -> None:
        super().__init__()
        if sorted(obs_groups[obs_set]) != sorted(input_groups):
            raise ValueError(f"'{obs_set}' must read exactly the groups {input_groups}, got {obs_groups[obs_set]}.")
        self.input_groups = tuple(input_groups)
        self.obs_shapes = {g: tuple(obs[g].shape[1:]) for g in input_groups}
        for g, shape in self.obs_shapes.items():
            if len(shape) != 2:
                raise ValueError(f"Group '{g}' must be a (N, T, d) window, got shape {tuple(obs[g].shape)}.")
        if len({shape[0] for shape in self.obs_shapes.values()}) != 1:
            raise ValueError(f"All windows must share T, got {self.obs_shapes}.")
        self.window = self.obs_shapes[input_groups[0]][0]
        self.normalizer = GroupNormalizer({g: s[-1] for g, s in self.obs_shapes.items()}, enabled=obs_normalization)
        self.output_dim = output_dim
        if distribution_cfg is not None:
            dist_class, dist_cfg = resolve_class(distribution_cfg)
            self.distribution: Distribution | None = dist_class(output_dim, **dist_cfg)
        else:
            self.distribution = None

    def _build_head(self, latent_dim: int, hidden_dims: tuple[int, ...] | list[int], activation: str) -> None:
        """Create the output MLP (latent -> distribution input) with the distribution's weight init."""
        head_out = self.distribution.input_dim if self.distribution is not None else self.output_dim
        self.head = MLP(latent_dim, head_out, hidden_dims, activation)
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.head)

    def latent(self, *windows: torch.Tensor) -> torch.Tensor:
        """Raw windows of ``input_groups`` (each (N, T, d_g)) -> (N, latent_dim)."""
        raise NotImplementedError

    def windows(self, obs: TensorDict) -> tuple[torch.Tensor, ...]:
        """The input windows of ``obs`` in ``input_groups`` order."""
        return tuple(obs[g] for g in self.input_groups)

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: HiddenState = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        """Deterministic output (action mean) by default; a sample when ``stochastic_output`` (updates the dist)."""
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        out = fp32_head(self.head, self.latent(*self.windows(obs)))
        if self.distribution is None:
            return out
        if stochastic_output:
            self.distribution.update(out)
            return self.distribution.sample()
        return self.distribution.deterministic_output(out)

    def update_normalization(self, obs: TensorDict) -> None:
        """Update the per-group statistics (no-op when frozen or disabled)."""
        self.normalizer.update(obs)

    def freeze_normalizers(self, frozen: bool = True) -> None:
        """Freeze (or unfreeze) the observation statistics; the normalisers keep normalising."""
        self.normalizer.freeze(frozen)

    @property
    def output_mean(self) -> torch.Tensor:
        return self.distribution.mean

    @property
    def output_std(self) -> torch.Tensor:
        return self.distribution.std

    @property
    def output_entropy(self) -> torch.Tensor:
        return self.distribution.entropy

    @property
    def output_distribution_params(self) -> tuple[torch.Tensor, ...]:
        return self.distribution.params

    def get_output_log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        return self.distribution.log_prob(outputs)

    def get_kl_divergence(
        self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]
    ) -> torch.Tensor:
        return self.distribution.kl_divergence(old_params, new_params)

    def as_jit(self) -> torch.jit.ScriptModule:
        """A traced :class:`WindowPolicyExport` on CPU (the runner's ``torch.jit.script`` returns it unchanged)."""
        module = WindowPolicyExport(self).cpu().eval()
        with torch.no_grad():  # inference graph (attention may use its fused fast-path kernels)
            return torch.jit.trace(module, module.get_dummy_inputs())

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        """A :class:`WindowPolicyExport` (inputs: one window per group, output: the action mean)."""
        return WindowPolicyExport(self)


class WindowPolicyExport(nn.Module):
    """Deterministic, normaliser-including copy of a :class:`WindowPolicy`: ``forward(*windows) -> action mean``."""

    is_recurrent: bool = False

    def __init__(self, model: WindowPolicy) -> None:
        super().__init__()
        self.model = copy.deepcopy(model)
        self.deterministic_output = (
            model.distribution.as_deterministic_output_module() if model.distribution is not None else nn.Identity()
        )

    def forward(self, *windows: torch.Tensor) -> torch.Tensor:
        """Windows (each (N, T, d_g)) in ``input_groups`` order -> (N, output_dim)."""
        return self.deterministic_output(fp32_head(self.model.head, self.model.latent(*windows)))

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        """Zero windows with batch 1 for tracing."""
        p = next(self.parameters())
        return tuple(torch.zeros(1, *self.model.obs_shapes[g], device=p.device) for g in self.model.input_groups)

    @property
    def input_names(self) -> list[str]:
        return list(self.model.input_groups)

    @property
    def output_names(self) -> list[str]:
        return ["actions"]


class ReadoutTransformer(nn.Module):
    """Pre-LayerNorm transformer encoder over (N, L, d_model) tokens, read out at one token -> (N, d_model).

    The result is ``nn.TransformerEncoder(layers, norm)(tokens)[:, index]`` (tested), with the same submodules and
    parameter names (``layers.K.*``, ``norm.*``). Only the read-out token leaves the last layer, so that layer
    computes its query, attention output and feed-forward for that token alone (keys and values still come from
    every token).
    ``attention``: :data:`alas.models.attention.ATTENTION_IMPLS` (the same function either way).
    """

    def __init__(
        self, d_model: int, num_layers: int, num_heads: int, ff_dim: int, dropout: float, attention: str = "sdpa"
    ) -> None:
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"transformer_layers must be >= 1, got {num_layers}.")
        if attention not in ATTENTION_IMPLS:
            raise ValueError(f"attention must be one of {ATTENTION_IMPLS}, got '{attention}'.")
        self.attention = attention
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(
                d_model, num_heads, ff_dim, dropout, activation="gelu", batch_first=True, norm_first=True
            )
            for _ in range(num_layers)
        )
        self.norm = nn.LayerNorm(d_model)

    def _block(self, layer: nn.TransformerEncoderLayer, x: torch.Tensor, only: int | None) -> torch.Tensor:
        """One pre-LN layer on (N, L, d) tokens -> (N, L, d), or (N, 1, d) for token ``only`` alone."""
        y = layer.norm1(x)
        if only is not None:
            x = x.narrow(1, only, 1)
        attn = multihead_attention(layer.self_attn, y if only is None else y.narrow(1, only, 1), y, self.attention)
        x = x + layer.dropout1(attn)
        return x + layer.dropout2(layer.linear2(layer.dropout(layer.activation(layer.linear1(layer.norm2(x))))))

    def forward(self, tokens: torch.Tensor, index: int = 0) -> torch.Tensor:
        """(N, L, d_model) -> the read-out of token ``index`` (negative: from the end) (N, d_model)."""
        x, last = tokens, len(self.layers) - 1
        for k, layer in enumerate(self.layers):
            x = self._block(layer, x, only=index % tokens.shape[1] if k == last else None)
        return self.norm(x[:, 0])
