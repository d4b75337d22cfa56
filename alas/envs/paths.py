"""Follow paths: smooth, time-indexed, collision-free curves in the plane (numpy, start-up only).

A path is ``(P, 2)`` world-frame XY points ``dt`` s apart (the pelvis target at
time ``i * dt``), held at its end. Its speed ramps linearly from rest to the
path's speed over the first ``ramp_s`` s (the humanoid starts standing) and back
to rest over the last ``ramp_s`` s (it ends standing at the goal). Obstacles are
convex quads ``(4, 2)``; a path keeps ``clearance`` m from each and turns no
faster than ``max_turn_rate`` (rad/s) at its speed (the speed is lowered, never
below the lower speed bound, where the curve needs it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from alas.envs.geometry import inside_room, point_rect_dist

if TYPE_CHECKING:
    from alas.envs.layouts import LayoutCfg


def arc_length(t: np.ndarray, speed: float, ramp_s: float, duration: float) -> np.ndarray:
    """Distance (m) travelled by time ``t`` (s) on a path of ``duration`` s: the speed ramps linearly from rest up to
    ``speed`` over ``ramp_s`` s and back to rest over the last ``ramp_s`` s (a trapezoid, acceleration
    ``speed / ramp_s``; a triangle of lower peak speed when ``duration < 2 ramp_s``); the distance holds after
    ``duration``."""
    t = np.clip(np.asarray(t, dtype=float), 0.0, duration)
    if ramp_s <= 0.0:
        return speed * t
    a = speed / ramp_s
    r = min(ramp_s, 0.5 * duration)
    peak = a * r
    tail = np.clip(t - (duration - r), 0.0, r)
    return (
        0.5 * a * np.minimum(t, r) ** 2 + peak * np.clip(t - r, 0.0, duration - 2 * r) + peak * tail - 0.5 * a * tail**2
    )


def travel_time(length: float, speed: float, ramp_s: float) -> float:
    """The duration of a path of ``length`` m under :func:`arc_length`'s speed profile."""
    if ramp_s <= 0.0:
        return length / speed
    if length >= speed * ramp_s:
        return length / speed + ramp_s
    return 2.0 * float(np.sqrt(length * ramp_s / speed))


def _resample(poly: np.ndarray, speed: float, dt: float, npts: int, ramp_s: float) -> tuple[np.ndarray, float]:
    """Time-indexed points (npts, 2) along a polyline (speed profile of :func:`arc_length`); holds the end."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    duration = travel_time(float(s[-1]), speed, ramp_s)
    q = np.clip(arc_length(np.arange(npts) * dt, speed, ramp_s, duration), 0.0, s[-1])
    pts = np.stack([np.interp(q, s, poly[:, 0]), np.interp(q, s, poly[:, 1])], -1)
    return pts, duration


def _smooth_curve(ctrl: np.ndarray, n: int = 200) -> np.ndarray:
    """Catmull-Rom spline through control points (C, 2), ``n`` samples."""
    p = np.concatenate([ctrl[:1], ctrl, ctrl[-1:]])
    out = []
    segs = len(ctrl) - 1
    for i in range(segs):
        p0, p1, p2, p3 = p[i], p[i + 1], p[i + 2], p[i + 3]
        t = np.linspace(0, 1, max(n // segs, 2), endpoint=(i == segs - 1))[:, None]
        out.append(
            0.5
            * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3)
        )
    return np.concatenate(out)


def _max_curvature(curve: np.ndarray) -> float:
    """Largest heading change per metre (1/m) along a dense polyline."""
    d = np.diff(curve, axis=0)
    ds = np.linalg.norm(d, axis=1)
    keep = ds > 1e-6
    h = np.unwrap(np.arctan2(d[keep, 1], d[keep, 0]))
    if len(h) < 3:
        return 0.0
    # over ~10 cm windows: single-sample kinks of the spline joints are not turns
    w = max(1, int(0.1 / max(np.median(ds[keep]), 1e-6)))
    dh = np.abs(h[w:] - h[:-w])
    arc = np.convolve(ds[keep], np.ones(w), mode="valid")[1 : len(dh) + 1]
    return float((dh / np.maximum(arc, 1e-6)).max()) if len(dh) else 0.0


def _clear(pts: np.ndarray, obstacles: list[np.ndarray], clearance: float) -> bool:
    return all(point_rect_dist(pts, r).min() >= clearance for r in obstacles)


def plan_path(rng, start, goal, obstacles, cfg: LayoutCfg, speed: float, tries: int = 200, inside=None):
    """A smooth collision-free path start -> goal (Catmull-Rom through 0-2 random via points).

    The speed is lowered (never below ``follow_speed[0]``) where the curve would
    need a faster turn than ``max_turn_rate``. Returns (points (P, 2), duration s)
    or None. The caller sets the humanoid's start yaw along the path. ``inside(points, margin) -> bool``
    replaces the procedural room test (imported houses).
    """
    inside = inside or inside_room
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    line = goal - start
    perp = np.array([-line[1], line[0]]) / (np.linalg.norm(line) + 1e-9)
    corners = []  # detour points just outside each obstacle's corners
    for r in obstacles:
        c = r.mean(0)
        corners += [p + (p - c) / (np.linalg.norm(p - c) + 1e-9) * (cfg.clearance + 0.3) for p in r]
    for i in range(tries):
        if i >= 2 and corners and i % 2:
            via = [corners[j] for j in rng.choice(len(corners), size=rng.integers(1, 3), replace=False)]
            via.sort(key=lambda p: (p - start) @ line)
        else:
            fr = np.sort(rng.uniform(0.25, 0.75, 0 if i < 2 else rng.integers(1, 3)))
            via = [start + line * f + perp * rng.normal(0, 1.2) for f in fr]
        curve = _smooth_curve(np.stack([start, *via, goal]))
        if not inside(curve, cfg.wall_margin - 0.2) or not _clear(curve[5:-5], obstacles, cfg.clearance):
            continue
        v = min(speed, cfg.max_turn_rate / max(_max_curvature(curve), 1e-6))
        if v < cfg.follow_speed[0]:
            continue
        pts, dur = _resample(curve, v, cfg.path_dt, cfg.path_points, cfg.ramp_s)
        if dur > (cfg.path_points - 1) * cfg.path_dt:
            continue
        return pts, dur
    return None


def random_walk_path(rng, start, yaw, obstacles, cfg: LayoutCfg, speed: float, tries: int = 400, inside=None):
    """A smooth path of ``follow_duration`` s from ``start`` with bounded, smoothly varying turn rate."""
    inside = inside or inside_room
    n = int(round(cfg.follow_duration / cfg.path_dt))
    for _ in range(tries):
        w = np.convolve(rng.normal(0, 1.0, n + 20), np.ones(10) / 10, mode="same")[10 : 10 + n]
        if rng.uniform() < 0.3:  # an occasional sharp turn
            k = rng.integers(n // 4, 3 * n // 4)
            w[k : k + 5] += rng.choice([-1, 1]) * cfg.max_turn_rate * 0.9
        w = np.clip(w, -cfg.max_turn_rate, cfg.max_turn_rate)
        h = yaw + np.cumsum(w) * cfg.path_dt
        ds = np.diff(arc_length(np.arange(n + 1) * cfg.path_dt, speed, cfg.ramp_s, cfg.follow_duration))  # (n,) m
        step = ds[:, None] * np.stack([np.cos(h), np.sin(h)], -1)
        pts = np.concatenate([[start], start + np.cumsum(step, axis=0)])
        if inside(pts, cfg.wall_margin) and _clear(pts, obstacles, cfg.clearance):
            out = np.repeat(pts[-1:], cfg.path_points, axis=0)
            out[: len(pts)] = pts[: cfg.path_points]
            return out, cfg.follow_duration
    return None
