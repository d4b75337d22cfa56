"""Export of the windowed policies (ALAS, TokenHSI): TorchScript, ONNX and a compact inference checkpoint.

All exports include the observation normalisers, take the raw windows (one per input group, in
``actor.input_groups`` order, each (N, T, d_g)) and return the action mean (N, num_actions).
"""

from __future__ import annotations

import importlib
import os

import torch
from tensordict import TensorDict

from alas.models.base import WindowPolicy


def export_torchscript(actor: WindowPolicy, path: str) -> torch.jit.ScriptModule:
    """Trace the deterministic actor (on CPU) and save it to ``path``; returns the traced module."""
    traced = actor.as_jit()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    traced.save(path)
    return traced


def export_onnx(actor: WindowPolicy, path: str, opset_version: int = 18) -> None:
    """Export the deterministic actor to ONNX (CPU, dynamic batch axis). Needs the ``onnx`` package."""
    module = actor.as_onnx().cpu().eval()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    dynamic_axes = {name: {0: "batch"} for name in module.input_names + module.output_names}
    # Autograd stays on: under no_grad, eval-mode attention takes fused fast-path ops that ONNX cannot express.
    torch.onnx.export(
        module,
        module.get_dummy_inputs(),
        path,
        export_params=True,
        opset_version=opset_version,
        input_names=module.input_names,
        output_names=module.output_names,
        dynamic_axes=dynamic_axes,
        dynamo=False,
    )


def export_inference(actor: WindowPolicy, path: str) -> None:
    """Save what inference needs: class, constructor kwargs, obs shapes, fp16 weights, fp32 normaliser stats.

    Normaliser buffers stay fp32 (their means can be large, e.g. positions); everything else floating is fp16.
    """
    state = {
        k: v.detach().cpu() if k.startswith("normalizer.") or not v.is_floating_point() else v.detach().cpu().half()
        for k, v in actor.state_dict().items()
    }
    payload = {
        "class_name": f"{type(actor).__module__}:{type(actor).__qualname__}",
        "init_kwargs": actor.init_kwargs,
        "obs_shapes": actor.obs_shapes,
        "state_dict": state,
    }
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    torch.save(payload, path)


def load_inference(path: str, device: str = "cpu") -> WindowPolicy:
    """Rebuild an actor saved by :func:`export_inference` (fp32, eval mode, on ``device``)."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    module_name, class_name = payload["class_name"].split(":")
    actor_class = getattr(importlib.import_module(module_name), class_name)
    obs = TensorDict({g: torch.zeros(1, *shape) for g, shape in payload["obs_shapes"].items()}, batch_size=[1])
    actor = actor_class(obs, **payload["init_kwargs"])
    actor.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()})
    return actor.to(device).eval()
