"""Train a policy with PPO: ``python -m alas.train task=follow model=mlp [key=value ...]``.

Configs live in ``cfg/`` (Hydra): ``config.yaml`` composes ``task/``, ``model/``,
``algo/``, ``stages/`` (the three-stage protocol of the ALAS models, see
:mod:`alas.algos.stages`), ``sim/`` and ``scene/``, each typed by a schema in
:mod:`alas.config`, so an unknown key or a wrong type stops the run before anything
starts, with Hydra's message.

A run directory holds ``config.yaml`` (resolved), ``git.json``,
``pip_freeze.txt``, ``device.txt``, TensorBoard events, ``model_<it>.pt``
checkpoints, ``policy_inference.pt`` and ``summary.json``.

Several processes: ``torchrun --nproc_per_node=K -m alas.train ...`` (one GPU per rank, ``cuda:LOCAL_RANK``;
``device=cpu`` runs K CPU ranks over gloo). Rank r seeds python, numpy, torch and its worlds with ``seed + r``;
only rank 0 writes the run directory; gradients, normaliser statistics and stop decisions are shared (see
:mod:`alas.algos.runner` for what is synchronised and how a resume works with another rank count).

Collaborators (imported lazily so tests can replace them):
    ``alas.envs.make_env(cfg, num_envs, device, seed) -> rsl_rl VecEnv``
    ``alas.models.build_model_cfg(name, model_cfg) -> {"actor": {...}, "critic": {...}[, "algorithm": {...}]}``
"""

from __future__ import annotations

import time

_PROCESS_START = time.time()  # time_limit_s counts from here when run from the command line

import importlib.metadata
import json
import os
import subprocess
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from alas.config import CFG_DIR, completed_config

REPO_DIR = Path(__file__).resolve().parents[1]


_RUNNER_KEYS = ("class_name", "num_steps_per_env", "init_at_random_ep_len", "check_for_nan", "symmetry")
MATMUL_PRECISIONS = ("highest", "high", "medium")


def compile_trunk(cfg: DictConfig, actor: torch.nn.Module) -> None:
    """``compile=<backend>``: replace ``actor.encode`` (an ALAS model's trunk: normalisers, encoders, fusion, shared
    transformer; the critic reads the same method) with its ``torch.compile`` of that backend. Weights, checkpoints
    and exports are untouched; the heads, distribution and losses stay eager. ``compile=null`` does nothing."""
    if cfg.compile is None:
        return
    if not hasattr(actor, "encode"):
        raise ValueError(f"compile={cfg.compile}: model={cfg.model.name} has no trunk to compile (ALAS models do); "
                         "use compile=null")
    from torch._dynamo import list_backends

    if str(cfg.compile) not in list_backends(exclude_tags=()):
        raise ValueError(f"compile={cfg.compile}: not a torch.compile backend; expected null or one of "
                         f"{' | '.join(list_backends())}")
    actor.encode = torch.compile(actor.encode, backend=str(cfg.compile))


def set_matmul_precision(cfg: DictConfig) -> None:
    """Apply the ``matmul_precision`` override to torch's float32 matmuls (process-wide)."""
    if cfg.matmul_precision not in MATMUL_PRECISIONS:
        raise ValueError(f"matmul_precision={cfg.matmul_precision!r}: expected one of {' | '.join(MATMUL_PRECISIONS)}")
    torch.set_float32_matmul_precision(cfg.matmul_precision)


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda:0`` if torch sees a GPU else ``cpu``; ``cuda`` -> ``cuda:0``.

    Under torchrun (WORLD_SIZE > 1) every rank owns one GPU: ``auto``, ``cuda`` and ``cuda:K`` become
    ``cuda:LOCAL_RANK`` (``auto`` without a GPU: ``cpu``); ``cpu`` stays ``cpu`` (gloo backend).
    """
    if device not in ("auto", "cpu", "cuda") and not (device.startswith("cuda:") and device[5:].isdigit()):
        raise ValueError(f"device={device!r}: expected auto, cpu, cuda or cuda:K")
    distributed = int(os.getenv("WORLD_SIZE", "1")) > 1
    gpu = f"cuda:{int(os.getenv('LOCAL_RANK', '0'))}" if distributed else "cuda:0"
    if device == "auto":
        device = gpu if torch.cuda.is_available() else "cpu"
    elif device == "cuda" or (distributed and device != "cpu"):
        device = gpu
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} requested but torch sees no CUDA device; use device=cpu or auto")
    return device


def uses_stages(cfg: DictConfig) -> bool:
    """Whether the run follows the three-stage protocol: ``stages.enabled`` and an ALAS model (not mlp / tokenhsi)."""
    import alas.models

    return bool(cfg.stages.enabled) and alas.models.MODELS[cfg.model.name].actor_class is alas.models.ALASActor


def total_iterations(cfg: DictConfig, device: str = "cuda") -> int:
    """The run's total PPO iteration count: ``task.iterations`` (staged runs: ``sum(stages.iterations)``) capped by
    ``max_iterations``; on a CPU device without ``max_iterations``, capped by ``sim.iterations_cpu``."""
    n = sum(int(i) for i in cfg.stages.iterations) if uses_stages(cfg) else int(cfg.task.iterations)
    cap = cfg.max_iterations
    if cap is None and device == "cpu":
        cap = cfg.sim.get("iterations_cpu")
    return n if cap is None else min(n, int(cap))


def build_train_cfg(cfg: DictConfig, env) -> dict:
    """rsl_rl runner config (``OnPolicyRunner`` ``train_cfg``) from the Hydra config."""
    import alas.models

    algo = OmegaConf.to_container(cfg.algo, resolve=True)
    algorithm = {"class_name": algo["class_name"], **{k: v for k, v in algo.items() if k not in _RUNNER_KEYS}}
    if cfg.symmetry:
        missing = [m for m in ("mirror_obs", "mirror_actions") if not callable(getattr(env, m, None))]
        if missing:
            raise ValueError(f"symmetry=true but the env {type(env).__name__} has no {', '.join(missing)}")
        algorithm["symmetry_cfg"] = {**algo["symmetry"],
                                     "data_augmentation_func": "alas.algos.symmetry:mirror_augmentation"}
    model = OmegaConf.to_container(cfg.model, resolve=True)
    name, obs_groups = model.pop("name"), model.pop("obs_groups")
    nets = alas.models.build_model_cfg(name, model)
    algorithm.update(nets.get("algorithm", {}))
    if uses_stages(cfg):
        algorithm["class_name"] = "alas.algos.stages:StagePPO"
        algorithm["stage_cfg"] = OmegaConf.to_container(cfg.stages, resolve=True)
        fields = getattr(env, "obs_fields", None)  # field sizes of the self / env frames (recon_weighting=field | error)
        if fields is not None:
            algorithm["obs_fields"] = fields
    return {
        "num_steps_per_env": algo["num_steps_per_env"],
        "check_for_nan": algo["check_for_nan"],
        "save_interval": cfg.save_interval,
        "obs_groups": obs_groups,
        "algorithm": algorithm,
        "actor": nets["actor"],
        "critic": nets["critic"],
        "logger": "tensorboard",
        "run_name": f"{cfg.task.name}_{name}",
    }


def make_runner(cfg: DictConfig, env, log_dir: str | None, device: str, **kwargs):
    """The runner of ``cfg`` on ``env``: :class:`StageRunner` for a staged ALAS model, :class:`Runner` otherwise
    (``kwargs`` go to the runner)."""
    from alas.algos.runner import Runner
    from alas.algos.stages import StageRunner

    runner_class = StageRunner if uses_stages(cfg) else Runner
    return runner_class(env, build_train_cfg(cfg, env), log_dir=log_dir, device=device, **kwargs)


def runner_from_checkpoint(path: str, num_envs: int, seed: int = 0, mixed_precision: bool = False):
    """A training checkpoint's run rebuilt on CPU for analysis tools: its config (the keys it predates from today's
    ``cfg/``, :func:`alas.config.completed_config`) with ``num_envs`` worlds of the training pool (seeded ``seed``),
    ``algo.use_mixed_precision`` set to ``mixed_precision``, and a runner holding its weights, optimiser and stage.
    Returns (cfg, env, runner)."""
    from alas.algos.checkpoint import load_checkpoint
    from alas.envs import make_env

    cfg = completed_config(load_checkpoint(path)["config"])
    cfg.device, cfg.num_envs = "cpu", num_envs
    cfg.algo.use_mixed_precision = mixed_precision
    torch.manual_seed(seed)
    env = make_env(cfg, num_envs, "cpu", seed)
    runner = make_runner(cfg, env, log_dir=None, device="cpu")
    runner.load(path)
    return cfg, env, runner


def default_run_dir(cfg: DictConfig) -> str:
    """``run_dir`` if set, else the resumed checkpoint's directory, else ``runs/<task>_<model>_<timestamp>``."""
    if cfg.run_dir is not None:
        return str(cfg.run_dir)
    if cfg.resume is not None:
        return str(Path(cfg.resume).resolve().parent)
    return os.path.join("runs", f"{cfg.task.name}_{cfg.model.name}_{time.strftime('%Y-%m-%d_%H-%M-%S')}")


def git_state() -> dict:
    """Commit and dirty flag of the repository holding this file (``None`` outside a git checkout)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(REPO_DIR), *args], capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()
    try:
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError) as e:
        return {"commit": None, "dirty": None, "error": str(e).strip()[:200]}


def device_name(device: str) -> str:
    return torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu"


def write_run_metadata(run_dir: Path, cfg: DictConfig, device: str) -> None:
    """config.yaml, git.json, pip_freeze.txt (installed distributions), device.txt."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    (run_dir / "git.json").write_text(json.dumps(git_state(), indent=2) + "\n")
    dists = sorted({f"{d.metadata['Name']}=={d.version}" for d in importlib.metadata.distributions()
                    if d.metadata["Name"]}, key=str.lower)
    (run_dir / "pip_freeze.txt").write_text("\n".join(dists) + "\n")
    (run_dir / "device.txt").write_text(device_name(device) + "\n")


def train(cfg: DictConfig, start_time: float | None = None) -> dict:
    """Build env and runner, optionally resume, train, export; return the summary (also in summary.json)."""
    import random

    import numpy as np

    from alas.envs import make_env

    start_time = time.time() if start_time is None else start_time
    set_matmul_precision(cfg)
    device = resolve_device(cfg.device)
    rank = int(os.getenv("RANK", "0"))
    num_envs = cfg.num_envs
    if num_envs is None:
        num_envs = cfg.sim.num_envs_gpu if device.startswith("cuda") else cfg.sim.num_envs_cpu
    seed = int(cfg.seed) + rank
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)

    run_dir = Path(default_run_dir(cfg))
    main_process = rank == 0
    if main_process:
        write_run_metadata(run_dir, cfg, device)

    env = make_env(cfg, int(num_envs), device, seed)
    runner = make_runner(cfg, env, log_dir=str(run_dir) if main_process else None, device=device,
                         run_cfg=OmegaConf.to_container(cfg, resolve=True), log_interval=int(cfg.log_interval))
    compile_trunk(cfg, runner.alg.actor)
    runner.add_git_repo_to_log(str(REPO_DIR))  # rsl_rl writes <run_dir>/git/<repo>.diff (commit, status, diff)
    if cfg.resume is not None:
        runner.load(str(cfg.resume))
        print(f"[alas] resumed {cfg.resume} at iteration {runner.current_learning_iteration}")
    remaining = max(0, total_iterations(cfg, device) - runner.current_learning_iteration)
    init_random = bool(cfg.algo.init_at_random_ep_len) and (cfg.resume is None or not main_process)  # fresh worlds
    runner.learn(remaining, init_at_random_ep_len=init_random, time_limit_s=cfg.time_limit_s, start_time=start_time,
                 train_budget_s=cfg.train_budget_s)

    summary = {
        "iteration": runner.current_learning_iteration,
        "total_iterations": total_iterations(cfg, device),
        "stop_reason": runner.stop_reason,
        "wall_s": round(time.time() - start_time, 1),
        "env_steps": runner.logger.tot_timesteps,
        "num_envs": int(num_envs),
        "device": device_name(device),
        "checkpoint": runner.last_checkpoint,
        "mean_reward": float(np.mean(runner.logger.rewbuffer)) if runner.logger.rewbuffer else None,
        "mean_episode_length": float(np.mean(runner.logger.lenbuffer)) if runner.logger.lenbuffer else None,
    }
    if main_process:
        runner.export_inference(str(run_dir / "policy_inference.pt"))
        summary["inference_export"] = str(run_dir / "policy_inference.pt")
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"[alas] {summary['stop_reason']}: {summary['iteration']}/{summary['total_iterations']} iterations, "
          f"run dir {run_dir}")
    if torch.distributed.is_initialized():  # created by the runner (torchrun); every rank gets here
        torch.distributed.destroy_process_group()
    return summary


@hydra.main(config_path=CFG_DIR, config_name="config", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    train(cfg, start_time=_PROCESS_START)


def main() -> None:
    """Console entry point (``alas-train``)."""
    _hydra_main()


if __name__ == "__main__":
    main()
