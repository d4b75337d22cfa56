"""Random-action rollout of the humanoid in the batched simulator, printing throughput.

    python -m alas.rollout [--num-envs N] [--steps S] [--device auto|cpu|cuda]

Defaults shrink to 8 worlds on a CPU-only machine and 4,096 on a GPU. Actions
are smooth noise around the standing pose; fallen worlds are reset.
"""

from __future__ import annotations

import argparse
import time

import torch

from alas.envs import humanoid_cfg
from alas.envs.humanoid import ActionMap, HumanoidCfg, add_floor_and_options, build_humanoid_spec
from alas.envs.sim import BatchedSim, SimCfg, yaml_defaults
from alas.runinfo import resolve_device


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=None, help="worlds (default: 8 on CPU, 4096 on GPU)")
    p.add_argument("--steps", type=int, default=None, help="control steps (default: 60 on CPU, 600 on GPU)")
    p.add_argument("--device", default="auto")
    p.add_argument("--action-scale", type=float, default=0.3, help="rad per unit action")
    a = p.parse_args(argv)
    device = resolve_device(a.device)
    gpu = device.startswith("cuda")
    n = a.num_envs or (4096 if gpu else 8)
    steps = a.steps or (600 if gpu else 60)
    mjm = add_floor_and_options(build_humanoid_spec(humanoid_cfg(yaml_defaults()))).compile()
    t0 = time.perf_counter()
    sim = BatchedSim(mjm, SimCfg(num_envs=n, device=device))
    print(
        f"alas rollout: {n} worlds on {device}, model nq={mjm.nq} nv={mjm.nv} nu={mjm.nu}; "
        f"set-up + kernel load {time.perf_counter() - t0:.1f} s"
    )
    amap = ActionMap(mjm, HumanoidCfg(), scale=a.action_scale)
    stand = torch.as_tensor(mjm.key_qpos[0], dtype=torch.float32, device=sim.device).repeat(n, 1)
    everyone = torch.ones(n, dtype=torch.bool, device=sim.device)
    sim.reset_worlds(everyone, stand)
    action = torch.zeros(n, mjm.nu, device=sim.device)
    falls = torch.zeros((), dtype=torch.long, device=sim.device)
    sim.step()  # first call compiles / captures
    if gpu:
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        action.mul_(0.9).add_(0.3 * torch.randn_like(action))
        sim.ctrl.copy_(amap(action))
        sim.step()
        fallen = sim.qpos[:, 2] < 0.5  # pelvis below 0.5 m: restart standing
        falls += fallen.sum()
        sim.reset_worlds(fallen, stand)
    if gpu:
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    print(
        f"{steps} control steps x {n} worlds in {dt:.2f} s: {steps * n / dt:,.0f} control steps/s, "
        f"{steps * n * sim.cfg.decimation / dt:,.0f} physics steps/s"
    )
    print(
        f"falls reset: {int(falls)}, unstable worlds reset: {int(sim.unstable_count.sum())}, "
        f"contacts: {sim.overflow_report()}"
    )


if __name__ == "__main__":
    main()
