"""Watch a policy: ``python -m alas.play checkpoint=runs/x/model_10000.pt task=lh3 [num_frames=600 world=0
out=video.mp4 viewer=false]``.

Config: ``cfg/play.yaml``; ``task=<name>`` selects ``cfg/task/<name>.yaml`` (a config group, so the
task node is composed by Hydra), no ``task``: the checkpoint's training task. The env is built as in ``alas.eval`` (the
checkpoint's training config with the play task, ``held_out=True``), the policy
acts deterministically, and world ``world``'s qpos, mocap poses and current
subtask are recorded once per control step into an ``alas.eval.render.Recording``.
The recording holds ONE attempt: it stops after ``num_frames`` frames or when
that world's first attempt ends (the state after the env's reset belongs to
the next trial). Next to ``out`` (``<stem>.mp4``) it writes ``<stem>.npz`` (the
recording) and ``<stem>.xml`` (the scene MJCF: ``env.scene_xml()`` when the env
has it, else ``mujoco.mj_saveLastXML``).

Rendering runs ``python -m alas.eval.render`` in a subprocess with ``MUJOCO_GL``
set (``$MUJOCO_GL`` if set, else egl with an NVIDIA GPU, osmesa without),
because MuJoCo fixes its GL backend at its first import and this process has
imported it already. ``viewer=true`` plays the recording in MuJoCo's viewer
instead (needs a display).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

import hydra
import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from alas.config import CFG_DIR
from alas.eval.episodes import plan_skills
from alas.eval.render import NO_SUBTASK, Recording, choose_gl_backend
from alas.eval.run import env_config, inspect_policy, load_policy, task_config
from alas.runinfo import resolve_device

REPO_DIR = Path(__file__).resolve().parents[1]


@dataclass
class PlayConfig:
    """``cfg/play.yaml`` (see the comments there)."""

    checkpoint: str = MISSING
    task: Any = None  # the cfg/task group node (``task=lh3``), or None
    num_frames: int = MISSING
    world: int = MISSING
    num_envs: Optional[int] = MISSING
    seed: int = MISSING
    device: str = MISSING
    out: Optional[str] = MISSING
    viewer: bool = MISSING
    width: int = MISSING
    height: int = MISSING
    camera: str = MISSING
    env_overrides: Dict[str, Any] = field(default_factory=dict)


ConfigStore.instance().store(name="play_schema", node=PlayConfig)


def _row(x: torch.Tensor, w: int) -> np.ndarray:
    return x[w].detach().cpu().numpy().copy()


def record(env, policy: torch.nn.Module, world: int, num_frames: int, checkpoint: str = "") -> Recording:
    """World ``world``'s first attempt (at most ``num_frames`` frames, frame 0 = the state before the first step).

    A subtask index outside ``[0, len(env.plan))`` is recorded as ``NO_SUBTASK``.
    """
    if not 0 <= world < env.num_envs:
        raise ValueError(f"world={world} but the env has {env.num_envs} worlds")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    k = len(plan_skills(env))
    mocap = env.sim.mocap_pos.shape[1] > 0
    frames: dict[str, list] = {"qpos": [], "mocap_pos": [], "mocap_quat": [], "subtask": []}

    def grab() -> None:
        frames["qpos"].append(_row(env.sim.qpos, world))
        if mocap:
            frames["mocap_pos"].append(_row(env.sim.mocap_pos, world))
            frames["mocap_quat"].append(_row(env.sim.mocap_quat, world))
        s = int(env.current_subtask[world])
        frames["subtask"].append(s if 0 <= s < k else NO_SUBTASK)

    obs = env.get_observations()
    fields = env.per_world_fields(world) if callable(getattr(env, "per_world_fields", None)) else {}
    grab()
    with torch.inference_mode():
        while len(frames["qpos"]) < num_frames:
            obs, _, _, extras = env.step(policy(obs))
            if bool(extras["records"]["done"][world]):
                break
            grab()
    return Recording(
        qpos=np.stack(frames["qpos"]),
        subtask=np.array(frames["subtask"]),
        subtask_names=list(plan_skills(env)),
        task=env.task_name,
        fps=1.0 / float(env.dt),
        mocap_pos=np.stack(frames["mocap_pos"]) if mocap else None,
        mocap_quat=np.stack(frames["mocap_quat"]) if mocap else None,
        model_fields=fields,
        checkpoint=checkpoint,
        seed=int(env.seed),
        world=world,
    )


def scene_xml(env) -> str:
    """The scene MJCF: ``env.scene_xml()`` if the env has it, else ``mujoco.mj_saveLastXML`` of ``env.mj_model``.

    ``mj_saveLastXML`` saves the last XML MuJoCo parsed in this process, so the
    result is checked against ``env.mj_model`` (nq, nbody, ngeom, nmocap).
    """
    if callable(getattr(env, "scene_xml", None)):
        return env.scene_xml()
    import mujoco

    m = env.mj_model
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "scene.xml")
        try:
            mujoco.mj_saveLastXML(path, m)
        except Exception as e:  # mujoco.FatalError / ValueError: no XML parsed, or a different model
            raise RuntimeError(
                f"the env has no scene_xml() and mj_saveLastXML failed ({e}); the model was "
                "probably compiled from an MjSpec: expose env.scene_xml() (spec.to_xml())"
            ) from e
        xml = Path(path).read_text()
    back = mujoco.MjModel.from_xml_string(xml)
    sizes = ("nq", "nbody", "ngeom", "nmocap")
    if any(getattr(back, s) != getattr(m, s) for s in sizes):
        raise RuntimeError(
            "mj_saveLastXML returned another model than env.mj_model "
            f"({[(s, getattr(back, s), getattr(m, s)) for s in sizes]}); expose env.scene_xml()"
        )
    return xml


def render_subprocess(
    xml_path: Path, rec_path: Path, out: Path, width: int, height: int, camera: str, timeout_s: float | None = None
) -> subprocess.CompletedProcess:
    """Run ``python -m alas.eval.render`` with MUJOCO_GL (and PYOPENGL_PLATFORM) set; RuntimeError on failure."""
    backend = choose_gl_backend()
    env = {
        **os.environ,
        "MUJOCO_GL": backend,
        "PYTHONPATH": os.pathsep.join(p for p in (str(REPO_DIR), os.environ.get("PYTHONPATH")) if p),
    }
    if backend in ("egl", "osmesa"):
        env.setdefault("PYOPENGL_PLATFORM", backend)
    cmd = [
        sys.executable,
        "-m",
        "alas.eval.render",
        "--model-xml",
        str(xml_path),
        "--recording",
        str(rec_path),
        "--out",
        str(out),
        "--width",
        str(width),
        "--height",
        str(height),
        "--camera",
        camera,
    ]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    if res.returncode != 0:
        raise RuntimeError(
            f"rendering failed (exit {res.returncode}, MUJOCO_GL={backend}); the recording "
            f"{rec_path} and scene {xml_path} are kept, rerun with:\n  MUJOCO_GL={backend} "
            + " ".join(cmd)
            + "\n"
            + res.stderr[-3000:]
        )
    return res


def play(cfg: DictConfig, searchpath=()) -> dict[str, Path]:
    """Roll out, save recording and scene, render (or view); return the written paths."""
    from alas import envs

    src = inspect_policy(cfg.checkpoint)
    task_node = cfg.task if cfg.task is not None else task_config(src.config["task"]["name"], searchpath)
    task = str(task_node.name)
    device = resolve_device(cfg.device)
    num_envs = int(cfg.num_envs or cfg.world + 1)
    env = envs.make_env(
        env_config(src.config, task_node, cfg.env_overrides, cfg.seed, device, num_envs),
        num_envs,
        device,
        int(cfg.seed),
        held_out=True,
    )
    policy = load_policy(src, env.get_observations(), env.num_actions, device, where=f"task {task}")
    rec = record(env, policy, int(cfg.world), int(cfg.num_frames), checkpoint=str(src.path))
    out = Path(cfg.out) if cfg.out else src.path.parent / f"play_{task}_w{cfg.world}.mp4"
    paths = {"recording": rec.save(out.with_suffix(".npz")), "xml": out.with_suffix(".xml")}
    paths["xml"].write_text(scene_xml(env))
    print(
        f"[alas.play] {rec.num_frames} frames of world {cfg.world} on {task} ({rec.fps:g} fps): "
        f"{paths['recording']}, {paths['xml']}"
    )
    if cfg.viewer:
        from alas.eval.render import view

        view(env.mj_model, rec)
        return paths
    res = render_subprocess(paths["xml"], paths["recording"], out, int(cfg.width), int(cfg.height), cfg.camera)
    print(res.stdout.strip())
    paths["video"] = out
    return paths


@hydra.main(config_path=CFG_DIR, config_name="play", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    play(cfg, list(HydraConfig.get().searchpath))


def main() -> None:
    """Console entry point (``alas-play``)."""
    _hydra_main()


if __name__ == "__main__":
    main()
