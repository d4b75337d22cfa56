"""Evaluate trained policies on held-out trials: ``python -m alas.eval methods={ALAS:[a.pt,b.pt]} tasks=[lh1,lh2]``.

Config: ``cfg/eval.yaml`` (typed by ``EvalConfig``: unknown keys and wrong types
fail before anything runs). For every method x checkpoint (one per training
seed) x task:

1. the env config is the checkpoint's training config with the eval task
   (``cfg/task/<task>.yaml``, the same definition for every method), the eval
   ``seed`` / ``device`` / ``num_envs`` and ``env_overrides`` merged in;
2. ``alas.envs.make_env(env_cfg, num_envs, device, seed, held_out=True)``;
3. the policy is rebuilt from the checkpoint (training ``.pt`` or inference
   export) after checking it fits the env (actor observation shapes, action
   count); it acts deterministically (action mean: rsl_rl models' forward
   without ``stochastic_output``);
4. the rollout runs until the trials ``0 .. trials_per_seed - 1`` have finished
   (``alas.eval.episodes.EpisodeCollector``); later attempts are ignored.

Every checkpoint is inspected before the first rollout (missing file, unreadable
file, model type against ``models``, duplicate training seeds), so a bad path
fails in seconds, with the file named. Outputs (``write_outputs``) go to
``out_dir``: episodes.jsonl, cells.csv, table1-3 .md/.tex, plots, summary.md,
eval_config.yaml.

Invariant: given the same ``seed``, ``num_envs`` and ``trials_per_seed``, every
checkpoint is evaluated on the same trials (trial index -> layout, rotation).
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import hydra
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from alas.algos.checkpoint import MAGIC, CheckpointError, load_checkpoint
from alas.config import CFG_DIR
from alas.envs.sim import BatchedSim
from alas.eval.episodes import EpisodeCollector, plan_skills
from alas.eval.motion import MotionStats
from alas.eval.records import EpisodeRecord
from alas.runinfo import git_state, resolve_device


@dataclass
class EvalConfig:
    """``cfg/eval.yaml`` (see the comments there for what each key does)."""

    methods: Any = MISSING  # a mapping name -> [paths]; Any so that `methods={...}` replaces the null default
    tasks: List[str] = MISSING
    trials_per_seed: int = MISSING
    num_envs: Optional[int] = MISSING
    max_num_envs: int = MISSING
    device: str = MISSING
    seed: int = MISSING
    name: str = MISSING
    out_dir: str = MISSING
    with_paper: bool = MISSING
    time_cap_s: float = MISSING
    models: Dict[str, str] = MISSING
    paper_names: Dict[str, str] = MISSING
    ablation_names: Dict[str, str] = MISSING
    env_overrides: Dict[str, Any] = field(default_factory=dict)
    learning_curve_tags: List[str] = MISSING
    actions: str = "mean"


ConfigStore.instance().store(name="eval_schema", node=EvalConfig)


# --------------------------------------------------------------------------- checkpoints


@dataclass(frozen=True)
class PolicySource:
    """A policy file and what it was trained with.

    ``kind``: "checkpoint" (training checkpoint, ``alas.algos.checkpoint``) or
    "export" (``alas.algos.export`` inference file). ``config`` is the resolved training
    config (from the checkpoint, or ``config.yaml`` of an export's run directory).
    """

    path: Path
    kind: str
    config: dict
    model: str
    train_seed: int


def inspect_policy(path: str | Path) -> PolicySource:
    """Identify ``path`` and read its training config; ``CheckpointError`` names the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if head == MAGIC:
        kind, config = "checkpoint", load_checkpoint(path)["config"]
    else:
        kind = _export_kind(path, _torch_load(path))
        run_cfg = path.parent / "config.yaml"
        if not run_cfg.is_file():
            raise CheckpointError(
                f"inference export {path} has no config.yaml beside it: the training config of "
                "its run directory is needed to build the env"
            )
        config = OmegaConf.to_container(OmegaConf.load(run_cfg), resolve=True)
    model = (config.get("model") or {}).get("name")
    seed = config.get("seed")
    if not isinstance(model, str) or not isinstance(seed, int):
        raise CheckpointError(f"{path}: training config lacks model.name or seed (got {model!r}, {seed!r})")
    return PolicySource(path, kind, config, model, seed)


def _torch_load(path: Path) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # pickle / zip errors of a foreign or damaged file
        raise CheckpointError(
            f"{path} is neither an ALAS training checkpoint nor an inference export ({type(e).__name__}: {e})"
        ) from e


def _export_kind(path: Path, blob: Any) -> str:
    if isinstance(blob, dict) and blob.get("format") == "alas-inference":
        return "export"
    raise CheckpointError(f"{path} is neither an ALAS training checkpoint nor an inference export")


def _check_fit(
    path: Path, shapes: Mapping[str, Sequence[int]], num_actions: int, obs, env_actions: int, where: str
) -> None:
    """``CheckpointError`` listing every actor group whose shape differs from ``obs``, and the action count."""
    diffs = []
    for g, shape in shapes.items():
        now = list(obs[g].shape[1:]) if g in obs.keys() else "<absent>"
        if list(shape) != now:
            diffs.append(f"obs group '{g}': checkpoint {list(shape)}, env {now}")
    if int(num_actions) != int(env_actions):
        diffs.append(f"actions: checkpoint {num_actions}, env {env_actions}")
    if diffs:
        raise CheckpointError(f"checkpoint {path} does not fit the env of {where}:\n  " + "\n  ".join(diffs))


def load_policy(src: PolicySource, obs, num_actions: int, device: str, where: str = "this task") -> torch.nn.Module:
    """The deterministic actor of ``src`` in eval mode on ``device``, after checking it fits ``obs``/``num_actions``."""
    from alas.algos.export import actor_from_checkpoint, load_inference

    if src.kind == "checkpoint":
        state = load_checkpoint(src.path, map_location=device)
        sig = state["signature"]
        groups = sig["obs_groups"]["actor"]
        _check_fit(
            src.path,
            {g: sig["obs_shapes"].get(g, "<absent>") for g in groups},
            sig["num_actions"],
            obs,
            num_actions,
            where,
        )
        return actor_from_checkpoint(state, obs, src.path).to(device).eval()

    c = _torch_load(src.path)["constructor"]
    shapes = {g: c["obs_shapes"].get(g, "<absent>") for g in c["obs_groups"]["actor"]}
    _check_fit(src.path, shapes, c["output_dim"], obs, num_actions, where)
    return load_inference(src.path, device)


# --------------------------------------------------------------------------- env config


def task_config(task: str, searchpath: Sequence[str] = ()) -> DictConfig:
    """The ``task`` node of the training config composed with ``task=<task>`` (``cfg/task/<task>.yaml``).

    Needs an initialised Hydra (inside ``hydra.main`` or ``initialize_config_dir``
    on ``cfg/``); ``searchpath`` lists extra config dirs (``file://...``).
    """
    from hydra import compose

    overrides = [f"task={task}"]
    if searchpath:
        overrides.append("hydra.searchpath=[" + ",".join(f"'{p}'" for p in searchpath) + "]")
    return compose(config_name="config", overrides=overrides).task


# task keys a trained policy fixes: its action and observation interface, and the grasp assist it learned with
_POLICY_INTERFACE = ("action_scale", "action_clip", "obs", "skills.carry.grasp", "skills.carry.weld_reach")


def env_config(
    train_cfg: Mapping, task_node: DictConfig, overrides: Mapping, seed: int, device: str, num_envs: int
) -> DictConfig:
    """The checkpoint's training config with the eval task, seed, device, num_envs and ``overrides`` (a deep merge).

    The policy's interface stays the training run's: ``task.action_scale``, ``task.action_clip`` and ``task.obs``
    (a policy trained at one action clip or observation window is evaluated at it, whatever the eval task's default),
    and so does Carry's grasp assist (``task.skills.carry.grasp``, ``weld_reach``; an override may change them).
    """
    cfg = OmegaConf.create(dict(train_cfg))
    trained = OmegaConf.create(dict(train_cfg).get("task") or {})
    cfg.task = OmegaConf.merge(task_node, {})  # a copy: the composed node stays as it was
    for key in _POLICY_INTERFACE:
        value = OmegaConf.select(trained, key)
        if value is not None:  # deep-merged: keys a newer cfg/ added to a node keep their defaults
            OmegaConf.update(cfg.task, key, value, merge=True)
    cfg.seed, cfg.device, cfg.num_envs = int(seed), device, int(num_envs)
    return OmegaConf.merge(cfg, OmegaConf.create(dict(overrides)))


# --------------------------------------------------------------------------- rollout


class _Progress:
    """tqdm bar over trials when tqdm is installed, else one printed line per finished cell."""

    def __init__(self, total: int):
        self.bar = None
        if importlib.util.find_spec("tqdm") is not None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="trial", dynamic_ncols=True)
        self.total, self.count = total, 0

    def update(self, n: int) -> None:
        self.count += n
        if self.bar is not None:
            self.bar.update(n)

    def cell_done(self, label: str, seconds: float) -> None:
        text = f"[alas.eval] {label}: done in {seconds:.1f} s ({self.count}/{self.total} trials)"
        (self.bar.write if self.bar is not None else print)(text)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


ACTIONS = ("mean", "sample")
"""``actions`` of cfg/eval.yaml: the policy's deterministic action mean, or a sample of its Gaussian."""


def rollout(
    env, policy: torch.nn.Module, collector: EpisodeCollector, on_trials=lambda n: None, sample: bool = False
) -> None:
    """Step ``env`` with the policy's deterministic action (``sample``: a draw from its action distribution, as in
    training) until the collector is complete; a simulated env's records also get each episode's foot sliding and
    pelvis tilt (:mod:`alas.eval.motion`).

    A world needs at most ceil(num_trials / num_envs) attempts of at most
    ``max_episode_length`` steps each, so the rollout gives up (RuntimeError
    naming the unfinished trials) after one attempt more than that.
    """
    attempts = math.ceil(collector.num_trials / env.num_envs)
    max_steps = (attempts + 1) * int(env.max_episode_length)
    obs = env.get_observations()
    simulated = isinstance(getattr(env, "sim", None), BatchedSim)  # not a test double
    motion = MotionStats(env) if simulated else None  # foot sliding and pelvis tilt per episode
    with torch.inference_mode():
        for _ in range(max_steps):
            obs, _, dones, extras = env.step(policy(obs, stochastic_output=True) if sample else policy(obs))
            records = extras["records"]
            if motion is not None:
                records = {**records, **motion.step(dones.bool())}
            on_trials(collector.add(records))
            if collector.complete:
                return
    raise RuntimeError(
        f"trials {collector.missing()} did not finish within {max_steps} steps "
        f"({attempts} attempts of <= {env.max_episode_length} steps per world)"
    )


def _make_env(cfg, num_envs: int, device: str, seed: int):
    from alas import envs

    return envs.make_env(cfg, num_envs, device, seed, held_out=True)


def evaluate_cell(
    src: PolicySource,
    method: str,
    task: str,
    task_node: DictConfig,
    cfg: DictConfig,
    device: str,
    on_trials=lambda n: None,
) -> list[EpisodeRecord]:
    """The ``trials_per_seed`` records of one checkpoint on one task (module docstring, steps 1-4)."""
    num_envs = int(cfg.num_envs or min(cfg.trials_per_seed, cfg.max_num_envs))
    env = _make_env(
        env_config(src.config, task_node, cfg.env_overrides, cfg.seed, device, num_envs),
        num_envs,
        device,
        int(cfg.seed),
    )
    try:
        if env.task_name != task:
            raise ValueError(f"make_env built task {env.task_name!r} for task={task!r}")
        policy = load_policy(src, env.get_observations(), env.num_actions, device, where=f"task {task}")
        collector = EpisodeCollector(
            int(cfg.trials_per_seed), plan_skills(env), task, int(cfg.seed), method, src.train_seed
        )
        rollout(env, policy, collector, on_trials, sample=cfg.actions == "sample")
    finally:
        if callable(getattr(env, "close", None)):
            env.close()
    return collector.records()


def inspect_methods(cfg: DictConfig) -> dict[str, list[PolicySource]]:
    """Every checkpoint of ``cfg.methods``, checked before any rollout (see the module docstring)."""
    if not cfg.methods or not OmegaConf.is_dict(cfg.methods):
        raise ValueError(
            f"methods={cfg.methods!r}: pass a mapping of method name -> checkpoints, e.g. "
            "'methods={ALAS:[runs/a/model_10000.pt,runs/b/model_10000.pt]}'"
        )
    out = {}
    for method, paths in cfg.methods.items():
        if not OmegaConf.is_list(paths) or not paths:
            raise ValueError(f"methods.{method} must be a non-empty list of checkpoint paths, got {paths!r}")
        srcs = [inspect_policy(p) for p in paths]
        expected = cfg.models.get(method)
        for s in srcs:
            if expected is not None and s.model != expected:
                raise CheckpointError(
                    f"checkpoint {s.path} is a '{s.model}' model, but models.{method} is '{expected}'"
                )
        if len({s.model for s in srcs}) > 1:
            raise CheckpointError(
                f"method {method!r} mixes model types: " + ", ".join(f"{s.path} ({s.model})" for s in srcs)
            )
        seen: dict[int, Path] = {}
        for s in srcs:
            if s.train_seed in seen:
                raise ValueError(
                    f"method {method!r}: {seen[s.train_seed]} and {s.path} both have training seed "
                    f"{s.train_seed}; give one checkpoint per training seed"
                )
            seen[s.train_seed] = s.path
        out[method] = srcs
    return out


def evaluate(
    cfg: DictConfig, searchpath: Sequence[str] = ()
) -> tuple[list[EpisodeRecord], dict[str, list[PolicySource]]]:
    """All records of ``cfg`` (method order, then checkpoint, then task) and the inspected checkpoints."""
    if cfg.trials_per_seed < 1:
        raise ValueError(f"trials_per_seed must be >= 1, got {cfg.trials_per_seed}")
    if cfg.actions not in ACTIONS:
        raise ValueError(f"actions must be one of {ACTIONS}, got {cfg.actions!r}")
    sources = inspect_methods(cfg)
    task_nodes = {t: task_config(t, searchpath) for t in cfg.tasks}
    device = resolve_device(cfg.device)
    n_cells = sum(len(s) for s in sources.values()) * len(cfg.tasks)
    progress = _Progress(n_cells * int(cfg.trials_per_seed))
    records: list[EpisodeRecord] = []
    try:
        for method, srcs in sources.items():
            for src in srcs:
                for task in cfg.tasks:
                    t0 = time.time()
                    records += evaluate_cell(src, method, task, task_nodes[task], cfg, device, progress.update)
                    progress.cell_done(f"{method} seed {src.train_seed} {task}", time.time() - t0)
    finally:
        progress.close()
    return records, sources


# --------------------------------------------------------------------------- outputs


def _event_dirs(sources: dict[str, list[PolicySource]]) -> list[tuple[str, Path]]:
    """(label, run directory) of every checkpoint whose directory holds TensorBoard event files."""
    return [
        (f"{m} s{s.train_seed}", s.path.parent)
        for m, srcs in sources.items()
        for s in srcs
        if any(s.path.parent.glob("events.out.tfevents.*"))
    ]


def _common_tags(runs: Sequence[Path], wanted: Sequence[str]) -> list[str]:
    """The ``wanted`` scalar tags present in every run directory."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    have = []
    for run in runs:
        acc = EventAccumulator(str(run), size_guidance={"scalars": 1})
        acc.Reload()
        have.append(set(acc.Tags()["scalars"]))
    return [t for t in wanted if all(t in h for h in have)]


def _cells_overview(cells) -> str:
    header = (
        "| method | task | seeds | trials | LH success (mean of subtasks) | LH strict | time (s) | fall | "
        "timeout | SGR | EGR | foot sliding (m/s) | pelvis tilt (deg) |\n|" + "---|" * 13 + "\n"
    )
    rows = [
        f"| {c.method} | {c.task} | {len(c.train_seeds)} | {c.n_trials} | {c.lh_mean.fmt()} | "
        f"{c.lh_strict.fmt()} | {c.time_all.fmt(1)} | {c.fall_rate.fmt()} | {c.timeout_rate.fmt()} | "
        f"{c.sgr.fmt()} | {c.egr.fmt()} | {c.foot_slide.fmt(3)} | {c.pelvis_tilt.fmt(1)} |"
        for c in cells
    ]
    return header + "\n".join(rows) + "\n"


def _mismatches_md(time_cap_s: float) -> str:
    from alas.eval import paper

    rows = [
        f"| {c.table} | {c.task} | {c.method} | {c.quantity} | {c.published:g} | {c.recomputed:.3f} | "
        f"[{c.low:.3f}, {c.high:.3f}] |"
        for c in paper.paper_mismatches(time_cap_s)
    ]
    return (
        "Published values that their own formulas (from the published inputs, 2-decimal rounding as "
        "intervals) do not reproduce (`alas.eval.paper.paper_mismatches`):\n\n"
        "| table | task | method | quantity | published | recomputed | formula range |\n|"
        + "---|" * 7
        + "\n"
        + "\n".join(rows)
        + "\n"
    )


def write_outputs(
    records: Sequence[EpisodeRecord], cfg: DictConfig, sources: dict[str, list[PolicySource]], out_dir: str | Path
) -> dict[str, Path]:
    """Write every output file into ``out_dir`` (created); return {name: path}; also print the summary."""
    from alas.eval import paper, plots, tables
    from alas.eval.metrics import find_cell, summarize
    from alas.eval.records import write_jsonl

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}

    def put(name: str, text: str) -> None:
        files[name] = out / name
        files[name].write_text(text, encoding="utf-8")

    write_jsonl(out / "episodes.jsonl", records)
    files["episodes.jsonl"] = out / "episodes.jsonl"
    cells = summarize(records, time_cap_s=float(cfg.time_cap_s))
    tables.write_csv(out / "cells.csv", cells)
    files["cells.csv"] = out / "cells.csv"
    methods = list(sources)
    names = dict(cfg.paper_names)
    abl = {
        m: cfg.ablation_names[m]
        for m in methods
        if m in cfg.ablation_names and find_cell(cells, m, paper.TABLE3_TASK) is not None
    }
    labels = {m: paper.TABLE3[k].config if k in paper.TABLE3 else m for m, k in abl.items()}
    for ext, fmt in (("md", "markdown"), ("tex", "latex")):
        put(f"table1.{ext}", tables.table1(cells, methods, fmt=fmt, with_paper=cfg.with_paper, paper_names=names))
        put(f"table2.{ext}", tables.table2(cells, methods, fmt=fmt, with_paper=cfg.with_paper, paper_names=names))
        if abl:  # Table 3 lists only the ablation methods evaluated on LH3
            put(
                f"table3.{ext}",
                tables.table3(cells, list(abl), labels=labels, fmt=fmt, with_paper=cfg.with_paper, paper_names=abl),
            )
    md = {k: files[f"{k}.md"].read_text(encoding="utf-8") for k in ("table1", "table2", "table3") if f"{k}.md" in files}
    files["success_bars.png"] = plots.plot_skill_bars(cells, methods, out / "success_bars.png")
    files["generalisation.png"] = plots.plot_generalisation(cells, methods, out / "generalisation.png")
    runs = _event_dirs(sources)
    tags = _common_tags([r for _, r in runs], cfg.learning_curve_tags) if runs else []
    if tags:
        files["learning_curves.png"] = plots.plot_learning_curves(
            [r for _, r in runs], tags, out / "learning_curves.png", labels=[lab for lab, _ in runs]
        )
    curves_note = (
        ("learning_curves.png: " + ", ".join(tags))
        if tags
        else (
            "no learning curves: no TensorBoard events next to the checkpoints"
            if not runs
            else f"no learning curves: none of {list(cfg.learning_curve_tags)} is logged in every run"
        )
    )
    put("eval_config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    put("summary.md", _summary_md(cfg, sources, cells, md, curves_note))
    print(files["summary.md"].read_text(encoding="utf-8"))
    return files


def _summary_md(cfg, sources, cells, md: dict[str, str], curves_note: str) -> str:
    git = git_state()
    ckpts = "\n".join(
        f"| {m} | {s.train_seed} | {s.model} | {s.kind} | `{s.path}` |" for m, srcs in sources.items() for s in srcs
    )
    paper_note = "Cells read `ours (paper)` (published value in brackets).\n\n" if cfg.with_paper else ""
    parts = [
        f"# Evaluation `{cfg.name}`\n",
        f"- date: {time.strftime('%Y-%m-%d %H:%M:%S')}; git: {git.get('commit')} (dirty: {git.get('dirty')})\n"
        f"- tasks: {', '.join(cfg.tasks)}; {cfg.trials_per_seed} held-out trials per seed and task "
        f"(trial indices 0..{cfg.trials_per_seed - 1}); eval seed {cfg.seed}; time cap {cfg.time_cap_s:g} s; "
        f"actions: {cfg.actions}\n"
        "- success per subtask = mean outcome (carry grasp-only = 0.5); LH success = mean of the subtask rates "
        "(the paper's rule); LH strict = every subtask succeeded; ± = sample std across training seeds\n",
        "## Checkpoints\n\n| method | train seed | model | kind | file |\n|---|---|---|---|---|\n" + ckpts + "\n",
        "## Cells\n\n" + _cells_overview(cells),
        f"## Table 1 (LH1 skills)\n\n{paper_note}" + md["table1"],
        f"## Table 2 (LH2, LH3)\n\n{paper_note}" + md["table2"],
        f"## Table 3 (ablations, LH3)\n\n{paper_note}" + md["table3"]
        if "table3" in md
        else "## Table 3\n\nnot written: no method of `ablation_names` was evaluated on lh3\n",
        "## Where the paper's numbers do not follow its formulas\n\n" + _mismatches_md(float(cfg.time_cap_s)),
        f"## Plots\n\nsuccess_bars.png, generalisation.png; {curves_note}\n",
    ]
    return "\n".join(parts)


# --------------------------------------------------------------------------- CLI


@hydra.main(config_path=CFG_DIR, config_name="eval", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    searchpath = list(HydraConfig.get().searchpath)
    records, sources = evaluate(cfg, searchpath)
    files = write_outputs(records, cfg, sources, cfg.out_dir)
    print(f"[alas.eval] {len(records)} episodes, {len(files)} files in {Path(cfg.out_dir).resolve()}")


def main() -> None:
    """Console entry point (``alas-eval``)."""
    _hydra_main()
