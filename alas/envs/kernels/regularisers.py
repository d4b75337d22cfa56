"""The reward's regularisers in one Warp kernel: the counterpart of ``HSIEnv._regularisers`` (torch, the reference),
same terms and weights (``task.reward``), added to the plan reward as the env's step adds them
(``HSIEnv._total_reward``: clipped at 0 with ``task.reward.only_positive``).

One thread per world, a loop over the 69 actuated hinges (qpos 7:, qvel 6:, ctrl and the actions share their order).
"""

from __future__ import annotations

import warp as wp

TERMS = ("energy", "action_rate", "joint_limit", "upright")  # the torch dict's keys, in its order


@wp.kernel
def regularisers(
    # Config (task.reward):
    energy: float,  # weight of sum |tau qdot| (W)
    action_rate: float,  # weight of |a - a_prev|^2
    joint_limit: float,  # weight of the summed normalised excess
    joint_limit_frac: float,  # fraction of each joint's half range where the excess starts
    upright: float,  # weight of (pelvis up . world up - 1)
    only_positive: bool,  # clip the total at 0
    # Constants:
    kp: wp.array[float],  # (69,) N m/rad, PD stiffness
    kd: wp.array[float],  # (69,) N m s/rad, PD damping
    joint_mid: wp.array[float],  # (69,) rad, middle of each joint's range
    joint_half: wp.array[float],  # (69,) rad, half of each joint's range
    pelvis_body: int,
    # Sim:
    qpos_in: wp.array2d[float],  # (N, nq)
    qvel_in: wp.array2d[float],  # (N, nv)
    ctrl_in: wp.array2d[float],  # (N, 69) rad, PD targets
    xquat_in: wp.array2d[wp.quat],  # (N, nbody) (w, x, y, z)
    # Step inputs:
    action_in: wp.array2d[float],  # (N, 69) the clipped actions
    last_action_in: wp.array2d[float],  # (N, 69) the previous step's (0 after a reset)
    plan_reward_in: wp.array[float],  # (N,) the plan reward of the step
    # Out:
    energy_out: wp.array[float],  # (N,) -energy sum_j |tau_j qdot_j|, tau = kp (ctrl - q) - kd qdot
    action_rate_out: wp.array[float],  # (N,) -action_rate sum_j (a_j - a_prev_j)^2
    joint_limit_out: wp.array[float],  # (N,) -joint_limit sum_j max(|q_j - mid_j| / half_j - frac, 0)
    upright_out: wp.array[float],  # (N,) upright (1 - 2 (x^2 + y^2) - 1) of the pelvis quaternion
    reward_out: wp.array[float],  # (N,) the plan reward plus the four terms (at least 0 with only_positive)
):
    """Launch dim N: see the module docstring."""
    w = wp.tid()
    power = float(0.0)
    rate = float(0.0)
    excess = float(0.0)
    for j in range(kp.shape[0]):
        q = qpos_in[w, 7 + j]
        qd = qvel_in[w, 6 + j]
        tau = kp[j] * (ctrl_in[w, j] - q) - kd[j] * qd
        power += wp.abs(tau * qd)
        da = action_in[w, j] - last_action_in[w, j]
        rate += da * da
        excess += wp.max(wp.abs(q - joint_mid[j]) / joint_half[j] - joint_limit_frac, 0.0)
    p = xquat_in[w, pelvis_body]
    up = 1.0 - 2.0 * (p[1] * p[1] + p[2] * p[2])  # the pelvis z axis . world z
    e = -energy * power
    ar = -action_rate * rate
    jl = -joint_limit * excess
    u = upright * (up - 1.0)
    energy_out[w] = e
    action_rate_out[w] = ar
    joint_limit_out[w] = jl
    upright_out[w] = u
    total = plan_reward_in[w] + (((e + ar) + jl) + u)
    reward_out[w] = wp.where(only_positive, wp.max(total, 0.0), total)
