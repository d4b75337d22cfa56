"""One control step of the plan state machine in a Warp kernel: the counterpart of the env's step glue around
``alas.envs.longhorizon.Plan.advance`` and ``StepOutcome.reward`` (torch, the reference), same rules (see
``longhorizon``'s module docstring). Times are seconds of episode time, rewards per control step.
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def plan_step(
    # Plan constants:
    skill_ids: wp.array[wp.int64],  # (K,) skill id of each subtask
    skill_col: wp.array[wp.int64],  # (len(SKILLS),) column of each skill in the skill result stacks
    last_trained: wp.array[wp.bool],  # (K,) a training success there completes the attempt
    subtask_time: wp.array[float],  # (K,) s, time limit of each non-Follow subtask
    follow_skill: int,
    carry_skill: int,
    follow_slack: float,  # s past a Follow path's duration
    training: bool,
    dt: float,  # s per control step
    episode_s: float,  # s per episode
    max_episode_length: int,  # control steps per episode (rsl_rl's time limit)
    task: float,  # reward weight of the progress (k + r_k) / K
    alive: float,  # reward per step
    subtask_bonus: float,  # reward when a subtask succeeds
    completion_pay: float,  # reward when the plan completes: completion_bonus + (task + alive) / (1 - gamma)
    # Step inputs:
    skill_reward_in: wp.array2d[float],  # (N, S) each plan skill's reward in [0, 1]
    skill_success_in: wp.array2d[wp.bool],  # (N, S) each plan skill's success test
    skill_fail_in: wp.array2d[wp.bool],  # (N, S) each plan skill's failure test
    fall_in: wp.array[wp.bool],  # (N,) a fall or an unstable world this step
    grasped_in: wp.array[wp.bool],  # (N,) the box was grasped in this subtask
    episode_steps_in: wp.array[wp.int64],  # (N,) control steps since the episode started (the plan's clock)
    episode_length_in: wp.array[wp.int64],  # (N,) rsl_rl's episode length counter
    path_duration_in: wp.array2d[float],  # (N, K) s
    box_in: wp.array2d[float],  # (N, nq) qpos; the box centre at box_qpos
    box_qpos: int,
    # Plan state, in place:
    k_io: wp.array[wp.int64],  # (N,) current subtask (K once complete)
    outcome_io: wp.array2d[float],  # (N, K) in {0, 0.5, 1}
    success_time_io: wp.array2d[float],  # (N, K) s (NaN: not succeeded)
    sub_t0_io: wp.array[float],  # (N,) s, episode time at which the current subtask started
    box_start_io: wp.array[wp.vec3],  # (N,) m, the box centre when the current subtask started
    # Out:
    skill_out: wp.array[wp.int64],  # (N,) skill id of the subtask at the start of the step
    k_before_out: wp.array[wp.int64],  # (N,)
    advanced_out: wp.array[wp.bool],  # (N,) the current subtask succeeded
    completed_out: wp.array[wp.bool],  # (N,) the plan (or the trained part of it) completed
    failed_out: wp.array[wp.bool],  # (N,) fall, skill failure or subtask time-out
    time_out_out: wp.array[wp.bool],  # (N,) the plan's episode time ran out
    done_out: wp.array[wp.bool],  # (N,) the attempt ended (completed, failed or timed out)
    subtask_ended_out: wp.array[wp.bool],  # (N,) a subtask ended (success or failure)
    started_out: wp.array[wp.bool],  # (N,) the next subtask starts now (advanced, not done)
    reward_out: wp.array[float],  # (N,) the plan reward (regularisers not included)
    dones_out: wp.array[wp.bool],  # (N,) done, or rsl_rl's time limit reached
    time_outs_out: wp.array[wp.bool],  # (N,) time-outs that PPO bootstraps
):
    """Launch dim N: pick the current skill's reward / success / failure, advance the plan, pay the plan reward and
    start the next subtask's clock and box start where a subtask succeeded without ending the attempt."""
    w = wp.tid()
    nk = skill_ids.shape[0]
    k0 = int(k_io[w])
    kc = wp.min(k0, nk - 1)
    skill = int(skill_ids[kc])
    col = int(skill_col[skill])
    r_skill = skill_reward_in[w, col]
    ep_time = float(episode_steps_in[w]) * dt
    sub_t = ep_time - sub_t0_io[w]
    limit = subtask_time[kc]
    if skill == follow_skill:
        limit = path_duration_in[w, kc] + follow_slack
    active = k0 < nk
    succ = skill_success_in[w, col] and active
    timeout_sub = sub_t > limit and active and not succ
    failed = (skill_fail_in[w, col] or fall_in[w] or timeout_sub) and active and not succ
    ended = failed or (ep_time >= episode_s and active and not succ)
    half = ended and grasped_in[w] and skill == carry_skill
    out_k = outcome_io[w, kc]
    if half:
        out_k = 0.5
    if succ:
        out_k = 1.0
        success_time_io[w, kc] = ep_time
    outcome_io[w, kc] = out_k
    k = k0
    if succ:
        k = k0 + 1
    k_io[w] = wp.int64(k)
    completed = succ and (k == nk or (training and last_trained[kc]))
    time_out = ep_time >= episode_s and not completed and not failed
    done = completed or failed or time_out
    progress = (float(k0) + r_skill) / float(nk)
    reward = task * progress + alive + subtask_bonus * wp.where(succ, 1.0, 0.0)
    reward = reward + completion_pay * wp.where(completed, 1.0, 0.0)
    started = succ and not done
    if started:
        sub_t0_io[w] = ep_time
        box_start_io[w] = wp.vec3(box_in[w, box_qpos], box_in[w, box_qpos + 1], box_in[w, box_qpos + 2])
    limit_hit = episode_length_in[w] >= wp.int64(max_episode_length)
    skill_out[w] = wp.int64(skill)
    k_before_out[w] = wp.int64(k0)
    advanced_out[w] = succ
    completed_out[w] = completed
    failed_out[w] = failed
    time_out_out[w] = time_out
    done_out[w] = done
    subtask_ended_out[w] = succ or failed
    started_out[w] = started
    reward_out[w] = reward
    dones_out[w] = done or limit_hit
    time_outs_out[w] = time_out or (limit_hit and not done)
