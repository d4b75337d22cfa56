"""``python tests/fake_train.py [hydra overrides]``: ``alas.train`` on the fake env (tests/fake_env.py).

For launches in another process (``subprocess``, ``torchrun ... tests/fake_train.py``), where monkeypatching
``alas.envs.make_env`` from the test cannot reach. One torch thread per process.

With ``ALAS_TEST_ENV_DELAY_S=<s>`` building the env takes that long (a stand-in for the real env's set-up, for
signals that arrive before training). With ``ALAS_TEST_DUMP=<dir>`` every rank writes ``<dir>/rank_<RANK>.json``:
after each PPO update, digests of the state that must be identical on all ranks (weights and normaliser buffers,
optimizer layout and moments, learning rate, stage, theta*, EMA target) and of the rollout and its first observation
that must not be (each rank's own worlds).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import fake_env
import torch

import alas.envs
import alas.train
from alas.algos.runner import Runner


def digest(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 over the keys and bytes of ``tensors`` in key order."""
    h = hashlib.sha256()
    for key in sorted(tensors):
        h.update(key.encode())
        h.update(tensors[key].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def snapshot(runner: Runner) -> dict:
    """What a rank holds after an update (see the module docstring)."""
    alg = runner.alg
    weights = {f"actor.{k}": v for k, v in alg.actor.state_dict().items()}
    weights |= {f"critic.{k}": v for k, v in alg.critic.state_dict().items()}
    moments = {f"{i}.{k}": v for i, st in enumerate(alg.optimizer.state.values()) for k, v in st.items()}
    rollout = dict(alg.storage.observations.items())
    out = {
        "weights": digest(weights),
        "normalizer_counts": {k: int(v) for k, v in weights.items() if k.endswith(".count")},
        "optimizer_groups": [[list(p.shape) for p in g["params"]] for g in alg.optimizer.param_groups],
        "adam": digest(moments),
        "learning_rate": alg.learning_rate,
        "rollout": digest(rollout),
        "first_obs": digest({k: v[0] for k, v in rollout.items()}),
        "samples_per_update": runner.cfg["num_steps_per_env"] * runner.env.num_envs,
    }
    if hasattr(alg, "stage"):
        reference = {f"{e}.{n}": t for e, ref in alg.reference.items() for n, t in ref.items()}
        ema = {} if alg.ema_encoder is None else alg.ema_encoder.state_dict()
        out |= {
            "stage": alg.stage,
            "reference": digest(reference) if reference else None,
            "ema": digest(ema) if ema else None,
            "normalizers_frozen": alg.actor.normalizer.frozen,
        }
    return out


def recording_learn(learn):
    """``Runner.learn`` that appends a :func:`snapshot` after every update and writes them when it returns."""

    def wrapped(self: Runner, *args, **kwargs):
        records: list[dict] = []
        update = self.alg.update

        def recorded_update():
            stats = update()
            records.append(snapshot(self))
            return stats

        self.alg.update = recorded_update
        try:
            return learn(self, *args, **kwargs)
        finally:
            out = Path(os.environ["ALAS_TEST_DUMP"])
            out.mkdir(parents=True, exist_ok=True)
            (out / f"rank_{os.getenv('RANK', '0')}.json").write_text(json.dumps(records, indent=1))

    return wrapped


if __name__ == "__main__":
    torch.set_num_threads(1)
    alas.envs.make_env = fake_env.make_env
    if os.getenv("ALAS_TEST_ENV_DELAY_S"):

        def slow_make_env(*args, delay=float(os.environ["ALAS_TEST_ENV_DELAY_S"])):
            time.sleep(delay)
            return fake_env.make_env(*args)

        alas.envs.make_env = slow_make_env
    if os.getenv("ALAS_TEST_DUMP"):
        Runner.learn = recording_learn(Runner.learn)
    alas.train.main()
