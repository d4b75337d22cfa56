"""On-policy runner: rsl_rl 5.5.1's ``OnPolicyRunner`` with ALAS checkpoints, logging and a wall-clock stop.

``learn`` keeps rsl_rl's loop (rollout under ``torch.inference_mode`` with
``alg.act`` / ``env.step`` / ``alg.process_env_step``, then ``compute_returns``
and ``alg.update``). Differences, all deliberate:

- ``current_learning_iteration`` counts *completed* iterations, so a
  checkpoint saved after iteration ``k`` (0-based) resumes at ``k + 1`` and the
  TensorBoard curve continues at the next step (rsl_rl re-runs index ``k``);
- :meth:`before_update` is called every iteration between ``compute_returns``
  and ``update`` (stage logic of subclasses goes there);
- ``time_limit_s``: after the iteration during which the limit is reached the
  runner checkpoints and returns (``stop_reason == "time_limit"``); on several
  GPUs rank 0 decides and broadcasts, so all ranks stop together;
- ``train_budget_s``: the same on the logger's training clock (rollout + update
  seconds, summed over every resumed run: it is in the checkpoint), so a budget
  such as "30 minutes of training" holds across chunks (``"train_budget"``); a
  run resumed with the budget already spent does no iteration. Counted by the
  logging process (rank 0), so it needs a log dir;
- SIGTERM / SIGUSR1 (what Slurm and spot-instance schedulers send before they
  stop a job) while ``learn`` runs: the current iteration finishes, the runner
  checkpoints and returns (``stop_reason`` the signal's name, e.g.
  ``"SIGTERM"``), so the process can exit 0; with ``signal_received`` already
  set (a signal the caller caught earlier) no iteration starts; on several
  GPUs rank 0's signal decides for all, as for the time limit;
- checkpoints use :mod:`alas.algos.checkpoint` (atomic, compressed, with RNG
  and env state) and are validated against the current model on load; with
  ``resume_file`` set, every checkpoint also refreshes that slim resume file
  (:func:`~alas.algos.checkpoint.slim_state`), so it is never more than one
  ``save_interval`` behind the run;
- the motion prior: ``run_cfg["prior"]`` (``cfg/prior/*.yaml``) other than ``none`` becomes the algorithm's
  ``amp_cfg`` (:mod:`alas.algos.amp`; the algorithm must be :class:`alas.algos.ppo.PPO` or a subclass); the
  update's entries whose names hold a ``/`` (``Reward/style``, ``Reward/task``, ``AMP/expert_output``,
  ``AMP/policy_output``) are written to TensorBoard under those names, the others as ``Loss/<name>``.

Only the main process (rank 0 with a log dir) writes files.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from typing import Any, Iterator

import torch
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import check_nan

from alas.algos.amp import amp_config
from alas.algos.checkpoint import (
    CheckpointError,
    is_slim,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    slim_state,
    widen,
)
from alas.algos.export import export_inference as export_generic
from alas.algos.export import rsl_rl_constructor
from alas.algos.logger import RunLogger


def distributed_backend(device: str, local_rank: int) -> str:
    """``nccl`` for ``cuda:<local_rank>``, ``gloo`` for ``cpu``; any other device is an error (one GPU per rank)."""
    if device == "cpu":
        return "gloo"
    if device == f"cuda:{local_rank}":
        return "nccl"
    raise ValueError(
        f"Device '{device}' does not match expected device for local rank '{local_rank}' "
        f"(expected 'cuda:{local_rank}' or 'cpu')."
    )


STOP_SIGNALS = (signal.SIGTERM, signal.SIGUSR1)
"""Signals that end :meth:`Runner.learn` after the current iteration, with a checkpoint."""


@contextlib.contextmanager
def stop_signals(on_signal) -> Iterator[None]:
    """While inside, :data:`STOP_SIGNALS` call ``on_signal(signum)`` instead of ending the process; the previous
    handlers come back on exit. Outside the main thread (where Python cannot install handlers) this does nothing."""
    try:
        previous = {s: signal.signal(s, lambda signum, frame: on_signal(signum)) for s in STOP_SIGNALS}
    except ValueError:  # not the main thread
        previous = {}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _class_name(cfg: dict) -> dict:
    """``cfg`` with a class object in ``class_name`` replaced by its ``module:qualname`` string."""
    cls = cfg.get("class_name")
    if cls is None or isinstance(cls, str):
        return dict(cfg)
    return {**cfg, "class_name": f"{cls.__module__}:{cls.__qualname__}"}


class Runner(OnPolicyRunner):
    """ALAS PPO runner (see module docstring for the differences to rsl_rl)."""

    def __init__(
        self,
        env: VecEnv,
        train_cfg: dict,
        log_dir: str | None = None,
        device: str = "cpu",
        *,
        run_cfg: dict | None = None,
        log_interval: int = 1,
        resume_file: str | None = None,
    ) -> None:
        """``run_cfg`` is the resolved Hydra config, stored in every checkpoint (its ``prior`` node switches the
        motion prior on); ``resume_file``: a slim resume file that every checkpoint refreshes (None: none)."""
        amp_cfg = amp_config(run_cfg)
        if amp_cfg is not None:
            from rsl_rl.utils import resolve_callable

            from alas.algos.ppo import PPO

            if not issubclass(resolve_callable(train_cfg["algorithm"]["class_name"]), PPO):
                raise ValueError(
                    f"prior={run_cfg['prior']['name']} needs algo.class_name=alas.algos.ppo:PPO (or a "
                    f"subclass), got {train_cfg['algorithm']['class_name']}"
                )
            train_cfg = {**train_cfg, "algorithm": {**train_cfg["algorithm"], "amp_cfg": amp_cfg}}
        super().__init__(env, train_cfg, log_dir, device)
        self.logger = RunLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
            log_interval=log_interval,
        )
        self.log_dir = log_dir
        self.is_main = log_dir is not None and self.gpu_global_rank == 0
        self.run_cfg = run_cfg or {}
        self.resume_file = resume_file
        self.stop_reason: str | None = None
        self.signal_received: str | None = None
        """Name of the stop signal received (None: none); :meth:`learn` does no iteration once it is set."""
        self.last_checkpoint: str | None = None
        self.signature = self._signature()

    def _configure_multi_gpu(self) -> None:
        """rsl_rl's rank setup with the backend chosen by device (:func:`distributed_backend`) instead of NCCL only.

        Joins an existing process group instead of creating a second one.
        """
        self.gpu_world_size = int(os.getenv("WORLD_SIZE", "1"))
        self.is_distributed = self.gpu_world_size > 1
        if not self.is_distributed:
            self.gpu_local_rank = self.gpu_global_rank = 0
            self.cfg["multi_gpu"] = None
            return
        self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
        self.gpu_global_rank = int(os.getenv("RANK", "0"))
        self.cfg["multi_gpu"] = {
            "global_rank": self.gpu_global_rank,
            "local_rank": self.gpu_local_rank,
            "world_size": self.gpu_world_size,
        }
        for name, rank in (("Local", self.gpu_local_rank), ("Global", self.gpu_global_rank)):
            if rank >= self.gpu_world_size:
                raise ValueError(
                    f"{name} rank '{rank}' is greater than or equal to world size '{self.gpu_world_size}'."
                )
        backend = distributed_backend(self.device, self.gpu_local_rank)
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(
                backend=backend, rank=self.gpu_global_rank, world_size=self.gpu_world_size
            )
        if backend == "nccl":
            torch.cuda.set_device(self.gpu_local_rank)

    # ------------------------------------------------------------------ hooks for subclasses
    def before_update(self, it: int) -> None:
        """Called every iteration after ``compute_returns`` and before ``alg.update`` (no-op here)."""

    def extra_state(self) -> dict[str, Any]:
        """Subclass state to store in checkpoints (e.g. the current training stage)."""
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`extra_state`."""

    # ------------------------------------------------------------------ training loop
    def learn(
        self,
        num_learning_iterations: int,
        init_at_random_ep_len: bool = False,
        time_limit_s: float | None = None,
        start_time: float | None = None,
        train_budget_s: float | None = None,
    ) -> None:
        """Run ``num_learning_iterations`` more iterations, or fewer if ``time_limit_s`` (from ``start_time``) passes
        or the training clock reaches ``train_budget_s``."""
        start_time = time.time() if start_time is None else start_time
        if init_at_random_ep_len:
            self.env.episode_length_buf = torch.randint_like(
                self.env.episode_length_buf, high=int(self.env.max_episode_length)
            )
        obs = self.env.get_observations().to(self.device)
        self.alg.train_mode()
        if self.is_distributed:
            print(f"Synchronizing parameters for rank {self.gpu_global_rank}...")
            self.alg.broadcast_parameters()

        start_it = self.current_learning_iteration
        total_it = start_it + num_learning_iterations
        self.logger.purge_step = start_it if start_it > 0 else None
        self.logger.init_logging_writer()
        self.stop_reason = "iterations"
        with stop_signals(self._on_signal):
            self._loop(obs, start_it, total_it, time_limit_s, start_time, train_budget_s)
        self.logger.close()

    def _on_signal(self, signum: int) -> None:
        self.signal_received = signal.Signals(signum).name
        print(f"[alas] {self.signal_received}: checkpointing after this iteration", flush=True)

    def _loop(
        self,
        obs,
        start_it: int,
        total_it: int,
        time_limit_s: float | None,
        start_time: float,
        train_budget_s: float | None,
    ) -> None:
        """Iterations ``start_it .. total_it - 1`` of :meth:`learn`, the stops, and the checkpoints."""
        saved_at = None
        budget_spent = self._budget_spent(train_budget_s)
        if self._verdict(budget_spent or self.signal_received is not None):
            self.stop_reason, total_it = "train_budget" if budget_spent else self.signal_received or "signal", start_it
        for it in range(start_it, total_it):
            start = time.time()
            with torch.inference_mode():
                for _ in range(self.cfg["num_steps_per_env"]):
                    actions = self.alg.act(obs)
                    obs, rewards, dones, extras = self.env.step(actions.to(self.env.device))
                    if self.cfg.get("check_for_nan", True):
                        check_nan(obs, rewards, dones)
                    obs, rewards, dones = (obs.to(self.device), rewards.to(self.device), dones.to(self.device))
                    self.alg.process_env_step(obs, rewards, dones, extras)
                    intrinsic_rewards = self.alg.intrinsic_rewards if self.cfg["algorithm"].get("rnd_cfg") else None
                    self.logger.process_env_step(rewards, dones, extras, intrinsic_rewards)
                stop = time.time()
                collect_time = stop - start
                start = stop
                self.alg.compute_returns(obs)

            self.before_update(it)
            loss_dict = self.alg.update()
            learn_time = time.time() - start
            self.current_learning_iteration = it + 1

            tags = {k: loss_dict.pop(k) for k in [k for k in loss_dict if "/" in k]}
            self.logger.log(
                it=it,
                start_it=start_it,
                total_it=total_it,
                collect_time=collect_time,
                learn_time=learn_time,
                loss_dict=loss_dict,
                learning_rate=self.alg.learning_rate,
                action_std=self.alg.get_policy().output_std,
                rnd_weight=self.alg.rnd.weight if self.cfg["algorithm"].get("rnd_cfg") else None,
            )
            if self.logger.writer is not None:
                for tag, value in tags.items():
                    self.logger.writer.add_scalar(tag, value, it)
            time_up = time_limit_s is not None and time.time() - start_time >= time_limit_s
            budget_spent = self._budget_spent(train_budget_s)
            signalled = self.signal_received
            if self._verdict(time_up or budget_spent or signalled is not None):
                self.stop_reason = "train_budget" if budget_spent else signalled or "time_limit"  # rank 0's
                break
            if self.current_learning_iteration % self.cfg["save_interval"] == 0:
                self.save(self.checkpoint_path())
                saved_at = self.current_learning_iteration

        if saved_at != self.current_learning_iteration:
            self.save(self.checkpoint_path())

    def _budget_spent(self, train_budget_s: float | None) -> bool:
        return train_budget_s is not None and self.logger.tot_time >= train_budget_s

    def _verdict(self, stop: bool) -> bool:
        """Rank 0's stop decision, shared with every rank (no communication on one process)."""
        if not self.is_distributed:
            return stop
        flag = torch.tensor(float(stop), device=self.device)
        torch.distributed.broadcast(flag, src=0)
        return bool(flag.item())

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_path(self, iteration: int | None = None) -> str:
        """``<log_dir>/model_<iteration>.pt`` (completed iterations; default: now)."""
        it = self.current_learning_iteration if iteration is None else iteration
        return os.path.join(self.log_dir or ".", f"model_{it}.pt")

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write a resume checkpoint, and refresh :attr:`resume_file` from it (main process only; other ranks
        return)."""
        if not self.is_main:
            return
        env_state: dict[str, Any] = {"episode_length_buf": self.env.episode_length_buf.detach().clone()}
        if hasattr(self.env, "state_dict"):
            env_state["state"] = self.env.state_dict()
        nets = [("actor_state_dict", self.alg.get_policy()), ("critic_state_dict", self.alg._raw_critic)]  # as alg.save
        if getattr(self.alg, "amp", None) is not None:
            nets.append(("amp_state_dict", self.alg.amp))
        state = {
            **self.alg.save(),
            "iteration": self.current_learning_iteration,
            "rng": rng_state(),
            "env": env_state,
            "logger": self.logger.state_dict(),
            "signature": self.signature,
            "config": self.run_cfg,
            "extra": self.extra_state(),
            "infos": infos,
            "parameter_keys": {
                entry: [n for n, _ in net.named_parameters(remove_duplicate=False)] for entry, net in nets
            },
        }
        save_checkpoint(path, state)
        self.last_checkpoint = path
        if self.resume_file is not None:
            save_checkpoint(self.resume_file, slim_state(state))

    def load(
        self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None
    ) -> dict | None:
        """Resume from ``path``: weights, optimizer, normalisers, iteration, logger state; RNG and env on rank 0.
        A slim checkpoint (no optimizer state, fp16 weights) loads its weights as fp32, sets the saved learning rate
        and leaves Adam's moments empty (the discriminator's too).

        Raises:
            CheckpointError: naming ``path`` when it is corrupt or was written for another model / obs layout.
        """
        state = load_checkpoint(path, map_location=map_location or self.device)
        self._check_signature(path, state["signature"])
        slim = is_slim(state)
        if slim:  # rsl_rl's PPO.load loads everything when load_cfg is None: the same, less the optimizer
            state = widen(state)
            load_cfg = {
                **(load_cfg or {"actor": True, "critic": True, "iteration": True, "rnd": True, "amp": True}),
                "optimizer": False,
            }
            print(
                f"[alas] {path} is a slim checkpoint: Adam's moments restart at zero, "
                f"learning rate {state['learning_rate']:g}"
            )
        try:
            load_iteration = self.alg.load(state, load_cfg, strict)
        except (RuntimeError, KeyError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} does not fit the current model: {e}") from e
        if slim:  # PPO's rate; apply_learning_rate gives StagePPO's encoder group its own
            self.alg.learning_rate = state["learning_rate"]
            self.alg.apply_learning_rate()
        if not load_iteration:
            return state["infos"]
        self.current_learning_iteration = state["iteration"]
        self.logger.load_state_dict(state["logger"])
        self.load_extra_state(state["extra"])
        if self.gpu_global_rank != 0:  # rank r > 0 keeps seed + r: rank 0's RNG and worlds would duplicate its data
            return state["infos"]
        set_rng_state(state["rng"])
        env_state = state["env"]
        # the env gets its state at any world count (HSIEnv's, the curriculum and success EMA, has no per-world part)
        if "state" in env_state and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(env_state["state"])
        if env_state["episode_length_buf"].shape == self.env.episode_length_buf.shape:
            self.env.episode_length_buf.copy_(env_state["episode_length_buf"].to(self.env.episode_length_buf.device))
        else:
            print(
                f"[alas] {path}: saved for {env_state['episode_length_buf'].shape[0]} worlds, running "
                f"{self.env.num_envs}; the episode clocks start afresh"
            )
        return state["infos"]

    def _signature(self) -> dict[str, Any]:
        """What a checkpoint must match: per-env obs shapes, action count, model configs, obs groups."""
        obs = self.env.get_observations()
        return {
            "obs_shapes": {k: list(obs[k].shape[1:]) for k in obs.keys()},
            "num_actions": int(self.env.num_actions),
            "obs_groups": {k: list(v) for k, v in self.cfg["obs_groups"].items()},
            "actor": _class_name(self.cfg["actor"]),
            "critic": _class_name(self.cfg["critic"]),
        }

    def _check_signature(self, path: str, saved: dict[str, Any]) -> None:
        """Raise :class:`CheckpointError` listing every difference between ``saved`` and :attr:`signature`."""
        diffs = []
        for key, now in self.signature.items():
            was = saved.get(key)
            if isinstance(now, dict) and isinstance(was, dict):
                for k in sorted(set(now) | set(was), key=str):
                    if now.get(k) != was.get(k):
                        diffs.append(
                            f"{key}.{k}: checkpoint {was.get(k, '<absent>')!r}, now {now.get(k, '<absent>')!r}"
                        )
            elif now != was:
                diffs.append(f"{key}: checkpoint {was!r}, now {now!r}")
        if diffs:
            raise CheckpointError(
                f"checkpoint {path} was written for another model or observation layout:\n  " + "\n  ".join(diffs)
            )

    # ------------------------------------------------------------------ export
    def export_inference(self, path: str) -> None:
        """Write the deterministic actor for inference (fp16 weights, fp32 normalisers): :mod:`alas.algos.export`."""
        actor = self.alg.get_policy()
        obs = self.env.get_observations()
        export_generic(
            actor, path, rsl_rl_constructor(self.cfg["actor"], obs, self.cfg["obs_groups"], self.env.num_actions)
        )
