"""Train a policy with PPO: ``python -m alas.train task=follow model=mlp [key=value ...]``.

Configs live in ``cfg/`` (Hydra): ``config.yaml`` composes ``task/``, ``model/``,
``algo/``, ``stages/`` (the three-stage protocol of the ALAS models, see
:mod:`alas.algos.stages`), ``sim/`` and ``scene/``, each typed by a schema in
:mod:`alas.config`, so an unknown key or a wrong type stops the run before anything
starts, with Hydra's message.

A run directory holds ``config.yaml`` (resolved), ``git.json``,
``pip_freeze.txt``, ``device.txt``, TensorBoard events, ``model_<it>.pt``
checkpoints, ``policy_inference.pt`` and ``summary.json``.

Continuing:

- ``resume=<file>`` continues from a checkpoint, full (``model_<it>.pt``) or slim
  (:func:`alas.algos.checkpoint.slim_state`: Adam's moments restart at zero), with
  this command's config (a different model is refused, with the file named).
- ``run=<name>`` is a named run that one command continues until it is done, for
  schedulers that stop and requeue jobs (Slurm, spot instances): it trains in
  ``runs/<name>`` (or ``run_dir``) from the further of ``<resume_dir>/<name>.pt``
  and that directory's newest ``model_<it>.pt`` (the full one on a tie; neither:
  a fresh start), and every checkpoint (each ``save_interval``, and the last one
  at a time limit, a budget, SIGTERM / SIGUSR1 or the end) refreshes the slim
  ``<resume_dir>/<name>.pt`` in place. The command's config must be the run's,
  :data:`CHUNK_KEYS` aside; a difference is an error naming each key.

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

import json
import os
import re
import signal
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from alas.algos.checkpoint import CheckpointError, load_checkpoint
from alas.algos.warm_start import warm_start
from alas.config import CFG_DIR
from alas.runinfo import REPO_DIR, device_name, resolve_device, write_run_metadata

_RUNNER_KEYS = ("class_name", "num_steps_per_env", "init_at_random_ep_len", "check_for_nan", "symmetry", "teacher")
MATMUL_PRECISIONS = ("highest", "high", "medium")


def compile_trunk(cfg: DictConfig, actor: torch.nn.Module) -> None:
    """``compile=<backend>``: replace ``actor.encode`` (an ALAS model's trunk: normalisers, encoders, fusion, shared
    transformer; the critic reads the same method) with its ``torch.compile`` of that backend. Weights, checkpoints
    and exports are untouched; the heads, distribution and losses stay eager. ``compile=null`` does nothing."""
    if cfg.compile is None:
        return
    if not hasattr(actor, "encode"):
        raise ValueError(
            f"compile={cfg.compile}: model={cfg.model.name} has no trunk to compile (ALAS models do); use compile=null"
        )
    from torch._dynamo import list_backends

    if str(cfg.compile) not in list_backends(exclude_tags=()):
        raise ValueError(
            f"compile={cfg.compile}: not a torch.compile backend; expected null or one of {' | '.join(list_backends())}"
        )
    actor.encode = torch.compile(actor.encode, backend=str(cfg.compile))


def set_matmul_precision(cfg: DictConfig) -> None:
    """Apply the ``matmul_precision`` override to torch's float32 matmuls (process-wide)."""
    if cfg.matmul_precision not in MATMUL_PRECISIONS:
        raise ValueError(f"matmul_precision={cfg.matmul_precision!r}: expected one of {' | '.join(MATMUL_PRECISIONS)}")
    torch.set_float32_matmul_precision(cfg.matmul_precision)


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
        algorithm["symmetry_cfg"] = {
            **algo["symmetry"],
            "data_augmentation_func": "alas.algos.symmetry:mirror_augmentation",
        }
    if algo["teacher"]["path"] is not None or any(algo["teacher"]["skills"].values()):
        from rsl_rl.utils import resolve_callable

        from alas.algos.ppo import PPO

        if not issubclass(resolve_callable(algo["class_name"]), PPO):
            raise ValueError(
                f"algo.teacher needs algo.class_name=alas.algos.ppo:PPO (or a subclass), got {algo['class_name']}"
            )
        algorithm["teacher_cfg"] = algo["teacher"]
    model = OmegaConf.to_container(cfg.model, resolve=True)
    name, obs_groups = model.pop("name"), model.pop("obs_groups")
    nets = alas.models.build_model_cfg(name, model)
    algorithm.update(nets.get("algorithm", {}))
    if uses_stages(cfg):
        algorithm["class_name"] = "alas.algos.stages:StagePPO"
        algorithm["stage_cfg"] = OmegaConf.to_container(cfg.stages, resolve=True)
        fields = getattr(env, "obs_fields", None)  # self / env frame field sizes (recon_weighting=field | error)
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


def default_run_dir(cfg: DictConfig) -> str:
    """``run_dir`` if set; else ``runs/<run>`` for a named run; else the resumed checkpoint's directory when it is a
    run directory (holds a ``config.yaml``); else ``runs/<task>_<model>_<timestamp>``."""
    if cfg.run_dir is not None:
        return str(cfg.run_dir)
    if cfg.run is not None:
        return os.path.join("runs", str(cfg.run))
    if cfg.resume is not None and (Path(cfg.resume).resolve().parent / "config.yaml").is_file():
        return str(Path(cfg.resume).resolve().parent)
    return os.path.join("runs", f"{cfg.task.name}_{cfg.model.name}_{time.strftime('%Y-%m-%d_%H-%M-%S')}")


CHUNK_KEYS = frozenset(
    {
        "run",
        "run_dir",
        "resume",
        "resume_dir",
        "device",
        "num_envs",
        "max_iterations",
        "time_limit_s",
        "train_budget_s",
        "save_interval",
        "log_interval",
        "matmul_precision",
        "compile",
        "task.iterations",
        "sim.num_envs_gpu",
        "sim.num_envs_cpu",
        "sim.iterations_cpu",
        "sim.use_cuda_graph",
        "sim.compile_env",
        "sim.env_kernels",
        "init_from",
    }
)
"""Config keys the chunks of one named run may set differently: where, how long and how fast a chunk trains, not
what the run learns, and ``init_from`` (read only when the run starts)."""

_RUN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def _flat(node: dict, prefix: str = "") -> dict:
    """Dotted key -> value of every non-dict value in a nested dict."""
    out = {}
    for k, v in node.items():
        out |= _flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v}
    return out


def config_differences(run: dict, now: dict) -> tuple[list[str], list[str]]:
    """A named run's saved config against this command's, :data:`CHUNK_KEYS` left out: the keys both have with
    different values (``"key: the run has A, this command B"``) and the keys only one has (code of another
    version: noted, not compared)."""
    a, b = _flat(run), _flat(now)
    idle = _idle_keys(now)
    diffs = [
        f"{k}: the run has {a[k]!r}, this command {b[k]!r}"
        for k in sorted(a.keys() & b.keys())
        if k not in CHUNK_KEYS and not k.startswith(idle) and a[k] != b[k]
    ]
    return diffs, sorted(k for k in (a.keys() ^ b.keys()) - CHUNK_KEYS if not k.startswith(idle))


def _idle_keys(cfg: dict) -> tuple[str, ...]:
    """Key prefixes of ``cfg`` that its run never reads: the settings of skills outside the task's plan (their
    rewards, time limits, Carry's start phases) and the stage protocol of a model without stages."""
    plan = set(cfg["task"]["plan"])
    idle = [
        f"task.{group}.{s}."
        for s in ("follow", "carry", "climb", "sit")
        if s not in plan
        for group in ("skills", "subtask_time_s")
    ]
    idle += [f"task.subtask_time_s.{s}" for s in ("follow", "carry", "climb", "sit") if s not in plan]
    if "carry" not in plan:
        idle.append("task.reset.carry_phases.")
    if not str(cfg["model"]["name"]).startswith("alas"):
        idle.append("stages.")
    return tuple(idle)


def newest_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    """``run_dir``'s ``model_<it>.pt`` with the largest ``<it>`` (None: none, or no such directory)."""
    found = [
        (int(m.group(1)), p)
        for p in Path(run_dir).glob("model_*.pt")
        if (m := re.fullmatch(r"model_(\d+)\.pt", p.name))
    ]
    return max(found)[1] if found else None


def resume_source(cfg: DictConfig, run_dir: Path) -> tuple[str | None, str | None]:
    """(checkpoint to continue from or None, slim resume file to refresh or None) of ``cfg``.

    ``resume=<file>``: that file, checked here (readable, same model) so a bad one fails before the env is built.
    ``run=<name>``: the further of ``<resume_dir>/<name>.pt`` and ``run_dir``'s newest checkpoint by iteration (the
    run directory's full checkpoint on a tie), its config checked against ``cfg``; and that resume file.

    Raises:
        ValueError: ``run`` is not a plain name, or comes with ``resume``.
        CheckpointError: naming the file that is unreadable, of another model or (``run``) of another config.
    """
    if cfg.run is None:
        if cfg.resume is None:
            return None, None
        state = load_checkpoint(cfg.resume)
        saved = state.get("config", {}).get("model", {}).get("name")
        if saved is not None and saved != cfg.model.name:
            raise CheckpointError(
                f"resume={cfg.resume}: a model={saved} checkpoint, but this command trains "
                f"model={cfg.model.name}; pass model={saved} (and the run's other overrides)"
            )
        return str(cfg.resume), None

    name = str(cfg.run)
    if not _RUN_NAME.fullmatch(name):
        raise ValueError(
            f"run={name!r}: expected a plain name (letters, digits, '.', '_', '-'; it names "
            f"{cfg.resume_dir}/<run>.pt and runs/<run>)"
        )
    if cfg.resume is not None:
        raise ValueError(
            f"run={name} and resume={cfg.resume}: a named run finds its own checkpoint; pass one of the two"
        )
    resume_file = Path(cfg.resume_dir) / f"{name}.pt"
    candidates = [p for p in (newest_checkpoint(run_dir), resume_file) if p is not None and p.is_file()]
    if not candidates:
        print(f"[alas] run {name}: no {resume_file} and no checkpoint in {run_dir}; starting it")
        return None, str(resume_file)
    states = {p: load_checkpoint(p) for p in candidates}
    path = max(candidates, key=lambda p: states[p]["iteration"])  # the first (run_dir's) on a tie
    others = ", ".join(f"{p} is at {states[p]['iteration']}" for p in candidates if p != path)
    print(
        f"[alas] run {name}: continuing {path} (iteration {states[path]['iteration']}"
        + (f"; {others})" if others else ")")
    )
    diffs, unmatched = config_differences(states[path]["config"], OmegaConf.to_container(cfg, resolve=True))
    if diffs:
        raise CheckpointError(
            f"run={name}: {path} was trained with another config than this command's:\n  "
            + "\n  ".join(diffs)
            + "\ngive the run's values (its config.yaml) or another run name"
        )
    if unmatched:
        print(f"[alas] run {name}: not compared (in one config only): {', '.join(unmatched)}")
    return str(path), str(resume_file)


PHYSICS_KEYS = ("timestep", "decimation", "pd_natural_freq", "joint_damping_frac")  # what a policy is bound to


def _physics(sim: dict) -> dict:
    """The :data:`PHYSICS_KEYS` of a ``cfg.sim`` mapping, null drive fields as the humanoid's own values."""
    from alas.envs import humanoid_cfg

    humanoid = humanoid_cfg(sim)  # its drive fields: the config's, or the humanoid's own where null
    return {
        "timestep": float(sim["timestep"]),
        "decimation": int(sim["decimation"]),  # as an override spells it
        "pd_natural_freq": humanoid.pd_natural_freq,
        "joint_damping_frac": humanoid.joint_damping_frac,
    }


def check_source_physics(cfg: DictConfig) -> None:
    """``init_from`` and the teachers (``algo.teacher.path``, ``algo.teacher.skills.*``) must have been trained at
    this run's physics: a policy does not transfer between rates (docs/design/physics_rate.md).

    Raises:
        ValueError: naming the override, the file and the keys that differ, with the overrides that match it.
    """
    from alas.eval.run import inspect_policy

    teacher = cfg.algo.teacher
    sources = [("init_from", cfg.init_from), ("algo.teacher.path", teacher.path)]
    sources += [(f"algo.teacher.skills.{k}", v) for k, v in (teacher.skills or {}).items()]
    run = _physics(OmegaConf.to_container(cfg.sim, resolve=True))
    for key, path in sources:
        if path is None or not os.path.isfile(path):
            continue  # a missing file fails where it is loaded, with its own message
        try:
            trained = _physics(inspect_policy(path).config["sim"])
        except CheckpointError:
            continue  # no training config to compare (an export without its config.yaml): loading decides
        if trained == run:
            continue
        differ = [k for k in PHYSICS_KEYS if trained[k] != run[k]]
        diffs = ", ".join(f"sim.{k}: {trained[k]!r} there, {run[k]!r} here" for k in differ)
        match = " ".join(f"sim.{k}={trained[k]!r}" for k in PHYSICS_KEYS)
        raise ValueError(
            f"{key}={path} was trained at other physics than this run ({diffs}); train at its physics "
            f"({match}) or start from a policy trained at this run's"
        )


def train(cfg: DictConfig, start_time: float | None = None) -> dict:
    """Build env and runner, optionally resume, train, export; return the summary (also in summary.json).

    A SIGTERM or SIGUSR1 at any point ends the run gracefully: during set-up the run stops before its first
    iteration, during training after the current one (:class:`alas.algos.runner.Runner`); either way the checkpoint,
    export and summary are written and the function returns (the process exits 0). Later signals are ignored.
    """
    from alas.algos.runner import stop_signals

    received: list[str] = []

    def on_signal(signum: int) -> None:
        received.append(signal.Signals(signum).name)
        print(f"[alas] {received[-1]}: no further iteration starts", flush=True)

    with stop_signals(on_signal):
        return _train(cfg, time.time() if start_time is None else start_time, received)


def _train(cfg: DictConfig, start_time: float, received: list[str]) -> dict:
    """:func:`train`'s body; ``received``: the stop signals that arrived outside the runner's training loop."""
    import random

    import numpy as np

    from alas.envs import make_env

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
    source, resume_file = resume_source(cfg, run_dir)
    check_source_physics(cfg)
    main_process = rank == 0
    if main_process:
        write_run_metadata(run_dir, cfg, device)

    env = make_env(cfg, int(num_envs), device, seed)
    runner = make_runner(
        cfg,
        env,
        log_dir=str(run_dir) if main_process else None,
        device=device,
        run_cfg=OmegaConf.to_container(cfg, resolve=True),
        log_interval=int(cfg.log_interval),
        resume_file=resume_file,
    )
    if source is None and cfg.init_from is not None:
        reset = warm_start(runner.alg.actor, cfg.init_from)
        runner.alg.start_from_floor()  # a trained actor: PPO's first update starts at the adaptive floor rate
        print(f"[alas] actor from {cfg.init_from} ({reset} normaliser features it never saw vary reset to 0 / 1)")
    compile_trunk(cfg, runner.alg.actor)
    runner.add_git_repo_to_log(str(REPO_DIR))  # rsl_rl writes <run_dir>/git/<repo>.diff (commit, status, diff)
    if source is not None:
        runner.load(source)
        print(f"[alas] resumed {source} at iteration {runner.current_learning_iteration}")
    start_iteration = runner.current_learning_iteration
    remaining = max(0, total_iterations(cfg, device) - start_iteration)
    init_random = bool(cfg.algo.init_at_random_ep_len) and (source is None or not main_process)  # fresh worlds
    runner.signal_received = received[0] if received else None  # one during set-up: no iteration
    runner.learn(
        remaining,
        init_at_random_ep_len=init_random,
        time_limit_s=cfg.time_limit_s,
        start_time=start_time,
        train_budget_s=cfg.train_budget_s,
    )

    summary = {
        "run": cfg.run,
        "resumed_from": source,
        "start_iteration": start_iteration,
        "iteration": runner.current_learning_iteration,
        "total_iterations": total_iterations(cfg, device),
        "stop_reason": runner.stop_reason,
        "wall_s": round(time.time() - start_time, 1),
        "env_steps": runner.logger.tot_timesteps,
        "num_envs": int(num_envs),
        "device": device_name(device),
        "checkpoint": runner.last_checkpoint,
        "resume_file": resume_file,
        "mean_reward": float(np.mean(runner.logger.rewbuffer)) if runner.logger.rewbuffer else None,
        "mean_episode_length": float(np.mean(runner.logger.lenbuffer)) if runner.logger.lenbuffer else None,
    }
    if main_process:
        runner.export_inference(str(run_dir / "policy_inference.pt"))
        summary["inference_export"] = str(run_dir / "policy_inference.pt")
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"[alas] {summary['stop_reason']}: {summary['iteration']}/{summary['total_iterations']} iterations, "
        f"run dir {run_dir}"
    )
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
