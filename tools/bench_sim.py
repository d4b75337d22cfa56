"""Benchmark: raw ``mujoco_warp.step`` in a CUDA graph vs the ``alas`` simulator.

Both run the SMPL humanoid standing on a floor with identical physics options,
in the same process, at each world count. The ``alas`` loop writes ``ctrl``
through its torch view every control step (as an env does) and runs under
``torch.cuda.set_sync_debug_mode("error")`` to prove no host synchronisation.

    python tools/bench_sim.py --worlds 4096 8192 16384 --out bench_sim.json
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from alas.envs import humanoid_cfg
from alas.envs.humanoid import ActionMap, HumanoidCfg, add_floor_and_options, build_humanoid_spec
from alas.envs.sim import BatchedSim, SimCfg, apply_options, put_model, yaml_defaults


def _model(cfg: SimCfg) -> mujoco.MjModel:
    mjm = add_floor_and_options(build_humanoid_spec(humanoid_cfg(yaml_defaults()))).compile()
    apply_options(mjm, cfg)
    return mjm


def _stand_qpos(mjm: mujoco.MjModel) -> np.ndarray:
    return mjm.key_qpos[0].copy()


def bench_raw(cfg: SimCfg, n: int, steps: int) -> float:
    """Physics steps/s of mjw.step captured as one graph per physics step, on the Warp model that
    :class:`BatchedSim` builds (:func:`alas.envs.sim.put_model`). Contact wrenches stay off: at the default
    ``contact_forces=false`` that is BatchedSim's work too (with true it computes them in the last substep)."""
    mjm = _model(cfg)
    mjd = mujoco.MjData(mjm)
    mujoco.mj_resetDataKeyframe(mjm, mjd, 0)
    mjd.ctrl[:] = mjd.qpos[7:]
    mujoco.mj_forward(mjm, mjd)
    m = put_model(mjm, cfg)
    d = mjw.put_data(mjm, mjd, nworld=n, nconmax=cfg.nconmax, njmax=cfg.njmax)
    mjw.step(m, d)
    with wp.ScopedCapture() as cap:
        mjw.step(m, d)
    for _ in range(20):
        wp.capture_launch(cap.graph)
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps * cfg.decimation):
        wp.capture_launch(cap.graph)
    wp.synchronize()
    return n * steps * cfg.decimation / (time.perf_counter() - t0)


def bench_kinematics(cfg: SimCfg, n: int, steps: int) -> float:
    """Seconds per call of mjw.kinematics in a graph (the wrapper's extra per control step)."""
    mjm = _model(cfg)
    mjd = mujoco.MjData(mjm)
    mujoco.mj_resetDataKeyframe(mjm, mjd, 0)
    m = put_model(mjm, cfg)
    d = mjw.put_data(mjm, mjd, nworld=n, nconmax=cfg.nconmax, njmax=cfg.njmax)
    mjw.kinematics(m, d)
    with wp.ScopedCapture() as cap:
        mjw.kinematics(m, d)
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        wp.capture_launch(cap.graph)
    wp.synchronize()
    return (time.perf_counter() - t0) / steps


def bench_alas(cfg: SimCfg, n: int, steps: int, noise: float) -> tuple[float, bool]:
    """(physics steps/s, sync-free) of BatchedSim.step with a torch ctrl write per control step.

    ``noise`` = std of the random actions; 0 gives the raw benchmark's exact
    physics workload (every world holds the standing pose), so the ratio
    measures the wrapper alone.
    """
    mjm = _model(cfg)
    sim = BatchedSim(mjm, SimCfg(**{**cfg.__dict__, "num_envs": n}))
    amap = ActionMap(mjm, HumanoidCfg(), scale=0.3)
    q0 = torch.as_tensor(_stand_qpos(mjm), dtype=torch.float32, device=sim.device).expand(n, -1)
    sim.reset_worlds(torch.ones(n, dtype=torch.bool, device=sim.device), q0.contiguous())
    lo = torch.as_tensor(amap.lo, dtype=torch.float32, device=sim.device)
    hi = torch.as_tensor(amap.hi, dtype=torch.float32, device=sim.device)
    default = torch.as_tensor(amap.default, dtype=torch.float32, device=sim.device)
    action = torch.zeros(n, mjm.nu, device=sim.device)

    def control_step():
        action.normal_(0.0, 1.0).mul_(noise)
        sim.ctrl.copy_(torch.clamp(default + amap.scale * action, lo, hi))
        sim.step()

    for _ in range(10):
        control_step()
    torch.cuda.synchronize()
    sync_free = True
    torch.cuda.set_sync_debug_mode("error")
    try:
        t0 = time.perf_counter()
        for _ in range(steps):
            control_step()
        torch.cuda.set_sync_debug_mode(0)
        torch.cuda.synchronize()
        dt = time.perf_counter() - t0
    except RuntimeError as e:  # a synchronising op inside the loop
        torch.cuda.set_sync_debug_mode(0)
        print(f"sync detected: {e}")
        sync_free, dt = False, float("nan")
    unstable = int(sim.unstable_count.sum().item())
    ovf = sim.overflow_report()
    print(f"  n={n}: unstable resets {unstable}, overflow {ovf}")
    return n * steps * cfg.decimation / dt, sync_free


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worlds", type=int, nargs="+", default=[4096, 8192, 16384])
    p.add_argument("--steps", type=int, default=200, help="control steps timed per world count")
    p.add_argument("--noise", type=float, default=0.3, help="action std of the extra random-action run")
    p.add_argument("--out", default="bench_sim.json")
    a = p.parse_args()
    if not torch.cuda.is_available():
        raise SystemExit("bench_sim.py needs a CUDA GPU (torch.cuda.is_available() is False)")
    wp.init()
    gpu = torch.cuda.get_device_name(0)
    cfg = SimCfg(device="cuda:0")
    rows = []
    for n in a.worlds:
        raw = bench_raw(cfg, n, a.steps)
        ours, sync_free = bench_alas(cfg, n, a.steps, noise=0.0)
        noisy, _ = bench_alas(cfg, n, a.steps, noise=a.noise)
        kin = bench_kinematics(cfg, n, a.steps)
        print(
            f"  n={n}: kinematics {kin * 1e6:.0f} us/call = {kin * raw / (n * cfg.decimation):.1%} of a raw "
            "control step"
        )
        rows.append(
            dict(
                worlds=n,
                raw_physics_sps=raw,
                kinematics_s=kin,
                alas_physics_sps=ours,
                alas_control_sps=ours / cfg.decimation,
                ratio=ours / raw,
                sync_free=sync_free,
                alas_noisy_control_sps=noisy / cfg.decimation,
            )
        )
    print(
        f"\nGPU: {gpu}; mujoco_warp {mjw.__version__}, warp {wp.__version__}; "
        f"decimation {cfg.decimation}, nconmax {cfg.nconmax}, njmax {cfg.njmax}, cone {cfg.cone}"
    )
    print(
        f"{'worlds':>7} {'raw phys/s':>12} {'alas phys/s':>12} {'alas ctrl/s':>12} {'ratio':>6} {'no sync':>7}"
        f" {'ctrl/s, random a':>17}"
    )
    for r in rows:
        print(
            f"{r['worlds']:>7} {r['raw_physics_sps']:>12,.0f} {r['alas_physics_sps']:>12,.0f} "
            f"{r['alas_control_sps']:>12,.0f} {r['ratio']:>6.3f} {str(r['sync_free']):>7}"
            f" {r['alas_noisy_control_sps']:>17,.0f}"
        )
    with open(a.out, "w") as f:
        json.dump(
            dict(
                gpu=gpu,
                mujoco_warp=mjw.__version__,
                warp=wp.__version__,
                cfg={k: v for k, v in cfg.__dict__.items() if k != "per_world_fields"},
                rows=rows,
            ),
            f,
            indent=1,
        )


if __name__ == "__main__":
    main()
