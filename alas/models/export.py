"""TorchScript and ONNX export of the windowed policies (ALAS, TokenHSI).

Both include the observation normalisers, take the raw windows (one per input group, in ``actor.input_groups``
order, each (N, T, d_g)) and return the action mean (N, num_actions). The compact inference checkpoint of every
model, these included, is :mod:`alas.algos.export`.
"""

from __future__ import annotations

import os

import torch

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
