"""Batched MuJoCo-Warp simulator: N worlds of one compiled model, driven from torch.

Invariants
- Every tensor this class hands out is a zero-copy ``wp.to_torch`` view of the
  mujoco_warp arrays (never re-bound after construction), batched over worlds
  first: ``qpos (N, nq)``, ``qvel (N, nv)``, ``ctrl (N, nu)``, ``xpos (N, nbody, 3)``
  world frame, ``xquat (N, nbody, 4)`` wxyz (as matrices: ``rotations.quat_to_mat``), ``cvel (N, nbody, 6)``
  (rot, lin) com-based,
  ``cfrc_ext (N, nbody, 6)`` contact wrench (only with ``contact_forces``), ``mocap_pos (N, nmocap, 3)``,
  ``mocap_quat (N, nmocap, 4)``. Writing into ``ctrl``/``mocap_*`` and calling
  :meth:`step` is how envs drive it.
- :meth:`step` = ``decimation`` physics steps, an instability check (non-finite
  or ``|qvel| > unstable_qvel``: such worlds are reset to ``qpos0`` and counted in
  ``unstable_count``; ``unstable`` flags them for the env to terminate), the
  contact-overflow bookkeeping, then forward kinematics so that ``xpos``/``xquat``
  match the final ``qpos`` (``cvel``/``cfrc_ext``/contacts are those of the last
  physics substep). On CUDA the whole control step is one CUDA graph; no host
  synchronisation happens inside it.
- :meth:`reset_worlds` resets only the masked worlds to given states and
  recomputes their kinematics; other worlds keep bit-identical state.

Model fields named in ``SimCfg.per_world_fields`` are allocated per world
(``(N, ...)``) and exposed by :meth:`model_field` as writable torch views.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from alas.runinfo import resolve_device

# Overflows that lose contacts or constraint rows (solver iteration caps are not losses).
LOSSY_OVERFLOW = int(
    mjw.OverflowType.NEFC
    | mjw.OverflowType.NJMAX_NNZ
    | mjw.OverflowType.BROADPHASE
    | mjw.OverflowType.NARROWPHASE
    | mjw.OverflowType.CCD
)

_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


@functools.cache
def yaml_defaults() -> dict:
    """``cfg/sim/default.yaml`` as a dict: the one place the physics settings are given (with their reasons)."""
    from omegaconf import OmegaConf

    from alas.config import CFG_DIR

    values = OmegaConf.to_container(OmegaConf.load(Path(CFG_DIR) / "sim" / "default.yaml"))
    values.pop("defaults")
    return values


def _from_yaml(key: str):
    """A field whose default is ``key`` of ``cfg/sim/default.yaml``."""
    return field(default_factory=lambda: yaml_defaults()[key])


@dataclass
class SimCfg:
    """Physics settings: the keys of ``cfg/sim/default.yaml`` (``alas.config.SimConfig``), whose values are the
    defaults, plus the world count (default: its ``num_envs_cpu``), the device and the per-world model fields."""

    device: str  # "cpu" | "cuda" | "cuda:K" | "auto" (cuda when present)
    num_envs: int = _from_yaml("num_envs_cpu")
    timestep: float = _from_yaml("timestep")  # s per physics step
    decimation: int = _from_yaml("decimation")  # physics steps per control step
    nconmax: int = _from_yaml("nconmax")  # contacts per world (pooled over worlds)
    njmax: int = _from_yaml("njmax")  # constraint rows per world
    cone: str = _from_yaml("cone")  # friction cones: elliptic | pyramidal
    impratio: float = _from_yaml("impratio")  # friction-to-normal impedance ratio
    iterations: int = _from_yaml("iterations")  # Newton iterations (early exit at tolerance)
    ls_iterations: int = _from_yaml("ls_iterations")  # line-search iterations per Newton step
    qacc_smooth: bool = _from_yaml("qacc_smooth")  # false: mujoco_warp's run_qacc_smooth=False
    contact_forces: bool = _from_yaml("contact_forces")  # rne_postconstraint in the last substep: cfrc_ext valid
    self_collision: bool = _from_yaml("self_collision")  # humanoid geoms collide with each other (HSIEnv's scene)
    unstable_qvel: float = _from_yaml("unstable_qvel")  # |qvel| above this (rad/s or m/s): a diverged world
    use_cuda_graph: bool = _from_yaml("use_cuda_graph")  # the control step as one CUDA graph on GPU
    compile_env: str | None = _from_yaml("compile_env")  # torch.compile backend for HSIEnv's work after the physics
    env_kernels: bool = _from_yaml("env_kernels")  # HSIEnv's stable maths after the physics in Warp kernels
    per_world_fields: tuple[str, ...] = ()  # model fields set per world


def apply_options(mjm: mujoco.MjModel, cfg: SimCfg) -> None:
    """Write the physics options of ``cfg`` into a compiled model (in place)."""
    if cfg.cone not in _CONES:
        raise ValueError(f"sim.cone={cfg.cone!r}: expected one of {sorted(_CONES)}")
    mjm.opt.timestep = cfg.timestep
    mjm.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    mjm.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    mjm.opt.cone = _CONES[cfg.cone]
    mjm.opt.impratio = cfg.impratio
    mjm.opt.iterations = cfg.iterations
    mjm.opt.ls_iterations = cfg.ls_iterations


def put_model(mjm: mujoco.MjModel, cfg: SimCfg, batch_sizes: dict[str, int] | None = None) -> mjw.Model:
    """``mjw.put_model`` plus the options of ``cfg`` that live on the Warp model, not on ``mjm``
    (:func:`apply_options` writes those): ``run_qacc_smooth`` and which overflows warn. Contact wrenches
    (``run_rne_postconstraint``) stay off here; :meth:`BatchedSim._physics` switches them per substep."""
    m = mjw.put_model(mjm, batch_sizes=batch_sizes)
    m.opt.run_qacc_smooth = cfg.qacc_smooth
    m.opt.warn_overflow = LOSSY_OVERFLOW  # print only lost contacts/constraint rows
    return m


@wp.kernel
def _check_worlds(
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    vmax: float,
    overflow: wp.array(dtype=int),
    lossy: int,
    bad: wp.array(dtype=bool),
    any_bad: wp.array(dtype=int),
    unstable_count: wp.array(dtype=int),
    overflow_count: wp.array(dtype=int),
    overflow_bits: wp.array(dtype=int),
):
    w = wp.tid()
    ok = bool(True)
    for i in range(qpos.shape[1]):
        if not wp.isfinite(qpos[w, i]):
            ok = False
    for i in range(qvel.shape[1]):
        if not (wp.abs(qvel[w, i]) < vmax):  # false for NaN too
            ok = False
    bad[w] = not ok
    if not ok:
        unstable_count[w] = unstable_count[w] + 1
        wp.atomic_add(any_bad, 0, 1)
    o = overflow[w]
    if o != 0:
        if (o & lossy) != 0:  # contacts or constraint rows were dropped this step
            overflow_count[w] = overflow_count[w] + 1
        overflow_bits[w] = overflow_bits[w] | o
        overflow[w] = 0


@wp.kernel
def _restore_state(
    mask: wp.array(dtype=bool),
    src_qpos: wp.array2d(dtype=float),
    src_qvel: wp.array2d(dtype=float),
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
):
    w = wp.tid()
    if not mask[w]:
        return
    for i in range(qpos.shape[1]):
        qpos[w, i] = src_qpos[w, i]
    for i in range(qvel.shape[1]):
        qvel[w, i] = src_qvel[w, i]


@wp.kernel
def _restore_mocap(
    mask: wp.array(dtype=bool),
    src_pos: wp.array2d(dtype=wp.vec3),
    src_quat: wp.array2d(dtype=wp.quat),
    pos: wp.array2d(dtype=wp.vec3),
    quat: wp.array2d(dtype=wp.quat),
):
    w, k = wp.tid()
    if mask[w]:
        pos[w, k] = src_pos[w, k]
        quat[w, k] = src_quat[w, k]


class BatchedSim:
    """N worlds of ``mjm`` on one device (see module docstring for invariants)."""

    def __init__(self, mjm: mujoco.MjModel, cfg: SimCfg):
        if cfg.num_envs < 1:
            raise ValueError(f"sim.num_envs={cfg.num_envs}: expected >= 1")
        if cfg.decimation < 1:
            raise ValueError(f"sim.decimation={cfg.decimation}: expected >= 1")
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        self.num_envs = n = cfg.num_envs
        apply_options(mjm, cfg)
        self.mj_model = mjm
        self.wp_device = wp.get_device(self.device)
        bad_fields = [f for f in cfg.per_world_fields if not hasattr(mjm, f)]
        if bad_fields:
            raise ValueError(f"sim.per_world_fields: {bad_fields} are not MjModel fields")
        with wp.ScopedDevice(self.wp_device):
            self.m = put_model(mjm, cfg, {f: n for f in cfg.per_world_fields})
            mjd = mujoco.MjData(mjm)
            mujoco.mj_forward(mjm, mjd)
            self.d = mjw.put_data(mjm, mjd, nworld=n, nconmax=cfg.nconmax, njmax=cfg.njmax)
            self._reset_mask_wp = wp.zeros(n, dtype=bool)
            self._bad_wp = wp.zeros(n, dtype=bool)
            self._any_bad_wp = wp.zeros(1, dtype=int)
            self._unstable_count_wp = wp.zeros(n, dtype=int)
            self._overflow_count_wp = wp.zeros(n, dtype=int)
            self._overflow_bits_wp = wp.zeros(n, dtype=int)
            self._reset_qpos_wp = wp.zeros((n, mjm.nq), dtype=float)
            self._reset_qvel_wp = wp.zeros((n, mjm.nv), dtype=float)
            nm = max(mjm.nmocap, 1)
            self._reset_mpos_wp = wp.zeros((n, nm), dtype=wp.vec3)
            self._reset_mquat_wp = wp.zeros((n, nm), dtype=wp.quat)
        t = wp.to_torch
        d = self.d
        self.qpos, self.qvel, self.ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)  # (N,nq) (N,nv) (N,nu)
        self.xpos, self.xquat = t(d.xpos), t(d.xquat)  # (N,nbody,3) (N,nbody,4)
        self.xipos = t(d.xipos)  # (N,nbody,3) body CoM, world frame
        self.cvel, self.cfrc_ext = t(d.cvel), t(d.cfrc_ext)  # (N,nbody,6) each
        self.geom_xpos = t(d.geom_xpos)  # (N,ngeom,3)
        self.mocap_pos, self.mocap_quat = t(d.mocap_pos), t(d.mocap_quat)  # (N,nmocap,3/4)
        self.time = t(d.time)  # (N,)
        self.unstable = t(self._bad_wp)  # (N,) bool, worlds reset by the last step
        self.unstable_count = t(self._unstable_count_wp)  # (N,) int32, cumulative
        self.overflow_count = t(self._overflow_count_wp)  # (N,) int32, control steps that lost contacts
        self.overflow_bits = t(self._overflow_bits_wp)  # (N,) int32, OR of mjw.OverflowType
        # contact rows, pooled over worlds (valid rows are [0, nacon)):
        self.contact_geom = t(d.contact.geom)  # (naconmax, 2) int32 geom ids of each row
        self.contact_worldid = t(d.contact.worldid)  # (naconmax,) int32 world of each row
        self.contact_dist = t(d.contact.dist)  # (naconmax,) penetration distance (negative = overlap)
        self.nacon = t(d.nacon)  # (1,) int32 number of valid rows over all worlds
        self._reset_mask = t(self._reset_mask_wp)
        self._reset_qpos, self._reset_qvel = t(self._reset_qpos_wp), t(self._reset_qvel_wp)
        self._reset_mpos, self._reset_mquat = t(self._reset_mpos_wp), t(self._reset_mquat_wp)
        self.use_cuda_graph = cfg.use_cuda_graph and self.wp_device.is_cuda
        self._step_graph = self._reset_graph = None
        if self.use_cuda_graph:
            self._capture()

    def model_field(self, name: str) -> torch.Tensor:
        """Writable per-world torch view ``(N, ...)`` of a field listed in ``per_world_fields``."""
        if name not in self.cfg.per_world_fields:
            raise KeyError(f"model field {name!r} is not per-world; add it to sim.per_world_fields")
        return wp.to_torch(getattr(self.m, name))

    # --- stepping ---
    def _physics(self) -> None:
        last = self.cfg.decimation - 1
        for k in range(self.cfg.decimation):
            # contact wrenches feed nothing back into the dynamics: compute them for the substep that is kept
            self.m.opt.run_rne_postconstraint = self.cfg.contact_forces and k == last
            mjw.step(self.m, self.d)
        self._any_bad_wp.zero_()
        wp.launch(
            _check_worlds,
            dim=self.num_envs,
            inputs=[self.d.qpos, self.d.qvel, float(self.cfg.unstable_qvel), self.d.overflow, LOSSY_OVERFLOW],
            outputs=[
                self._bad_wp,
                self._any_bad_wp,
                self._unstable_count_wp,
                self._overflow_count_wp,
                self._overflow_bits_wp,
            ],
        )
        if self.use_cuda_graph and wp.is_conditional_graph_supported():
            wp.capture_if(self._any_bad_wp, on_true=self._reset_unstable)
        elif self.use_cuda_graph:  # old driver: reset (a no-op for healthy worlds) unconditionally
            self._reset_unstable()
        elif int(self._any_bad_wp.numpy()[0]):
            self._reset_unstable()
        mjw.kinematics(self.m, self.d)

    def _reset_unstable(self) -> None:
        mjw.reset_data(self.m, self.d, reset=self._bad_wp)

    def _reset(self) -> None:
        mjw.reset_data(self.m, self.d, reset=self._reset_mask_wp)
        wp.launch(
            _restore_state,
            dim=self.num_envs,
            inputs=[self._reset_mask_wp, self._reset_qpos_wp, self._reset_qvel_wp],
            outputs=[self.d.qpos, self.d.qvel],
        )
        if self.mj_model.nmocap:
            wp.launch(
                _restore_mocap,
                dim=(self.num_envs, self.mj_model.nmocap),
                inputs=[self._reset_mask_wp, self._reset_mpos_wp, self._reset_mquat_wp],
                outputs=[self.d.mocap_pos, self.d.mocap_quat],
            )
        mjw.kinematics(self.m, self.d)

    def _capture(self) -> None:
        with wp.ScopedDevice(self.wp_device):
            self._physics_eager_warmup()
            with wp.ScopedCapture() as cap:
                self._physics()
            self._step_graph = cap.graph
            with wp.ScopedCapture() as cap:
                self._reset()
            self._reset_graph = cap.graph

    def _physics_eager_warmup(self) -> None:
        """Compile and load every kernel once before capture (capture cannot load modules)."""
        saved = [self.qpos.clone(), self.qvel.clone(), self.ctrl.clone()]
        self.use_cuda_graph = False
        self._physics()
        self._reset_unstable()
        self._reset()
        self.use_cuda_graph = True
        self.qpos.copy_(saved[0]), self.qvel.copy_(saved[1]), self.ctrl.copy_(saved[2])
        self._unstable_count_wp.zero_(), self._overflow_count_wp.zero_(), self._overflow_bits_wp.zero_()
        self._bad_wp.zero_()
        mjw.reset_data(self.m, self.d)
        self.qpos.copy_(saved[0])
        mjw.kinematics(self.m, self.d)

    def step(self) -> None:
        """Advance every world by one control step (``decimation`` physics steps)."""
        with wp.ScopedDevice(self.wp_device):
            if self._step_graph is not None:
                wp.capture_launch(self._step_graph)
            else:
                self._physics()

    @torch.compiler.disable  # warp launches: one clean graph break when a caller runs under torch.compile
    def reset_worlds(
        self,
        mask: torch.Tensor,
        qpos: torch.Tensor,
        qvel: torch.Tensor | None = None,
        mocap_pos: torch.Tensor | None = None,
        mocap_quat: torch.Tensor | None = None,
    ) -> None:
        """Reset the worlds where ``mask`` (N,) is true to ``qpos`` (N, nq) / ``qvel`` (N, nv).

        Rows of unmasked worlds in the given tensors are ignored. ``ctrl``, warm
        starts and other derived data of the masked worlds are cleared; their
        mocap bodies take ``mocap_pos`` (N, nmocap, 3) / ``mocap_quat`` (N, nmocap, 4)
        when given, else their current poses. Forward kinematics is recomputed.
        """
        n = self.num_envs
        if mask.shape != (n,) or qpos.shape != self.qpos.shape:
            raise ValueError(
                f"reset_worlds: mask {tuple(mask.shape)} / qpos {tuple(qpos.shape)}; "
                f"expected ({n},) / {tuple(self.qpos.shape)}"
            )
        self._reset_mask.copy_(mask)
        self._reset_qpos.copy_(qpos)
        if qvel is None:
            self._reset_qvel.zero_()
        else:
            self._reset_qvel.copy_(qvel)
        if self.mj_model.nmocap:
            self._reset_mpos.copy_(self.mocap_pos if mocap_pos is None else mocap_pos)
            self._reset_mquat.copy_(self.mocap_quat if mocap_quat is None else mocap_quat)
        with wp.ScopedDevice(self.wp_device):
            if self._reset_graph is not None:
                wp.capture_launch(self._reset_graph)
            else:
                self._reset()

    @property
    def reset_staging(self) -> tuple[wp.array, wp.array, wp.array, wp.array, wp.array]:
        """The arrays a masked reset reads: mask (N,) bool, qpos (N, nq), qvel (N, nv), mocap pos (N, max(nmocap, 1))
        vec3 and quat (w, x, y, z); :meth:`reset_worlds` copies its arguments there."""
        return (
            self._reset_mask_wp,
            self._reset_qpos_wp,
            self._reset_qvel_wp,
            self._reset_mpos_wp,
            self._reset_mquat_wp,
        )

    def launch_reset(self) -> None:
        """Issue the launches of a masked reset from the staging arrays (:attr:`reset_staging`), without a graph of
        its own: for callers whose kernels fill the staging arrays and capture this in their graph."""
        self._reset()

    def overflow_report(self) -> dict:
        """Host-side summary of overflows so far (synchronises; call when logging).

        ``worlds_lost_contacts``/``lossy_steps`` count control steps in which a world
        lost contacts or constraint rows (raise ``nconmax``/``njmax``); ``types``
        lists every overflow flag seen, solver iteration caps included.
        """
        cnt = self.overflow_count.cpu().numpy()
        bits = int(np.bitwise_or.reduce(self.overflow_bits.cpu().numpy()))
        names = [t.name for t in mjw.OverflowType if t.value and t.name != "ALL" and bits & t.value]
        return {
            "worlds_lost_contacts": int((cnt > 0).sum()),
            "lossy_steps": int(cnt.sum()),
            "types": names,
            "nconmax": self.cfg.nconmax,
            "njmax": self.cfg.njmax,
        }
