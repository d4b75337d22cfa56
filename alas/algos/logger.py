"""rsl_rl's Logger with resumable step counters and a console print interval.

TensorBoard scalars are written every iteration at global step ``it`` (the
0-based iteration index); rsl_rl's tags are kept: ``Loss/<term>``,
``Loss/learning_rate``, ``Policy/mean_std``, ``Perf/total_fps``,
``Perf/collection_time``, ``Perf/learning_time``, ``Train/mean_reward``,
``Train/mean_episode_length`` and every ``extras["log"]`` key verbatim
(``/reward/<term>``, ``/success/<skill>``, ``/episode_length``). Added here:
``Perf/collection_fps`` (env steps per second of rollout alone) and
``Perf/total_env_steps``.

Episode returns and lengths are kept on the device: finished episodes are
scattered into a ring of the last 100 (rsl_rl's window) without host syncs;
rsl_rl's own ``process_env_step`` calls ``nonzero()`` and ``.cpu()`` every step,
which stalls the CPU on the GPU each control step. The ring is read once per
iteration, when logging.

On resume the writer is opened with ``purge_step`` = the first iteration to
run, so events a crashed run wrote after its last checkpoint are dropped and
the curve continues without duplicates.
"""

from __future__ import annotations

import contextlib
import io
from collections import deque

import torch
from rsl_rl.utils.logger import Logger
from torch.utils.tensorboard import SummaryWriter


class RunLogger(Logger):
    """TensorBoard-only :class:`rsl_rl.utils.logger.Logger` for ALAS runs."""

    def __init__(self, *args, log_interval: int = 1, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.log_interval = log_interval
        self.purge_step: int | None = None
        self._window = 100  # finished episodes averaged (rsl_rl's deque length)
        # ring of finished-episode returns / lengths; slot `_window` is a sink for worlds that did not finish
        self._ring = torch.zeros(2, self._window + 1, device=self.device)
        self._ptr = torch.zeros((), dtype=torch.long, device=self.device)
        self._filled = torch.zeros((), dtype=torch.long, device=self.device)

    def process_env_step(
        self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict, intrinsic_rewards: torch.Tensor | None = None
    ) -> None:
        """rsl_rl's bookkeeping without host syncs (intrinsic rewards, unused by ALAS, take rsl_rl's path)."""
        if self.writer is None or intrinsic_rewards is not None:
            return super().process_env_step(rewards, dones, extras, intrinsic_rewards)
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = dones > 0  # (N,)
        w = self._window
        pos = torch.where(done, (self._ptr + torch.cumsum(done, 0) - 1) % w, w)  # (N,) ring slot or the sink
        self._ring[0].scatter_(0, pos, self.cur_reward_sum.float())
        self._ring[1].scatter_(0, pos, self.cur_episode_length.float())
        n = done.sum()
        self._ptr = (self._ptr + n) % w
        self._filled = (self._filled + n).clamp(max=w)
        self.cur_reward_sum.masked_fill_(done, 0)
        self.cur_episode_length.masked_fill_(done, 0)

    def init_logging_writer(self) -> None:
        """Open the TensorBoard writer (rank 0 with a log dir only) and store the git diff like rsl_rl."""
        if self.log_dir is not None and not self.disable_logs:
            self.writer = SummaryWriter(log_dir=self.log_dir, flush_secs=10, purge_step=self.purge_step)
        else:
            self.writer = None
        self._store_code_state()

    def log(self, it: int, collect_time: float, **kwargs) -> None:
        """rsl_rl's log; the console table is printed only every ``log_interval`` iterations."""
        if self.writer is not None:  # one host read per iteration: the ring -> rsl_rl's windows
            k = int(self._filled)
            ring = self._ring[:, :k].cpu()
            self.rewbuffer = deque(ring[0].tolist(), maxlen=self._window)
            self.lenbuffer = deque(ring[1].tolist(), maxlen=self._window)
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
