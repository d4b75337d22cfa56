"""Reference motion clips for motion priors (AMP): loading, retargeting onto our humanoid, FK features."""

from alas.motion.clips import Clip, body_positions, bundled_clips, foot_heights, load_amass, load_clip_set, lowest_point

__all__ = ["Clip", "body_positions", "bundled_clips", "foot_heights", "load_amass", "load_clip_set", "lowest_point"]
