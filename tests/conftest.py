"""Shared fixtures: compiled models are cached per session (kernel compiles are slow on CPU)."""

import os

import pytest

os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp"))


@pytest.fixture(scope="session")
def humanoid_model():
    from alas.envs.humanoid import add_floor_and_options, build_humanoid_spec

    return add_floor_and_options(build_humanoid_spec()).compile()
