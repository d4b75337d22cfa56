"""State that the skills read, gathered once per control step (all world frame, metres, seconds)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from alas.envs.contacts import ContactFlags
from alas.envs.rotations import rotate_z


@dataclass
class SkillContext:
    dt: float  # s per control step
    pelvis: torch.Tensor  # (N, 3)
    pelvis_vel: torch.Tensor  # (N, 3)
    feet: torch.Tensor  # (N, 2, 3) ankle bodies, left/right
    hands: torch.Tensor  # (N, 2, 3) hand bodies, left/right
    box: torch.Tensor  # (N, 3) box centre
    box_vel: torch.Tensor  # (N, 3)
    box_half: torch.Tensor  # (N, 3) half side lengths
    contacts: ContactFlags
    target_slot: torch.Tensor  # (N,) long, slot the current subtask acts on (-1: none)
    target_pos: torch.Tensor  # (N, 3) goal point of the current subtask
    slot_pos: torch.Tensor  # (N, S, 3)
    slot_yaw: torch.Tensor  # (N, S)
    slot_dims: torch.Tensor  # (N, S, 3)
    sub_t: torch.Tensor  # (N,) s since the current subtask started
    path: torch.Tensor  # (N, P, 2) current follow path (time-indexed)
    path_dt: float
    path_duration: torch.Tensor  # (N,) s
    standing_pelvis_height: float  # m, pelvis z of the standing pose on flat ground
    box_start: torch.Tensor  # (N, 3) box centre when the subtask started; z: the height it rested at (held starts too)
    tr: dict  # tracker name -> (N,) value before this step (``alas.envs.tasks.TRACKERS``); read only

    def slot_frame(self, p: torch.Tensor) -> torch.Tensor:
        """(N, 3) point ``p`` in the frame of the target slot (origin on its floor, +x facing)."""
        s = self.target_slot.clamp_min(0)
        idx = torch.arange(p.shape[0], device=p.device)
        return rotate_z(p - self.slot_pos[idx, s], -self.slot_yaw[idx, s])

    def target_dims(self) -> torch.Tensor:
        """(N, 3) dims of the target slot."""
        idx = torch.arange(self.pelvis.shape[0], device=self.pelvis.device)
        return self.slot_dims[idx, self.target_slot.clamp_min(0)]


def path_at(path: torch.Tensor, t: torch.Tensor, dt: float) -> torch.Tensor:
    """Linearly interpolated points of time-indexed paths ``path`` (N, P, 2) (points ``dt`` s apart).

    ``t`` (N,) or (N, W) seconds -> (N, 2) or (N, W, 2); times outside the path hold its ends.
    """
    squeeze = t.dim() == 1
    tw = t[:, None] if squeeze else t
    p = path.shape[1]
    f = (tw / dt).clamp(0, p - 1)
    i0 = f.floor().long().clamp(max=p - 2)
    a = (f - i0)[..., None]
    idx = i0[..., None].expand(-1, -1, 2)
    out = (1 - a) * path.gather(1, idx) + a * path.gather(1, idx + 1)
    return out[:, 0] if squeeze else out
