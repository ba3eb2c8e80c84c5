"""The whole environment step as one numba kernel (``env.fused_kernel=true``).

:func:`~mtorch.envs.transport.transition` followed by :func:`~mtorch.envs.transport.observe`
streams every ``[B, N, M]`` array through memory once per operation, about 600 operations a
step (docs/speed.md). Here one compiled kernel, run in parallel threads over chunks of
``CHUNK`` scenarios, does a chunk's whole period (gates, the priority sub-steps, the selection,
the physics sub-steps, the bookkeeping and the next observation) while its numbers stay in
cache. Inside a chunk every array is laid out scenario-last (``[..., CHUNK]``) and every
innermost loop runs over the chunk's scenarios without a branch, so that the compiler turns it
into vector instructions: each scenario's arithmetic is the same as the scalar one's, choices
are selects. It computes the same formulas in the same float32 arithmetic as the torch kernels,
but sums in another order and rounds its lengths once in float64, so results agree to float
tolerance, not bit for bit (tests/test_env.py compares the two). CPU only; numba compiles it
once and caches it on disk.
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
"""Scenarios per parallel task, the innermost (vector) dimension of its scratch arrays."""
INF = F32(np.inf)


@njit(cache=True, error_model="numpy")
def _length(x, y):
    # rounded once from float64: the value torch.hypot gives in float32
    return F32(math.sqrt(np.float64(x) * np.float64(x) + np.float64(y) * np.float64(y)))


@njit(cache=True, error_model="numpy")
def _clip(x):
    """x clipped to [0, 1], as the env clips priority actions and priorities."""
    return min(max(x, F32(0)), F32(1))


@njit(cache=True, error_model="numpy")
def _load(lo, w, source, target):
    """target[d, x, c] = source[lo + c, x, d]: a chunk of [B, X, 2] positions, scenario-last."""
    for c in range(w):
        for x in range(source.shape[1]):
            target[0, x, c], target[1, x, c] = source[lo + c, x, 0], source[lo + c, x, 1]


@njit(cache=True, error_model="numpy")
def _store(lo, w, source, target):
    """target[lo + c, x, d] = source[d, x, c]: the inverse of :func:`_load`."""
    for c in range(w):
        for x in range(source.shape[1]):
            target[lo + c, x, 0], target[lo + c, x, 1] = source[0, x, c], source[1, x, c]


@njit(cache=True, error_model="numpy")
def _load_rows(lo, w, source, target):
    """target[x, y, c] = source[lo + c, x, y]: a chunk of [B, X, Y] rows, scenario-last."""
    for c in range(w):
        for x in range(source.shape[1]):
            for y in range(source.shape[2]):
                target[x, y, c] = source[lo + c, x, y]


@njit(cache=True, error_model="numpy")
def _store_rows(lo, w, source, target):
    """target[lo + c, x, y] = source[x, y, c]: the inverse of :func:`_load_rows`."""
    for c in range(w):
        for x in range(source.shape[0]):
            for y in range(source.shape[1]):
                target[lo + c, x, y] = source[x, y, c]


@njit(cache=True, error_model="numpy")
def _k_smallest(w, distance, index, valid, best):
    """k passes of a first-index minimum over ``distance`` [Q, CHUNK] (destroyed) in each of
    the first w scenarios: index, valid [k, CHUNK]; best [CHUNK] scratch."""
    for slot in range(index.shape[0]):
        for c in range(w):
            best[c], index[slot, c] = INF, 0
        for q in range(distance.shape[0]):
            for c in range(w):
                smaller = distance[q, c] < best[c]
                best[c] = distance[q, c] if smaller else best[c]
                index[slot, c] = q if smaller else index[slot, c]
        for c in range(w):
            valid[slot, c] = best[c] < INF
        for q in range(distance.shape[0]):
            for c in range(w):
                distance[q, c] = INF if q == index[slot, c] else distance[q, c]


@njit(cache=True, error_model="numpy")
def _observe_chunk(lo, w, arrays, goals, observe_priorities, scratch, out):
    """Robot observations of scenarios lo … lo + w - 1 into ``out`` ([B, N, obs_dim]), the
    layout of :func:`~mtorch.envs.transport.observe`, from a chunk's scenario-last arrays
    ``arrays`` = (robot [2, N, C], objects and velocity [2, M, C], p [N, M, C], object_index and
    object_valid [N, K, C]); ``scratch`` = (robot_index, robot_valid [K, C], distance [N, C],
    best [C])."""
    robot, objects, velocity, p, object_index, object_valid = arrays
    robot_index, robot_valid, distance, best = scratch
    n, k = robot.shape[1], object_index.shape[1]
    zero, one = F32(0), F32(1)
    for i in range(n):
        for j in range(n):
            for c in range(w):
                dx, dy = robot[0, j, c] - robot[0, i, c], robot[1, j, c] - robot[1, i, c]
                distance[j, c] = INF if j == i else dx * dx + dy * dy
        _k_smallest(w, distance, robot_index, robot_valid, best)
        for c in range(w):
            o = out[lo + c, i]
            xi, yi = robot[0, i, c], robot[1, i, c]
            o[0], o[1] = xi, yi
            f = 2
            if observe_priorities:
                for s in range(k):
                    ok, obj = object_valid[i, s, c], object_index[i, s, c]
                    o[f + s] = p[i, obj, c] if ok else zero
                f += k
            for s in range(k):
                ok, j = robot_valid[s, c], robot_index[s, c]
                o[f + 2 * s] = robot[0, j, c] - xi if ok else zero
                o[f + 2 * s + 1] = robot[1, j, c] - yi if ok else zero
            f += 2 * k
            if observe_priorities:
                for r in range(k):
                    j = robot_index[r, c]
                    for s in range(k):
                        ok = robot_valid[r, c] and object_valid[i, s, c]
                        o[f + r * k + s] = p[j, object_index[i, s, c], c] if ok else zero
                f += k * k
            for s in range(k):
                o[f + s] = one if robot_valid[s, c] else zero
            f += k
            for s in range(k):
                ok, obj = object_valid[i, s, c], object_index[i, s, c]
                o[f + 2 * s] = objects[0, obj, c] - xi if ok else zero
                o[f + 2 * s + 1] = objects[1, obj, c] - yi if ok else zero
                o[f + 2 * k + 2 * s] = velocity[0, obj, c] if ok else zero
                o[f + 2 * k + 2 * s + 1] = velocity[1, obj, c] if ok else zero
                o[f + 4 * k + 2 * s] = goals[obj, 0] - xi if ok else zero
                o[f + 4 * k + 2 * s + 1] = goals[obj, 1] - yi if ok else zero
                o[f + 6 * k + s] = one if ok else zero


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
    b_all, n, m = phi.shape
    k = object_index.shape[2]
    for chunk in prange((b_all + CHUNK - 1) // CHUNK):
        lo = chunk * CHUNK
        w = min(b_all - lo, CHUNK)
        robot, objects = np.empty((2, n, CHUNK), F32), np.empty((2, m, CHUNK), F32)
        velocity, p = np.empty((2, m, CHUNK), F32), np.empty((n, m, CHUNK), F32)
        index, valid = np.empty((n, k, CHUNK), np.int64), np.empty((n, k, CHUNK), np.bool_)
        _load(lo, w, robot_pos, robot)
        _load(lo, w, object_pos, objects)
        _load(lo, w, object_vel, velocity)
        _load_rows(lo, w, phi, p)
        _load_rows(lo, w, object_index, index)
        _load_rows(lo, w, object_valid, valid)
        scratch = (
            np.empty((k, CHUNK), np.int64),
            np.empty((k, CHUNK), np.bool_),
            np.empty((n, CHUNK), F32),
            np.empty(CHUNK, F32),
        )
        chunk_arrays = (robot, objects, velocity, p, index, valid)
        _observe_chunk(lo, w, chunk_arrays, goals, observe_priorities, scratch, out)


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
    zero, one = F32(0), F32(1)
    for chunk in prange((b_all + CHUNK - 1) // CHUNK):
        lo = chunk * CHUNK
        w = min(b_all - lo, CHUNK)
        # the chunk's state, scenario-last
        robot, target = np.empty((2, n, CHUNK), F32), np.empty((2, n, CHUNK), F32)
        start, objects = np.empty((2, m, CHUNK), F32), np.empty((2, m, CHUNK), F32)
        velocity, move = np.empty((2, m, CHUNK), F32), np.empty((2, m, CHUNK), F32)
        p = np.empty((n, m, CHUNK), F32)
        index, valid = np.empty((n, k, CHUNK), np.int64), np.empty((n, k, CHUNK), np.bool_)
        sel = np.empty((n, CHUNK), np.int64)
        done, was_done = np.empty((m, CHUNK), np.bool_), np.empty((m, CHUNK), np.bool_)
        needed = np.empty((m, CHUNK), F32)  # robots an object needs: mass / capacity
        # scratch
        send, hears = np.empty((n, CHUNK), np.bool_), np.empty((n, CHUNK), np.bool_)
        listen, keep_row = np.empty((n, CHUNK), F32), np.empty((n, CHUNK), F32)
        keep, drive = np.empty((n, k, CHUNK), F32), np.empty((n, k, CHUNK), F32)
        broadcast, old = np.empty((m, CHUNK), F32), np.empty((k, CHUNK), F32)
        goal_distance, crew = np.empty((m, CHUNK), F32), np.empty((m, CHUNK), F32)
        distance = np.empty((max(n, m), CHUNK), F32)
        total, count, best = np.empty(CHUNK, F32), np.empty(CHUNK, F32), np.empty(CHUNK, F32)
        rows, flags = np.empty((k, CHUNK), np.int64), np.empty((k, CHUNK), np.bool_)

        _load(lo, w, robot_pos, robot)
        _load(lo, w, object_pos, start)
        _load_rows(lo, w, phi, p)
        _load_rows(lo, w, object_index, index)
        _load_rows(lo, w, object_valid, valid)
        for c in range(w):
            b = lo + c
            for i in range(n):
                sel[i, c] = selection[b, i]
            for l in range(m):
                objects[0, l, c], objects[1, l, c] = start[0, l, c], start[1, l, c]
                done[l, c] = was_done[l, c] = delivered[b, l]
                needed[l, c] = mass[b, l] / capacity - F32(1e-6)
        if priority_mode:
            # gates: d_i, σ_i, both closed while i's selected object moves
            for c in range(w):
                total[c] = zero  # Σ_j d_j
            for i in range(n):
                for c in range(w):
                    idle = not moved[lo + c, sel[i, c]]
                    send[i, c] = _clip(action[lo + c, i, k]) > 0.5 and idle
                    listening = _clip(action[lo + c, i, k + 1]) > 0.5 and idle and global_comm
                    sends[lo + c, i], listens[lo + c, i] = send[i, c], listening
                    total[c] = total[c] + one if send[i, c] else total[c]
                    listen[i, c] = gain if listening else zero
                    hears[i, c] = listening
            # one Euler sub-step is φ ← keep·φ + drive + listen·Σ_j d_j φ_j, where keep and
            # drive differ from keep_row and 0 only at i's K objects; without the dynamics φ
            # jumps to c there instead. Only a robot that hears a broadcast (it listens and
            # someone sends) updates its whole row: elsewhere φ stays bit for bit.
            for i in range(n):
                for c in range(w):
                    keep_row[i, c] = one - listen[i, c] * total[c]
                    hears[i, c] = hears[i, c] and total[c] > 0
                for s in range(k):
                    for c in range(w):
                        keep[i, s, c] = one - gain - listen[i, c] * total[c]
                        drive[i, s, c] = gain * _clip(action[lo + c, i, s])
                if not priority_dynamics:
                    for s in range(k):
                        for c in range(w):
                            l, jump = index[i, s, c], valid[i, s, c]
                            p[i, l, c] = _clip(action[lo + c, i, s]) if jump else p[i, l, c]
            for _ in range(substeps):
                for l in range(m):
                    for c in range(w):
                        broadcast[l, c] = zero
                    for j in range(n):
                        for c in range(w):
                            broadcast[l, c] += p[j, l, c] if send[j, c] else zero
                for i in range(n):
                    for s in range(k):  # the K objects' own update reads φ before the row's
                        for c in range(w):
                            old[s, c] = p[i, index[i, s, c], c]
                    for l in range(m):
                        for c in range(w):
                            pv = p[i, l, c]
                            mixed = _clip(keep_row[i, c] * pv + listen[i, c] * broadcast[l, c])
                            p[i, l, c] = mixed if hears[i, c] else pv
                    if priority_dynamics:
                        for s in range(k):
                            for c in range(w):
                                l = index[i, s, c]
                                v = drive[i, s, c] + keep[i, s, c] * old[s, c]
                                heard = v + listen[i, c] * broadcast[l, c]
                                v = heard if hears[i, c] else v
                                p[i, l, c] = _clip(v) if valid[i, s, c] else p[i, l, c]
            # l*_i: the undelivered object of highest priority, ties to the lowest index
            for i in range(n):
                for c in range(w):
                    best[c], sel[i, c] = F32(-2), 0
                for l in range(m):
                    for c in range(w):
                        v = F32(-1) if was_done[l, c] else p[i, l, c]
                        higher = v > best[c]
                        best[c] = v if higher else best[c]
                        sel[i, c] = l if higher else sel[i, c]
        else:
            for c in range(w):
                for i in range(n):
                    sel[i, c] = chosen[lo + c, i]
                    sends[lo + c, i], listens[lo + c, i] = False, False
        # the physics over one period (transport.physics_period)
        for i in range(n):
            for c in range(w):
                target[0, i, c], target[1, i, c] = (
                    objects[0, sel[i, c], c],
                    objects[1, sel[i, c], c],
                )
        for _ in range(substeps):
            for l in range(m):
                for c in range(w):
                    gd = _length(goals[l, 0] - objects[0, l, c], goals[l, 1] - objects[1, l, c])
                    goal_distance[l, c] = gd
                    done[l, c] = done[l, c] or gd < tolerance
                    crew[l, c] = zero
            for i in range(n):
                for c in range(w):
                    dx, dy = target[0, i, c] - robot[0, i, c], target[1, i, c] - robot[1, i, c]
                    distance[i, c] = _length(dx, dy)
                for c in range(w):  # a scatter: cheaper than N x M selects for large M
                    crew[sel[i, c], c] += one if distance[i, c] <= reach else zero
            for l in range(m):
                for c in range(w):
                    go = crew[l, c] >= needed[l, c] and not done[l, c]
                    gd = goal_distance[l, c]
                    scale = min(gd, object_step) / max(gd, F32(1e-9))
                    for d in range(2):
                        step = (goals[l, d] - objects[d, l, c]) * scale
                        move[d, l, c] = step if go else zero
                        objects[d, l, c] = objects[d, l, c] + step if go else objects[d, l, c]
            for i in range(n):
                for c in range(w):
                    r = distance[i, c]
                    walk = min(max(r - contact_radius, zero), robot_step) / max(r, F32(1e-9))
                    for d in range(2):
                        carry = move[d, sel[i, c], c]
                        offset = target[d, i, c] - robot[d, i, c]
                        target[d, i, c] += carry
                        robot[d, i, c] += carry if r <= reach else offset * walk
        # bookkeeping (transport.transition)
        for c in range(w):
            total[c], count[c], r1[lo + c] = zero, zero, zero  # speed, moving objects
        for l in range(m):
            for c in range(w):
                gd = _length(goals[l, 0] - objects[0, l, c], goals[l, 1] - objects[1, l, c])
                done[l, c] = done[l, c] or gd < tolerance
                vx = (objects[0, l, c] - start[0, l, c]) / period
                vy = (objects[1, l, c] - start[1, l, c]) / period
                velocity[0, l, c], velocity[1, l, c] = vx, vy
                moving = vx != 0 or vy != 0
                new_moved[lo + c, l] = moving
                r1[lo + c] += one if done[l, c] and not was_done[l, c] else zero
                count[c] += one if moving else zero
                total[c] += _length(vx, vy) if moving else zero
        for i in range(n):
            for c in range(w):
                obj = sel[i, c]
                dx, dy = objects[0, obj, c] - robot[0, i, c], objects[1, obj, c] - robot[1, i, c]
                stuck = _length(dx, dy) <= reach and not new_moved[lo + c, obj] and not done[obj, c]
                new_stuck[lo + c, i] = stuck_time[lo + c, i] + period if stuck else zero
            for l in range(m):
                for c in range(w):
                    dx, dy = objects[0, l, c] - robot[0, i, c], objects[1, l, c] - robot[1, i, c]
                    p[i, l, c] = zero if done[l, c] else p[i, l, c]
                    distance[l, c] = INF if done[l, c] else dx * dx + dy * dy
            _k_smallest(w, distance[:m], index[i], valid[i], best)
        _store(lo, w, robot, new_robot_pos)
        _store(lo, w, objects, new_object_pos)
        _store(lo, w, velocity, new_vel)
        _store_rows(lo, w, p, new_phi)
        _store_rows(lo, w, index, new_index)
        _store_rows(lo, w, valid, new_valid)
        for c in range(w):
            b = lo + c
            r2[b], n_moving[b] = total[c], count[c]
            for i in range(n):
                new_selection[b, i] = sel[i, c]
            for l in range(m):
                new_delivered[b, l] = done[l, c]
        chunk_arrays = (robot, objects, velocity, p, index, valid)
        scratch = (rows, flags, distance[:n], best)
        _observe_chunk(lo, w, chunk_arrays, goals, observe_priorities, scratch, observation)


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
