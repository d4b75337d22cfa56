"""rsl_rl's Logger with resumable step counters and a console print interval.

TensorBoard scalars are written every iteration at global step ``it`` (the
0-based iteration index); rsl_rl's tags are kept: ``Loss/<term>``,
``Loss/learning_rate``, ``Policy/mean_std``, ``Perf/total_fps``,
``Perf/collection_time``, ``Perf/learning_time``, ``Train/mean_reward``,
``Train/mean_episode_length`` and every ``extras["log"]`` key verbatim
(``/reward/<term>``, ``/success/<skill>``, ``/episode_length``). Added here:
``Perf/collection_fps`` (env steps per second of rollout alone) and
``Perf/total_env_steps``.

On resume the writer is opened with ``purge_step`` = the first iteration to
run, so events a crashed run wrote after its last checkpoint are dropped and
the curve continues without duplicates.
"""

from __future__ import annotations

import contextlib
import io

from torch.utils.tensorboard import SummaryWriter

from rsl_rl.utils.logger import Logger


class RunLogger(Logger):
    """TensorBoard-only :class:`rsl_rl.utils.logger.Logger` for ALAS runs."""

    def __init__(self, *args, log_interval: int = 1, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.log_interval = log_interval
        self.purge_step: int | None = None

    def init_logging_writer(self) -> None:
        """Open the TensorBoard writer (rank 0 with a log dir only) and store the git diff like rsl_rl."""
        if self.log_dir is not None and not self.disable_logs:
            self.writer = SummaryWriter(log_dir=self.log_dir, flush_secs=10, purge_step=self.purge_step)
        else:
            self.writer = None
        self._store_code_state()

    def log(self, it: int, collect_time: float, **kwargs) -> None:
        """rsl_rl's log; the console table is printed only every ``log_interval`` iterations."""
        quiet = it % self.log_interval != 0
        with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
            super().log(it=it, collect_time=collect_time, **kwargs)
        if self.writer is not None:
            steps = self.cfg["num_steps_per_env"] * self.num_envs * self.gpu_world_size
            self.writer.add_scalar("Perf/collection_fps", steps / max(collect_time, 1e-9), it)
            self.writer.add_scalar("Perf/total_env_steps", self.tot_timesteps, it)

    def state_dict(self) -> dict:
        """Counters that continue across a resume (the reward/length windows restart empty)."""
        return {"tot_timesteps": self.tot_timesteps, "tot_time": self.tot_time}

    def load_state_dict(self, state: dict) -> None:
        self.tot_timesteps = state["tot_timesteps"]
        self.tot_time = state["tot_time"]

    def close(self) -> None:
        """Flush and close the writer."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None
