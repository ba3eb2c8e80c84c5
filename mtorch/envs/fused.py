"""The whole environment step as one numba kernel per scenario (``env.fused_kernel=true``).

:func:`~mtorch.envs.transport.transition` followed by :func:`~mtorch.envs.transport.observe`
streams every ``[B, N, M]`` array through memory once per operation, about 600 operations a
step (docs/speed.md). Here one compiled loop over the scenarios, run in parallel threads, does a
scenario's whole period (gates, the priority sub-steps, the selection, the physics sub-steps, the
bookkeeping and the next observation) while its few hundred numbers stay in cache. It computes
the same formulas in the same float32 arithmetic as the torch kernels, but sums in another order
and rounds its lengths once in float64, so results agree to float tolerance, not bit for bit
(tests/test_env.py compares the two). CPU only; numba compiles it once and caches it on disk.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
import torch
from numba import njit, prange

from mtorch.envs.transport import _CONTACT_EPS

if "NUMBA_THREADING_LAYER" not in os.environ:
    # OpenMP first: numba then shares torch's libgomp and its threads (numba's own workqueue
    # pool has to wait out the OpenMP threads that spin after every torch op: 3 ms a step)
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

F32 = np.float32
CHUNK = 64
"""Scenarios per parallel task: its scratch is allocated once for all of them."""


@njit(cache=True, error_model="numpy")
def _length(x, y):
    # rounded once from float64: the value torch.hypot gives in float32
    return F32(math.sqrt(np.float64(x) * np.float64(x) + np.float64(y) * np.float64(y)))


@njit(cache=True, error_model="numpy")
def _unit(x):
    """x clipped to [0, 1], as the env clips priority actions."""
    return min(max(x, F32(0)), F32(1))


@njit(cache=True, error_model="numpy")
def _k_smallest(distance, k, index, valid):
    """k passes of a first-index minimum over ``distance`` (destroyed): index, valid [k]."""
    for slot in range(k):
        best, arg = np.inf, 0
        for q in range(distance.shape[0]):
            if distance[q] < best:
                best, arg = distance[q], q
        if best < np.inf:
            index[slot], valid[slot] = arg, True
            distance[arg] = np.inf
        else:
            index[slot], valid[slot] = 0, False


@njit(cache=True, error_model="numpy")
def _observe_one(
    b,
    robot_pos,
    object_pos,
    object_vel,
    goals,
    phi,
    object_index,
    object_valid,
    observe_priorities,
    robot_index,
    robot_valid,
    distance,
    out,
):
    """Robot observations of scenario ``b`` into ``out[b]`` ([N, obs_dim]), the layout of
    :func:`~mtorch.envs.transport.observe`; robot_index, robot_valid [K], distance [N] scratch."""
    n, k = robot_pos.shape[1], object_index.shape[2]
    for i in range(n):
        xi, yi = robot_pos[b, i, 0], robot_pos[b, i, 1]
        for j in range(n):
            dx, dy = robot_pos[b, j, 0] - xi, robot_pos[b, j, 1] - yi
            distance[j] = np.inf if j == i else dx * dx + dy * dy
        _k_smallest(distance[:n], k, robot_index, robot_valid)
        o = out[b, i]
        o[0], o[1] = xi, yi
        c = 2
        if observe_priorities:
            for s in range(k):
                o[c + s] = phi[b, i, object_index[b, i, s]] if object_valid[b, i, s] else F32(0)
            c += k
        for s in range(k):
            ok = robot_valid[s]
            j = robot_index[s]
            o[c + 2 * s] = robot_pos[b, j, 0] - xi if ok else F32(0)
            o[c + 2 * s + 1] = robot_pos[b, j, 1] - yi if ok else F32(0)
        c += 2 * k
        if observe_priorities:
            for r in range(k):
                for s in range(k):
                    ok = robot_valid[r] and object_valid[b, i, s]
                    j, obj = robot_index[r], object_index[b, i, s]
                    o[c + r * k + s] = phi[b, j, obj] if ok else F32(0)
            c += k * k
        for s in range(k):
            o[c + s] = F32(1) if robot_valid[s] else F32(0)
        c += k
        for s in range(k):
            ok, obj = object_valid[b, i, s], object_index[b, i, s]
            o[c + 2 * s] = object_pos[b, obj, 0] - xi if ok else F32(0)
            o[c + 2 * s + 1] = object_pos[b, obj, 1] - yi if ok else F32(0)
            o[c + 2 * k + 2 * s] = object_vel[b, obj, 0] if ok else F32(0)
            o[c + 2 * k + 2 * s + 1] = object_vel[b, obj, 1] if ok else F32(0)
            o[c + 4 * k + 2 * s] = goals[obj, 0] - xi if ok else F32(0)
            o[c + 4 * k + 2 * s + 1] = goals[obj, 1] - yi if ok else F32(0)
            o[c + 6 * k + s] = F32(1) if ok else F32(0)


@njit(parallel=True, cache=True, error_model="numpy")
def _observe(
    robot_pos,
    object_pos,
    object_vel,
    goals,
    phi,
    object_index,
    object_valid,
    observe_priorities,
    out,
):
    b_all, n, k = robot_pos.shape[0], robot_pos.shape[1], object_index.shape[2]
    for chunk in prange((b_all + CHUNK - 1) // CHUNK):
        rows, flags, distance = np.empty(k, np.int64), np.empty(k, np.bool_), np.empty(n, F32)
        for b in range(chunk * CHUNK, min(b_all, (chunk + 1) * CHUNK)):
            _observe_one(
                b,
                robot_pos,
                object_pos,
                object_vel,
                goals,
                phi,
                object_index,
                object_valid,
                observe_priorities,
                rows,
                flags,
                distance,
                out,
            )


@njit(parallel=True, cache=True, error_model="numpy")
def _step(
    # the state before the step
    robot_pos,
    object_pos,
    mass,
    delivered,
    moved,
    phi,
    selection,
    stuck_time,
    object_index,
    object_valid,
    goals,
    # the action: priorities (c, α, β) [B, N, K + 2], or object indices [B, N] in "select" mode
    action,
    chosen,
    priority_mode,
    # the task
    gain,
    substeps,
    global_comm,
    priority_dynamics,
    observe_priorities,
    capacity,
    robot_step,
    object_step,
    contact_radius,
    reach,
    tolerance,
    period,
    # the state after the step, and the observation
    new_robot_pos,
    new_object_pos,
    new_delivered,
    new_vel,
    new_moved,
    new_phi,
    new_selection,
    sends,
    listens,
    new_stuck,
    new_index,
    new_valid,
    r1,
    r2,
    n_moving,
    observation,
):
    b_all, n, m = phi.shape
    k = object_index.shape[2]
    for chunk in prange((b_all + CHUNK - 1) // CHUNK):
        # scratch of one scenario (a few hundred bytes), allocated once per chunk
        keep, drive = np.empty((n, k), np.float32), np.empty((n, k), np.float32)
        keep_row, old = np.empty(n, np.float32), np.empty(k, np.float32)
        sender = np.empty(n, np.int64)
        listen = np.empty(n, np.float32)
        hears = np.empty(n, np.bool_)
        broadcast = np.empty(m, np.float32)
        tx, ty = np.empty(n, np.float32), np.empty(n, np.float32)
        goal_distance = np.empty(m, np.float32)
        crew = np.empty(m, np.float32)
        move_x, move_y = np.empty(m, np.float32), np.empty(m, np.float32)
        distance = np.empty(max(n, m), np.float32)
        rows = np.empty(k, np.int64)
        flags = np.empty(k, np.bool_)
        for b in range(chunk * CHUNK, min(b_all, (chunk + 1) * CHUNK)):
            p = new_phi[b]
            for i in range(n):  # (explicit loops: numba's slice copies are slower)
                for l in range(m):
                    p[i, l] = phi[b, i, l]
            if priority_mode:
                # gates: d_i, σ_i, both closed while i's selected object moves
                d_sum, senders = F32(0), 0
                for i in range(n):
                    idle = not moved[b, selection[b, i]]
                    sends[b, i] = _unit(action[b, i, k]) > 0.5 and idle
                    listens[b, i] = _unit(action[b, i, k + 1]) > 0.5 and idle and global_comm
                    if sends[b, i]:
                        sender[senders] = i
                        senders += 1
                        d_sum += F32(1)
                    listen[i] = gain if listens[b, i] else F32(0)
                # one Euler sub-step is φ ← keep·φ + drive + listen·Σ_j d_j φ_j, where keep and
                # drive differ from keep_row and 0 only at i's K objects (kept per slot), and
                # without the dynamics φ jumps to c there instead
                hearing = False
                for i in range(n):
                    keep_row[i] = F32(1) - listen[i] * d_sum
                    hears[i] = listens[b, i] and d_sum > 0
                    hearing = hearing or hears[i]
                    for s in range(k):
                        if object_valid[b, i, s]:
                            c = _unit(action[b, i, s])
                            if priority_dynamics:
                                keep[i, s] = F32(1) - gain - listen[i] * d_sum
                                drive[i, s] = gain * c
                            else:
                                p[i, object_index[b, i, s]] = c
                # Only a robot that hears a broadcast (it listens and someone sends) updates its
                # whole row; the others' priorities change only at their K objects, and only
                # with the dynamics: elsewhere keep = 1 and drive = 0 leave them bit for bit.
                for _ in range(substeps):
                    if hearing:
                        for l in range(m):
                            total = F32(0)
                            for j in range(senders):
                                total += p[sender[j], l]
                            broadcast[l] = total
                    for i in range(n):
                        pulled = priority_dynamics and not hears[i]
                        if hears[i]:
                            if priority_dynamics:  # the K objects' own update needs their φ
                                for s in range(k):
                                    old[s] = p[i, object_index[b, i, s]]
                            for l in range(m):
                                v = keep_row[i] * p[i, l] + listen[i] * broadcast[l]
                                p[i, l] = min(max(v, F32(0)), F32(1))
                            pulled = priority_dynamics
                        for s in range(k):
                            if pulled and object_valid[b, i, s]:
                                l = object_index[b, i, s]
                                v = drive[i, s] + keep[i, s] * (old[s] if hears[i] else p[i, l])
                                if hears[i]:
                                    v += listen[i] * broadcast[l]
                                p[i, l] = min(max(v, F32(0)), F32(1))
                # l*_i: the undelivered object of highest priority, ties to the lowest index
                for i in range(n):
                    best, arg = F32(-2), 0
                    for l in range(m):
                        v = F32(-1) if delivered[b, l] else p[i, l]
                        if v > best:
                            best, arg = v, l
                    new_selection[b, i] = arg
            else:
                for i in range(n):
                    new_selection[b, i] = chosen[b, i]
                    sends[b, i], listens[b, i] = False, False
            sel = new_selection[b]
            # the physics over one period (transport.physics_period)
            rp, op, done = new_robot_pos[b], new_object_pos[b], new_delivered[b]
            for i in range(n):
                rp[i, 0], rp[i, 1] = robot_pos[b, i, 0], robot_pos[b, i, 1]
            for l in range(m):
                op[l, 0], op[l, 1], done[l] = (
                    object_pos[b, l, 0],
                    object_pos[b, l, 1],
                    delivered[b, l],
                )
            for i in range(n):
                tx[i], ty[i] = op[sel[i], 0], op[sel[i], 1]
            for _ in range(substeps):
                for l in range(m):
                    goal_distance[l] = _length(goals[l, 0] - op[l, 0], goals[l, 1] - op[l, 1])
                    if goal_distance[l] < tolerance:
                        done[l] = True
                    crew[l] = F32(0)
                for i in range(n):
                    distance[i] = _length(tx[i] - rp[i, 0], ty[i] - rp[i, 1])
                    if distance[i] <= reach:
                        crew[sel[i]] += F32(1)
                for l in range(m):
                    move_x[l], move_y[l] = F32(0), F32(0)
                    if crew[l] >= mass[b, l] / capacity - F32(1e-6) and not done[l]:
                        gd = goal_distance[l]
                        scale = min(gd, object_step) / max(gd, F32(1e-9))
                        move_x[l] = (goals[l, 0] - op[l, 0]) * scale
                        move_y[l] = (goals[l, 1] - op[l, 1]) * scale
                        op[l, 0] += move_x[l]
                        op[l, 1] += move_y[l]
                for i in range(n):
                    carry_x, carry_y = move_x[sel[i]], move_y[sel[i]]
                    dx, dy = tx[i] - rp[i, 0], ty[i] - rp[i, 1]
                    tx[i] += carry_x
                    ty[i] += carry_y
                    if distance[i] <= reach:  # carried along, or a zero move
                        rp[i, 0] += carry_x
                        rp[i, 1] += carry_y
                    else:
                        walk = min(max(distance[i] - contact_radius, F32(0)), robot_step)
                        walk = walk / max(distance[i], F32(1e-9))
                        rp[i, 0] += dx * walk
                        rp[i, 1] += dy * walk
            # bookkeeping (transport.transition)
            newly, speed, moving_count = 0, F32(0), 0
            for l in range(m):
                if _length(goals[l, 0] - op[l, 0], goals[l, 1] - op[l, 1]) < tolerance:
                    done[l] = True
                vx = (op[l, 0] - object_pos[b, l, 0]) / period
                vy = (op[l, 1] - object_pos[b, l, 1]) / period
                new_vel[b, l, 0], new_vel[b, l, 1] = vx, vy
                new_moved[b, l] = vx != 0 or vy != 0
                newly += 1 if done[l] and not delivered[b, l] else 0
                if new_moved[b, l]:
                    moving_count += 1
                    speed += _length(vx, vy)
            for i in range(n):
                obj = sel[i]
                at = _length(op[obj, 0] - rp[i, 0], op[obj, 1] - rp[i, 1]) <= reach
                stuck = at and not new_moved[b, obj] and not done[obj]
                new_stuck[b, i] = stuck_time[b, i] + period if stuck else F32(0)
                for l in range(m):
                    if done[l]:
                        p[i, l] = F32(0)
                        distance[l] = np.inf
                    else:
                        dx, dy = op[l, 0] - rp[i, 0], op[l, 1] - rp[i, 1]
                        distance[l] = dx * dx + dy * dy
                _k_smallest(distance[:m], k, rows, flags)
                for s in range(k):
                    new_index[b, i, s], new_valid[b, i, s] = rows[s], flags[s]
            r1[b], r2[b], n_moving[b] = F32(newly), speed, F32(moving_count)
            _observe_one(
                b,
                new_robot_pos,
                new_object_pos,
                new_vel,
                goals,
                new_phi,
                new_index,
                new_valid,
                observe_priorities,
                rows,
                flags,
                distance,
                observation,
            )


def _threads() -> None:
    """numba's threads for the next kernel: as many as torch's."""
    threads = torch.get_num_threads()
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    if torch.get_num_threads() != threads:  # launching a shared OpenMP pool resets its count
        torch.set_num_threads(threads)


def observe_state(state: dict[str, torch.Tensor], goals: torch.Tensor, cfg) -> torch.Tensor:
    """:func:`mtorch.envs.transport.observe_state` by the fused kernel. Returns [B, N, obs_dim]."""
    robot_pos = state["robot_pos"]
    out = robot_pos.new_empty(*robot_pos.shape[:2], cfg.obs_dim)
    _threads()
    _observe(
        *(state[key].contiguous().numpy() for key in ("robot_pos", "object_pos", "object_vel")),
        goals.numpy(),
        *(state[key].contiguous().numpy() for key in ("phi", "object_index", "object_valid")),
        cfg.observe_priorities,
        out.numpy(),
    )
    return out


STATE_KEYS = ("robot_pos", "object_pos", "mass", "delivered", "moved", "phi", "selection")
STATE_KEYS += ("stuck_time", "object_index", "object_valid")


def transition(
    state: dict[str, torch.Tensor], action: torch.Tensor, goals: torch.Tensor, cfg
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """:func:`mtorch.envs.transport.transition` and the next state's observation, by one kernel.
    Takes the same checked and clipped ``action``; returns the next state and [B, N, obs_dim]."""
    b, n = state["selection"].shape
    m, k = cfg.n_objects, cfg.n_neighbours
    priority_mode = cfg.action_mode == "priority"
    empty = torch.empty
    new = {
        "robot_pos": empty(b, n, 2),
        "object_pos": empty(b, m, 2),
        "mass": state["mass"],
        "delivered": empty(b, m, dtype=torch.bool),
        "object_vel": empty(b, m, 2),
        "moved": empty(b, m, dtype=torch.bool),
        "phi": empty(b, n, m),
        "selection": empty(b, n, dtype=torch.int64),
        "sends": empty(b, n, dtype=torch.bool),
        "listens": empty(b, n, dtype=torch.bool),
        "stuck_time": empty(b, n),
        "object_index": empty(b, n, k, dtype=torch.int64),
        "object_valid": empty(b, n, k, dtype=torch.bool),
        "steps": state["steps"] + 1,
        "r1": empty(b),
        "r2": empty(b),
        "n_moving": empty(b),
    }
    observation = empty(b, n, cfg.obs_dim)
    action = action.contiguous().numpy()
    if priority_mode:  # the other argument is an unused placeholder of the right type
        priorities, chosen = action, np.zeros((1, 1), np.int64)
    else:
        priorities, chosen = np.zeros((1, 1, 1), np.float32), action.reshape(b, n)
    dt = cfg.period / cfg.substeps
    _threads()
    _step(
        *(state[key].contiguous().numpy() for key in STATE_KEYS),
        goals.numpy(),
        priorities,
        chosen,
        priority_mode,
        F32(cfg.k_phi * dt),
        cfg.substeps,
        cfg.global_comm,
        cfg.priority_dynamics,
        cfg.observe_priorities,
        F32(cfg.capacity),
        F32(cfg.robot_speed * dt),
        F32(cfg.object_speed * dt),
        F32(cfg.contact_radius),
        F32(cfg.contact_radius + _CONTACT_EPS),
        F32(cfg.delivery_tolerance),
        F32(cfg.period),
        *(new[key].numpy() for key in ("robot_pos", "object_pos", "delivered", "object_vel")),
        *(new[key].numpy() for key in ("moved", "phi", "selection", "sends", "listens")),
        *(new[key].numpy() for key in ("stuck_time", "object_index", "object_valid")),
        *(new[key].numpy() for key in ("r1", "r2", "n_moving")),
        observation.numpy(),
    )
    return new, observation
