"""Observation streams: the self window, the env window and the privileged critic group.

Every frame is stored in world-aligned form relative to that frame's pelvis
(vectors; rotations as their x and y axes); on read, all ``T`` frames are
rotated into the CURRENT heading frame (yaw of the pelvis' x axis), so the
past is expressed where the policy is now. Index ``T - 1`` is the current frame.

``self`` (proprioception only; nothing here changes when only an object moves):

| field        | dim | unit / frame                                                   |
|--------------|-----|----------------------------------------------------------------|
| root_height  | 1   | m, pelvis z above the world floor (z = 0); the height map gives the surface under the feet |
| root_rot     | 6   | pelvis rotation relative to the current heading, 6D (two matrix columns) |
| root_linvel  | 3   | m/s, pelvis velocity, current heading frame                    |
| root_angvel  | 3   | rad/s, pelvis angular velocity, current heading frame          |
| joint_pos    | 69  | rad, hinge angles in ``JOINT_NAMES`` order                     |
| joint_vel    | 69  | rad/s                                                          |
| body_pos     | 69  | m, 23 non-root bodies minus that frame's pelvis, current heading frame |

``env`` (what the current skill needs; the skill one-hot never says which
subtask of a plan this is, so a second Follow looks like the first):

| field        | dim | unit / frame                                                   |
|--------------|-----|----------------------------------------------------------------|
| skill        | 4   | one-hot follow, carry, climb, sit                              |
| waypoints    | 2W  | m, W path points from now on (Follow; else zeros) minus pelvis, heading frame XY |
| object_pos   | 3   | m, the skill's object (box for Carry, target furniture otherwise) minus pelvis |
| object_rot   | 6   | object rotation relative to the current heading, 6D            |
| object_size  | 3   | m, half extents of the object's main block                     |
| object_vel   | 3   | m/s, object velocity, heading frame (0 for furniture)          |
| target_pos   | 3   | m, the skill's goal point minus pelvis, heading frame          |
| height_map   | G^2 | m, surface height minus pelvis z on a G x G grid in that frame's heading (row-major, +x rows) |

``critic`` (current frame only): object mass (kg), object friction, left/right
hand touching the box, subtask time left (s), episode time left (s), path
progress (fraction of the Follow path's duration elapsed); with ``task.obs.plan_progress`` also plan progress
k / K (the current subtask's index over the plan length, k clamped to K - 1 once the plan is done), which tells a
plan's repeated skills apart (LH2's first Follow from its second). 7 values, 8 with ``task.obs.plan_progress``.
"""

from __future__ import annotations

import torch

SELF_FIELDS = (
    ("root_height", 1),
    ("root_rot", 6),
    ("root_linvel", 3),
    ("root_angvel", 3),
    ("joint_pos", 69),
    ("joint_vel", 69),
    ("body_pos", 69),
)
CRITIC_FIELDS = (
    ("object_mass", 1),
    ("object_friction", 1),
    ("hand_box", 2),
    ("subtask_time_left", 1),
    ("episode_time_left", 1),
    ("path_progress", 1),
)
PLAN_PROGRESS_FIELD = ("plan_progress", 1)  # k / K, only with task.obs.plan_progress
# raw self frame: the SELF_FIELDS in world orientation, the vec3 fields last (from root_rot on: 27 vec3)
SELF_RAW_FIELDS = (
    ("root_height", 1),
    ("joint_pos", 69),
    ("joint_vel", 69),
    ("root_rot", 6),
    ("root_linvel", 3),
    ("root_angvel", 3),
    ("body_pos", 69),
)


def critic_fields(plan_progress: bool = False) -> tuple[tuple[str, int], ...]:
    """The critic frame's fields: ``CRITIC_FIELDS``, then ``plan_progress`` when ``plan_progress`` is set."""
    return CRITIC_FIELDS + ((PLAN_PROGRESS_FIELD,) if plan_progress else ())


def env_fields(num_waypoints: int, grid: int) -> tuple[tuple[str, int], ...]:
    return (
        ("skill", 4),
        ("waypoints", 2 * num_waypoints),
        ("object_pos", 3),
        ("object_rot", 6),
        ("object_size", 3),
        ("object_vel", 3),
        ("target_pos", 3),
        ("height_map", grid * grid),
    )


def env_raw_fields(num_waypoints: int, grid: int) -> tuple[tuple[str, int], ...]:
    """The raw env frame: ``env_fields`` in world orientation, the xy waypoints then the vec3 fields (from
    object_pos on: 5 vec3) last."""
    return (
        ("skill", 4),
        ("height_map", grid * grid),
        ("object_size", 3),
        ("waypoints", 2 * num_waypoints),
        ("object_pos", 3),
        ("object_rot", 6),
        ("object_vel", 3),
        ("target_pos", 3),
    )


def field_slices(fields) -> dict[str, slice]:
    out, i = {}, 0
    for name, dim in fields:
        out[name] = slice(i, i + dim)
        i += dim
    return out


def split(x: torch.Tensor, fields) -> dict[str, torch.Tensor]:
    """Views (..., dim) of the last axis of ``x`` per field of ``fields`` ((name, dim) pairs, in order)."""
    return {name: x[..., sl] for name, sl in field_slices(fields).items()}


def ordered(fields, values: dict[str, torch.Tensor]) -> torch.Tensor:
    """(..., sum of dims) the ``values`` (name -> (..., dim)) of exactly the fields of ``fields``, in its order."""
    if len(values) != len(fields):
        raise KeyError(f"fields {sorted(values)} are not those of the table {[name for name, _ in fields]}")
    for name, dim in fields:
        if values[name].shape[-1] != dim:
            raise ValueError(f"field {name}: {values[name].shape[-1]} values, the table has {dim}")
    return torch.cat([values[name] for name, _ in fields], -1)


class History:
    """The last T raw frames per world (shifted each step; T is small), and their heading-frame views.

    Raw frames keep every vector in world orientation (relative to that frame's pelvis) in one contiguous block
    (``SELF_RAW_FIELDS``, ``env_raw_fields``), so re-expressing all T frames in the current heading is one
    rotation per block. Rotations are stored as their x and y axes (6D).
    """

    def __init__(self, n: int, t: int, num_waypoints: int, grid: int, device: str):
        self.t, self.w, self.g = t, num_waypoints, grid
        self.env_fields = env_fields(num_waypoints, grid)
        self.env_raw_fields = raw = env_raw_fields(num_waypoints, grid)
        k = [name for name, _ in SELF_RAW_FIELDS].index("root_rot")
        self._self_plain, self._self_vec = SELF_RAW_FIELDS[:k], SELF_RAW_FIELDS[k:]  # not rotated, vec3
        names = [name for name, _ in raw]
        self._env_plain, self._env_vec = raw[: names.index("waypoints")], raw[names.index("object_pos") :]
        self._self_at = field_slices(SELF_RAW_FIELDS)  # the pelvis x axis: the first 3 of root_rot
        self._env_at = field_slices(raw)
        self.self_raw = torch.zeros(n, t, sum(d for _, d in SELF_RAW_FIELDS), device=device)
        self.env_raw = torch.zeros(n, t, sum(d for _, d in raw), device=device)

    @staticmethod
    def self_frame(values: dict[str, torch.Tensor]) -> torch.Tensor:
        """(N, 220) raw self frame of ``values``: every ``SELF_FIELDS`` name -> (N, dim), vectors in world
        orientation (``root_rot``: the pelvis' x then y axis, ``body_pos``: 23 offsets from the pelvis)."""
        return ordered(SELF_RAW_FIELDS, values)

    def env_frame(self, values: dict[str, torch.Tensor]) -> torch.Tensor:
        """(N, d_env) raw env frame of ``values``: every ``env_fields`` name -> (N, dim), vectors in world
        orientation relative to the pelvis (``waypoints``: W xy offsets, ``object_rot``: its x then y axis)."""
        return ordered(self.env_raw_fields, values)

    def push(self, self_frame: torch.Tensor, env_frame: torch.Tensor, refill: torch.Tensor) -> None:
        """Append the current frames (N, D); worlds in ``refill`` (N,) get T copies (after a reset)."""
        self.self_raw = torch.cat([self.self_raw[:, 1:], self_frame[:, None]], 1)
        self.env_raw = torch.cat([self.env_raw[:, 1:], env_frame[:, None]], 1)
        m = refill[:, None, None]
        self.self_raw = torch.where(m, self_frame[:, None].expand_as(self.self_raw), self.self_raw)
        self.env_raw = torch.where(m, env_frame[:, None].expand_as(self.env_raw), self.env_raw)

    def _heading_cs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """cos, sin (N, 1, 1) of minus the current heading (yaw of the pelvis x axis)."""
        i = self._self_at["root_rot"].start
        x_axis = self.self_raw[:, -1, i : i + 3]
        yaw = torch.atan2(x_axis[:, 1], x_axis[:, 0])[:, None, None]
        return torch.cos(-yaw), torch.sin(-yaw)

    @staticmethod
    def _rotate(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Rotate (N, T, K, 2 or 3) vectors by the angle whose cos / sin are ``c``, ``s`` (N, 1, 1)."""
        x, y = v[..., 0], v[..., 1]
        xy = torch.stack([c * x - s * y, s * x + c * y], -1)
        return torch.cat([xy, v[..., 2:]], -1)

    def self_obs(self) -> torch.Tensor:
        """(N, T, 220) self window in the current heading frame, in ``SELF_FIELDS`` order."""
        r = self.self_raw
        c, s = self._heading_cs()
        v = self._self_at["root_rot"].start
        values = split(r[..., :v], self._self_plain)
        values.update(split(self._rotate(r[..., v:].unflatten(-1, (-1, 3)), c, s).flatten(-2), self._self_vec))
        return ordered(SELF_FIELDS, values)

    def env_obs(self) -> torch.Tensor:
        """(N, T, d_env) env window in the current heading frame, in ``env_fields`` order."""
        r = self.env_raw
        c, s = self._heading_cs()
        xy, v = self._env_at["waypoints"], self._env_at["object_pos"].start
        values = split(r[..., : xy.start], self._env_plain)
        values["waypoints"] = self._rotate(r[..., xy].unflatten(-1, (-1, 2)), c, s).flatten(-2)
        values.update(split(self._rotate(r[..., v:].unflatten(-1, (-1, 3)), c, s).flatten(-2), self._env_vec))
        return ordered(self.env_fields, values)
