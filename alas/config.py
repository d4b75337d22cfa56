"""The typed schemas of ``cfg/`` and the one way to compose it outside the CLI (:func:`compose_config`).

Each config group's YAML lists its schema first in ``defaults`` (``task_schema``, ``mlp_schema``, ...), so Hydra
checks every key and type at parse time: an unknown key or a wrong type stops the run before anything starts, with
Hydra's message naming the key. The values and the reason for each live in the YAML files; the dataclasses here hold
only names and types.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

CFG_DIR = str(Path(__file__).resolve().parents[1] / "cfg")


@dataclass
class SymmetryConfig:
    use_data_augmentation: bool = MISSING
    use_mirror_loss: bool = MISSING
    mirror_loss_coeff: float = MISSING


@dataclass
class TeacherSkillsConfig:
    """``algo.teacher.skills``: an inference export per skill, or null."""

    follow: Optional[str] = MISSING
    carry: Optional[str] = MISSING
    climb: Optional[str] = MISSING
    sit: Optional[str] = MISSING


@dataclass
class TeacherConfig:
    """``algo.teacher``: kickstarting or distillation from an exported policy (:mod:`alas.algos.teacher`)."""

    mode: str = MISSING
    path: Optional[str] = MISSING
    skills: TeacherSkillsConfig = MISSING
    weight: float = MISSING
    iterations: int = MISSING


@dataclass
class PpoConfig:
    """``cfg/algo/ppo.yaml``. Runner keys: class_name, num_steps_per_env, init_at_random_ep_len, check_for_nan,
    symmetry, teacher; everything else is a keyword argument of the PPO class."""

    class_name: str = MISSING
    num_steps_per_env: int = MISSING
    init_at_random_ep_len: bool = MISSING
    check_for_nan: bool = MISSING
    num_learning_epochs: int = MISSING
    num_mini_batches: int = MISSING
    learning_rate: float = MISSING
    schedule: str = MISSING
    desired_kl: Optional[float] = MISSING
    gamma: float = MISSING
    lam: float = MISSING
    clip_param: float = MISSING
    use_clipped_value_loss: bool = MISSING
    entropy_coef: float = MISSING
    value_loss_coef: float = MISSING
    max_grad_norm: float = MISSING
    normalize_advantage_per_mini_batch: bool = MISSING
    use_mixed_precision: bool = MISSING
    teacher: TeacherConfig = MISSING
    symmetry: SymmetryConfig = MISSING


@dataclass
class PretrainConfig:
    """``stages.pretrain``: stage-1 losses and data source (see ``cfg/stages/default.yaml``)."""

    data: str = MISSING
    env_recon: float = MISSING
    env_delta: float = MISSING
    self_pred: float = MISSING
    self_recon: float = MISSING
    target: str = MISSING
    ema_decay: float = MISSING
    variance: float = MISSING
    variance_target: float = MISSING
    covariance: float = MISSING
    offline_rollouts: int = MISSING
    offline_epochs: int = MISSING
    offline_mini_batches: int = MISSING
    offline_learning_rate: float = MISSING
    learning_rate: Optional[float] = MISSING
    recon_weighting: str = MISSING


@dataclass
class StagesConfig:
    """``cfg/stages/default.yaml``: the three-stage protocol of ALAS models (see :mod:`alas.algos.stages`)."""

    enabled: bool = MISSING
    iterations: list[int] = MISSING
    policy_init: str = MISSING
    freeze_normalizers: list[int] = MISSING
    pretrain: PretrainConfig = MISSING
    mutual_info: float = MISSING
    mi_shrinkage: float = MISSING
    fusion_quality: float = MISSING
    preserve_env: float = MISSING
    preserve_self: float = MISSING
    diversity: str = MISSING
    diversity_weight: float = MISSING


@dataclass
class SimConfig:
    """``cfg/sim/default.yaml``: the physics (:class:`alas.envs.sim.SimCfg` fields) plus the world and iteration
    counts that depend on the device."""

    num_envs_gpu: int = MISSING
    num_envs_cpu: int = MISSING
    iterations_cpu: Optional[int] = MISSING
    timestep: float = MISSING
    decimation: int = MISSING
    nconmax: int = MISSING
    njmax: int = MISSING
    cone: str = MISSING
    impratio: float = MISSING
    iterations: int = MISSING
    ls_iterations: int = MISSING
    qacc_smooth: bool = MISSING
    contact_forces: bool = MISSING
    self_collision: bool = MISSING
    pd_natural_freq: Optional[float] = MISSING
    joint_damping_frac: Optional[float] = MISSING
    unstable_qvel: float = MISSING
    use_cuda_graph: bool = MISSING
    compile_env: Optional[str] = MISSING
    env_kernels: bool = MISSING


@dataclass
class ObsConfig:
    history: int = MISSING
    waypoints: int = MISSING
    waypoint_spacing: float = MISSING
    height_grid: int = MISSING
    height_spacing: float = MISSING
    plan_progress: bool = MISSING


@dataclass
class LayoutConfig:
    pool_size: int = MISSING
    path_dt: float = MISSING
    path_points: int = MISSING
    follow_speed: list[float] = MISSING
    follow_duration: float = MISSING
    max_turn_rate: float = MISSING
    ramp_s: float = MISSING
    clearance: float = MISSING
    wall_margin: float = MISSING
    carry_raised: float = MISSING
    carry_raised_height: list[float] = MISSING
    carry_raised_top: float = MISSING


@dataclass
class SubtaskTimeConfig:
    follow: float = MISSING
    carry: float = MISSING
    climb: float = MISSING
    sit: float = MISSING


@dataclass
class FollowSkillConfig:
    tube: float = MISSING
    max_dev: float = MISSING
    slack_s: float = MISSING
    k_pos: float = MISSING
    k_vel: float = MISSING
    w_pos: float = MISSING
    w_vel: float = MISSING


@dataclass
class CarrySkillConfig:
    lift: float = MISSING
    lift_target: float = MISSING
    rest_speed: float = MISSING
    tol: float = MISSING
    max_push: float = MISSING
    max_kick: float = MISSING
    drop_radius: float = MISSING
    carry_height: float = MISSING
    carry_speed: float = MISSING
    near_box: float = MISSING
    approach_speed: float = MISSING
    hands_k: float = MISSING
    aim_k: float = MISSING
    place_k: float = MISSING
    settle_k: float = MISSING
    grasp: str = MISSING
    weld_release: float = MISSING
    weld_open: float = MISSING
    weld_reach: float = MISSING
    weights: dict[str, float] = MISSING


@dataclass
class ClimbSkillConfig:
    height_frac: float = MISSING
    hold_s: float = MISSING
    approach_speed: float = MISSING
    progress_speed: float = MISSING
    crawl_fails: bool = MISSING
    weights: dict[str, float] = MISSING


@dataclass
class SitSkillConfig:
    band: list[float] = MISSING
    margin: float = MISSING
    hold_s: float = MISSING
    approach_speed: float = MISSING
    weights: dict[str, float] = MISSING


@dataclass
class SkillsConfig:
    follow: FollowSkillConfig = MISSING
    carry: CarrySkillConfig = MISSING
    climb: ClimbSkillConfig = MISSING
    sit: SitSkillConfig = MISSING


@dataclass
class RewardConfig:
    task: float = MISSING
    alive: float = MISSING
    subtask_bonus: float = MISSING
    completion_bonus: float = MISSING
    success_gamma: float = MISSING
    energy: float = MISSING
    action_rate: float = MISSING
    joint_limit: float = MISSING
    joint_limit_frac: float = MISSING
    upright: float = MISSING
    only_positive: bool = MISSING


@dataclass
class CarryPhasesConfig:
    approach: float = MISSING
    at_box: float = MISSING
    held: float = MISSING
    at_target: float = MISSING
    reach: float = MISSING
    put_down: float = MISSING


@dataclass
class ResetConfig:
    joint_noise: float = MISSING
    yaw_noise: float = MISSING
    vel_noise: float = MISSING
    lift: float = MISSING
    start_weight_floor: float = MISSING
    first_subtask_bonus: float = MISSING
    carry_phases: CarryPhasesConfig = MISSING


@dataclass
class CurriculumConfig:
    success_up: float = MISSING
    step: float = MISSING


@dataclass
class TaskConfig:
    """``cfg/task/*.yaml`` (every task file starts from ``_base.yaml``; see the comments there)."""

    name: str = MISSING
    plan: list[str] = MISSING
    episode_s: float = MISSING
    iterations: int = MISSING
    log_every: int = MISSING
    action_scale: float = MISSING
    action_clip: float = MISSING
    mid_plan_resets: bool = MISSING
    train_subtasks: Optional[list[str]] = MISSING
    curriculum_start: float = MISSING
    curriculum: Optional[CurriculumConfig] = MISSING
    obs: ObsConfig = MISSING
    layout: LayoutConfig = MISSING
    subtask_time_s: SubtaskTimeConfig = MISSING
    skills: SkillsConfig = MISSING
    reward: RewardConfig = MISSING
    reset: ResetConfig = MISSING


@dataclass
class ModelConfig:
    """Keys every ``cfg/model/*.yaml`` has; each model's schema below adds its own. Further actor constructor
    arguments (``std_type``, ``critic_<arg>``) and ``max_std`` (an upper clamp of the learned action std) can be
    appended with ``+model.<key>=``."""

    name: str = MISSING
    obs_groups: dict[str, list[str]] = MISSING
    activation: str = MISSING
    obs_normalization: bool = MISSING
    init_std: float = MISSING
    critic: str = MISSING


@dataclass
class MlpConfig(ModelConfig):
    """``cfg/model/mlp.yaml``."""

    hidden_dims: list[int] = MISSING
    window: str = MISSING


@dataclass
class TransformerModelConfig(ModelConfig):
    d_model: int = MISSING
    transformer_layers: int = MISSING
    transformer_heads: int = MISSING
    transformer_ff_dim: int = MISSING
    dropout: float = MISSING
    head_hidden_dims: list[int] = MISSING
    attention: str = MISSING
    critic_hidden_dims: list[int] = MISSING


@dataclass
class TokenHsiConfig(TransformerModelConfig):
    """``cfg/model/tokenhsi.yaml``."""

    tokenizer_hidden_dims: list[int] = MISSING


@dataclass
class AlasModelConfig(TransformerModelConfig):
    """``cfg/model/alas.yaml`` and its ablations ``alas_a1|a2|a3.yaml``."""

    branches: str = MISSING
    fusion: str = MISSING
    conv_channels: int = MISSING
    conv_kernel_sizes: list[int] = MISSING
    env_attn_heads: int = MISSING
    decoder_hidden_dims: list[int] = MISSING
    env_delta_decoder_hidden_dims: Optional[list[int]] = MISSING
    rnn_type: str = MISSING
    rnn_impl: str = MISSING
    rnn_hidden_size: int = MISSING
    predictor_hidden_dims: list[int] = MISSING
    self_decoder_hidden_dims: Optional[list[int]] = MISSING
    cross_heads: int = MISSING
    gate_hidden_dims: list[int] = MISSING
    num_experts: int = MISSING
    expert_hidden_dim: int = MISSING
    input_skip: bool = MISSING
    readout: str = MISSING


@dataclass
class SceneConfig:
    """``cfg/scene/procedural.yaml``."""

    name: str = MISSING


@dataclass
class Front3dSceneConfig(SceneConfig):
    """``cfg/scene/front3d.yaml``."""

    path: Optional[str] = MISSING
    room: Optional[str] = MISSING
    max_climb_height: float = MISSING


@dataclass
class PriorConfig:
    """``cfg/prior/none.yaml``: no motion prior; each prior's schema below adds its keys."""

    name: str = MISSING


@dataclass
class AmpPriorConfig(PriorConfig):
    """``cfg/prior/amp.yaml``: the adversarial motion prior (:mod:`alas.algos.amp`)."""

    clips: str = MISSING
    window: int = MISSING
    hidden_dims: list[int] = MISSING
    activation: str = MISSING
    learning_rate: float = MISSING
    batch_size: int = MISSING
    grad_penalty: float = MISSING
    logit_reg: float = MISSING
    weight_decay: float = MISSING
    replay_size: int = MISSING
    replay_keep: float = MISSING
    task_weight: float = MISSING
    style_weight: float = MISSING
    reference_starts: float = MISSING
    exact_resume: bool = MISSING


@dataclass
class TrainConfig:
    """``cfg/config.yaml`` (see the comments there for what each key does)."""

    task: TaskConfig = MISSING
    model: ModelConfig = MISSING
    algo: PpoConfig = MISSING
    stages: StagesConfig = MISSING
    sim: SimConfig = MISSING
    scene: SceneConfig = MISSING
    prior: PriorConfig = MISSING
    seed: int = MISSING
    num_envs: Optional[int] = MISSING
    device: str = MISSING
    max_iterations: Optional[int] = MISSING
    time_limit_s: Optional[float] = MISSING
    train_budget_s: Optional[float] = MISSING
    run_dir: Optional[str] = MISSING
    resume: Optional[str] = MISSING
    init_from: Optional[str] = MISSING
    run: Optional[str] = MISSING
    resume_dir: str = MISSING
    save_interval: int = MISSING
    log_interval: int = MISSING
    symmetry: bool = MISSING
    matmul_precision: str = MISSING
    compile: Optional[str] = MISSING


_STORE = ConfigStore.instance()
_STORE.store(name="train_schema", node=TrainConfig)
for _group, _name, _node in [
    ("task", "task_schema", TaskConfig),
    ("model", "mlp_schema", MlpConfig),
    ("model", "tokenhsi_schema", TokenHsiConfig),
    ("model", "alas_schema", AlasModelConfig),
    ("algo", "ppo_schema", PpoConfig),
    ("stages", "stages_schema", StagesConfig),
    ("sim", "sim_schema", SimConfig),
    ("scene", "procedural_schema", SceneConfig),
    ("scene", "front3d_schema", Front3dSceneConfig),
    ("prior", "none_schema", PriorConfig),
    ("prior", "amp_schema", AmpPriorConfig),
]:
    _STORE.store(group=_group, name=_name, node=_node)


def compose_config(overrides=()) -> DictConfig:
    """``cfg/config.yaml`` composed with Hydra ``overrides`` outside ``hydra.main`` (tools, tests, notebooks); the
    same validation as the CLI (unknown keys and wrong types fail)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CFG_DIR, version_base="1.3"):
        return compose("config", overrides=list(overrides))
