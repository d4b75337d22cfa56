"""Shared fixtures: one torch thread (2-core CI machines), cached models, composed configs."""

import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp"))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """Tests share 2 cores with Warp's CPU kernels: one torch thread is faster and deterministic."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def compose_cfg(*overrides: str):
    """The training config of ``cfg/`` with small layout pools and ``overrides`` (Hydra compose API)."""
    import alas.config

    return alas.config.compose_config(["task.layout.pool_size=16", *overrides])


def layout_cfg(**fields):
    """The ``LayoutCfg`` of the composed ``cfg.task.layout`` with ``fields`` replaced."""
    from omegaconf import OmegaConf

    from alas.envs.layouts import LayoutCfg

    return LayoutCfg(**{**OmegaConf.to_container(compose_cfg().task.layout), **fields})


def load_tool(name: str):
    """The script ``tools/<name>.py`` imported as a module (tools are scripts, not a package)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def train_cfg(run_dir, *overrides: str):
    """The training config for short CPU runs (Follow, MLP, 16 worlds, no console tables) plus ``overrides``."""
    import alas.config

    return alas.config.compose_config(
        ["task=follow", "model=mlp", "device=cpu", "num_envs=16", f"run_dir={run_dir}", "log_interval=1000", *overrides]
    )


@pytest.fixture
def fake_make_env(monkeypatch):
    """``alas.envs.make_env`` builds the fake env of tests/fake_env.py (fast trainer tests)."""
    import fake_env

    import alas.envs

    monkeypatch.setattr(alas.envs, "make_env", fake_env.make_env, raising=False)


@pytest.fixture(scope="session")
def humanoid_model():
    from alas.envs.humanoid import add_floor_and_options, build_humanoid_spec

    return add_floor_and_options(build_humanoid_spec()).compile()
