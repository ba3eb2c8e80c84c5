"""Cooperative transport with event-triggered priority sharing (SPEC §1–2).

``n_robots`` robots carry ``n_objects`` objects of unobserved mass (1 or 3 kg) to goals on a circle.
Every step (one 1 s selection period) each robot selects one object; an object moves towards its
goal while the robots in contact that selected it have enough load capacity. In ``"priority"`` mode
the action sets reference priorities ``c`` and the send/listen gates ``α, β`` of the priority
dynamics (SPEC §2) and the robot selects the object of highest priority; in ``"select"`` mode the
action is the selected object itself (for scripted policies). Every method of SPEC §3 is a choice
of :class:`TransportConfig` flags, never a code path of its own.

The environment is batched over ``num_envs`` independent scenarios. Keys and shapes (``B`` =
``num_envs``, ``N`` robots, ``M`` objects, ``K`` neighbours)::

    ("agents", "observation")   [B, N, obs_dim]  float   local observation o_i (SPEC §2)
    ("agents", "action")        [B, N, K + 2]    float   (c_1..c_K, α, β) in [0, 1]   ("priority")
                                [B, N, 1]        int64   selected object index          ("select")
    ("agents", "reward")        [B, N, 1]        float   shared reward r = R1 + λ R2 terms
    ("agents", "position")      [B, N, 2]        float   robot positions (m)
    ("agents", "phi")           [B, N, M]        float   priority vectors φ_i
    ("agents", "selection")     [B, N, 1]        int64   l*_i of the last period
    ("agents", "sends")         [B, N, 1]        bool    d_i of the last period
    ("agents", "listens")       [B, N, 1]        bool    σ_i of the last period
    ("agents", "stuck_time")    [B, N, 1]        float   s at a selected object that does not move
    ("objects", "position")     [B, M, 2]        float   object positions (m)
    ("objects", "velocity")     [B, M, 2]        float   mean velocity over the last period (m/s)
    ("objects", "mass")         [B, M, 1]        float   kg (never in the observation)
    ("objects", "delivered")    [B, M, 1]        bool
    ("info", "r1"), ("info", "r2"), ("info", "n_moving")  [B, 1]  the two reward terms, and the
                                                     number of objects that moved in the period
    "done", "terminated", "truncated"  [B, 1]  terminated when every object is delivered,
                                                truncated at ``horizon`` steps
    ("agents", "done"), ("agents", "terminated")  [B, N, 1]  the same, repeated per robot (as
                                                TorchRL's VMAS wrapper does) for multi-agent losses

Actions are checked once per step (:func:`check_action`): the key must be present, the shape
exactly the spec's, the values finite. In ``"priority"`` mode any floating dtype is accepted and
cast to float32, and values outside [0, 1] are clipped to [0, 1] (so a tanh policy widened past
the bounds reaches them); in ``"select"`` mode any integer dtype is accepted and cast to int64,
and every index must lie in [0, M − 1]. Calling ``step`` before ``reset`` is an error.

Without an explicit ``seed`` each environment draws a fresh one from the OS (``env.seed`` says
which), so two environments never share scenarios by accident. Observations are raw metres and
m/s; :func:`observation_scaling` (or ``env.scale_observation``) is the fixed affine map the
project's actor applies before its network.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

ACTION_MODES = ("priority", "select")
_CONTACT_EPS = 1e-5  # m; absorbs rounding when a robot stops exactly at the contact radius


@dataclass
class TransportConfig:
    """The task, its physics and the method variant. Defaults are the SPEC's training setting."""

    n_robots: int = 3
    """N, number of robots."""
    n_objects: int = 6
    """M, number of objects."""
    n_neighbours: int = 2
    """K, nearest other robots and nearest undelivered objects each robot observes."""
    heavy_prob: float = 0.5
    """P, probability that an object is heavy."""
    light_mass: float = 1.0
    """Mass of a light object (kg)."""
    heavy_mass: float = 3.0
    """Mass of a heavy object (kg)."""
    capacity: float = 1.0
    """Load capacity of one robot (kg)."""
    arena_low: float = 2.0
    """Lower corner of the square where robots and objects start (m)."""
    arena_high: float = 8.0
    """Upper corner of the square where robots and objects start (m)."""
    goal_center: list[float] = field(default_factory=lambda: [5.0, 5.0])
    """Centre of the circle the goals lie on (m)."""
    goal_radius: float = 4.0
    """Radius of that circle (m); goal l sits at angle 2πl/M."""
    robot_speed: float = 0.25
    """Speed of a robot travelling to its selected object (m/s)."""
    object_speed: float = 0.25
    """Speed of an object being carried to its goal (m/s)."""
    contact_radius: float = 0.2
    """Distance at which a robot is at its object and stops (m)."""
    delivery_tolerance: float = 0.05
    """δ: an object closer than this to its goal is delivered (m)."""
    period: float = 1.0
    """Selection period, the duration of one environment step (s)."""
    substeps: int = 10
    """Euler sub-steps per period, for the priorities and for the physics."""
    horizon: int = 150
    """Steps before the episode is truncated (150 in training, 600 in evaluation)."""
    k_phi: float = 0.2
    """Gain of the first-order priority dynamics (1/s)."""
    motion_weight: float = 0.25
    """λ, weight of the object-motion term R2 in the reward (s/m); see docs/design.md."""
    global_comm: bool = True
    """Robots may listen to broadcast priorities (σ can be 1). False gives Local."""
    observe_priorities: bool = True
    """Priorities (own and neighbours') are part of the observation. False gives No-com."""
    priority_dynamics: bool = True
    """First-order lag towards c. False sets φ = c on the K objects at once (No-dynamics)."""
    action_mode: str = "priority"
    """"priority": action is (c, α, β). "select": action is the object index (scripted)."""
    compile_kernels: bool = False
    """torch.compile (inductor) the observation kernel, the one kernel it speeds up on CPU
    (docs/speed.md): bit-identical results, a one-off compile per shape; eager if that fails."""
    fused_kernel: bool = False
    """Run each step as one numba kernel, vectorised across scenarios (mtorch/envs/fused.py), CPU
    only: the same model to float tolerance (another summation order), several times faster
    (docs/speed.md). numba compiles it on first use (about half a minute), then loads it from
    its disk cache."""

    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            _require(
                _is_real(value) and math.isfinite(value), name, value, "must be a finite number"
            )
        positive = ("light_mass", "heavy_mass", "capacity", "robot_speed", "object_speed")
        positive += ("delivery_tolerance", "period", "goal_radius")
        for name in positive:
            _require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")
        for name in ("n_robots", "n_objects", "n_neighbours", "substeps", "horizon"):
            value = getattr(self, name)
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 1
            _require(ok, name, value, "must be an integer >= 1")
        _require(0.0 <= self.heavy_prob <= 1.0, "heavy_prob", self.heavy_prob, "must be in [0, 1]")
        for name in ("contact_radius", "k_phi", "motion_weight"):
            _require(getattr(self, name) >= 0, name, getattr(self, name), "must be >= 0")
        _require(
            self.light_mass <= self.heavy_mass,
            "light_mass",
            self.light_mass,
            f"must not exceed heavy_mass={self.heavy_mass}",
        )
        _require(
            self.arena_low < self.arena_high,
            "arena_high",
            self.arena_high,
            f"must exceed arena_low={self.arena_low}",
        )
        center = list(self.goal_center)
        ok = len(center) == 2 and all(_is_real(v) and math.isfinite(v) for v in center)
        _require(ok, "goal_center", self.goal_center, "must be [x, y] of finite numbers")
        flags = ("global_comm", "observe_priorities", "priority_dynamics", "compile_kernels")
        for name in (*flags, "fused_kernel"):
            value = getattr(self, name)
            _require(isinstance(value, bool), name, value, "must be true or false")
        _require(
            not (self.compile_kernels and self.fused_kernel),
            "compile_kernels",
            self.compile_kernels,
            "has no effect with fused_kernel=true, which replaces every torch kernel: set one",
        )
        _require(
            self.action_mode in ACTION_MODES,
            "action_mode",
            self.action_mode,
            f"must be one of {ACTION_MODES}",
        )
        # Explicit Euler on the priority ODE stays a convex combination (so inside [0, 1] and
        # free of oscillation) only while the largest rate times the sub-step is at most 1.
        rate = self.k_phi * (1 + self.n_robots) * self.dt
        _require(
            rate <= 1.0,
            "substeps",
            self.substeps,
            f"is too few: k_phi*(1+n_robots)*period/substeps = {rate:.3f} > 1",
        )

    @property
    def dt(self) -> float:
        """Length of one sub-step (s)."""
        return self.period / self.substeps

    @property
    def obs_dim(self) -> int:
        """Size of o_i; depends on K and the variant only, so one actor runs any N and M."""
        return max(part.stop for part in observation_layout(self).values())

    @property
    def action_dim(self) -> int:
        """Width of the action: (c_1..c_K, α, β) or one object index."""
        return self.n_neighbours + 2 if self.action_mode == "priority" else 1


_FLOAT_FIELDS = (
    "heavy_prob",
    "light_mass",
    "heavy_mass",
    "capacity",
    "arena_low",
    "arena_high",
    "goal_radius",
    "robot_speed",
    "object_speed",
    "contact_radius",
    "delivery_tolerance",
    "period",
    "k_phi",
    "motion_weight",
)
"""TransportConfig fields that must be finite real numbers."""


def _is_real(value) -> bool:
    """An int or float, but not a bool (``True`` would pass as 1)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _require(ok: bool, name: str, value, why: str) -> None:
    if not ok:
        raise ValueError(f"env.{name}={value!r} {why}")


# --------------------------------------------------------------------------------------------
# Pure kernels. None mutates its inputs; none loops over scenarios or robots.
# --------------------------------------------------------------------------------------------


def length(v: torch.Tensor) -> torch.Tensor:
    """Euclidean length over the last axis of size 2 (faster than ``norm`` for 2-vectors)."""
    return torch.hypot(v[..., 0], v[..., 1])


def goal_positions(cfg: TransportConfig, device: torch.device) -> torch.Tensor:
    """Goals evenly spaced on the circle, goal l at angle 2πl/M. Returns [M, 2] (m)."""
    angle = 2 * math.pi * torch.arange(cfg.n_objects, device=device) / cfg.n_objects
    center = torch.tensor(cfg.goal_center, device=device)
    return center + cfg.goal_radius * torch.stack([angle.cos(), angle.sin()], -1)


def sample_scenarios(
    cfg: TransportConfig, num: int, generator: torch.Generator, device: torch.device
) -> dict[str, torch.Tensor]:
    """Initial robot and object positions uniform in Q and masses drawn with P (SPEC §1).

    Returns robot_pos [num, N, 2], object_pos [num, M, 2], mass [num, M].
    """
    span = cfg.arena_high - cfg.arena_low
    n, m = cfg.n_robots, cfg.n_objects
    robot_pos = cfg.arena_low + span * torch.rand(num, n, 2, generator=generator, device=device)
    object_pos = cfg.arena_low + span * torch.rand(num, m, 2, generator=generator, device=device)
    heavy = torch.rand(num, m, generator=generator, device=device) < cfg.heavy_prob
    mass = torch.where(heavy, cfg.heavy_mass, cfg.light_mass)
    return {"robot_pos": robot_pos, "object_pos": object_pos, "mass": mass}


def communication_gates(
    alpha: torch.Tensor, beta: torch.Tensor, selected_moved: torch.Tensor, global_comm: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """d_i = [α_i > 0.5 and v_{l*_i} = 0], σ_i = [β_i > 0.5 and v_{l*_i} = 0] (SPEC §2).

    alpha, beta [B, N] float; selected_moved [B, N] bool. Returns sends, listens [B, N] bool.
    """
    idle = ~selected_moved
    sends = (alpha > 0.5) & idle
    listens = (beta > 0.5) & idle & global_comm
    return sends, listens


def integrate_priorities(
    phi: torch.Tensor,
    reference: torch.Tensor,
    pulled: torch.Tensor,
    sends: torch.Tensor,
    listens: torch.Tensor,
    cfg: TransportConfig,
) -> torch.Tensor:
    """One period of the priority dynamics, with c, d and σ held fixed (SPEC §2).

    dφ_i^l/dt = k_φ [l ∈ K_i] (c_i^l − φ_i^l) + σ_i Σ_j d_j k_φ (φ_j^l − φ_i^l)

    phi, reference [B, N, M]; pulled [B, N, M] bool marks i's K objects (where c applies);
    sends, listens [B, N] bool. Without ``priority_dynamics`` φ jumps to c on the K objects and
    only the communication term is integrated. Returns the new φ [B, N, M] in [0, 1].
    """
    gain = cfg.k_phi * cfg.dt
    if cfg.priority_dynamics:
        pull = gain * pulled.to(phi.dtype)
    else:
        phi = torch.where(pulled, reference, phi)
        pull = torch.zeros_like(phi)
    d = sends.to(phi.dtype).unsqueeze(1)  # [B, 1, N]
    listen = gain * listens.to(phi.dtype).unsqueeze(-1)  # [B, N, 1]
    # One Euler sub-step, rearranged to φ ← keep·φ + drive + listen·(Σ_j d_j φ_j):
    # keep = 1 − g(pull + σ Σ_j d_j), drive = g·pull·c, all held fixed over the period.
    keep = 1.0 - pull - listen * d.sum(-1, keepdim=True)  # [B, N, M]
    drive = pull * reference
    broadcast = phi.new_empty(phi.shape[0], 1, phi.shape[2])  # Σ_j d_j φ_j, [B, 1, M]
    for _ in range(cfg.substeps):
        torch.bmm(d, phi, out=broadcast)
        phi = torch.addcmul(drive, keep, phi).addcmul_(listen, broadcast).clamp_(0.0, 1.0)
    return phi


def select_objects(phi: torch.Tensor, delivered: torch.Tensor) -> torch.Tensor:
    """l*_i = argmax over undelivered l of φ_i^l, ties to the lowest index. Returns [B, N] int64.

    phi [B, N, M]; delivered [B, M] bool. Once everything is delivered the choice is irrelevant.
    """
    return phi.masked_fill(delivered.unsqueeze(1), -1.0).argmax(-1)


def physics_period(
    robot_pos: torch.Tensor,
    object_pos: torch.Tensor,
    mass: torch.Tensor,
    delivered: torch.Tensor,
    selection: torch.Tensor,
    goals: torch.Tensor,
    cfg: TransportConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run the physics over one period with the selection held fixed (SPEC §1, [ours]).

    robot_pos [B, N, 2]; object_pos [B, M, 2]; mass [B, M]; delivered [B, M] bool;
    selection [B, N] int64; goals [M, 2]. A robot walks straight to its selected object and stops
    at the contact radius; an object whose selecting robots in contact carry at least its mass
    walks straight to its goal, without overshooting, and carries those robots with it.
    Returns the new robot_pos, object_pos and delivered.
    """
    # Per coordinate ([B, N] and [B, M] tensors): contiguous and a third faster than [..., 2].
    rx, ry = robot_pos[..., 0].contiguous(), robot_pos[..., 1].contiguous()
    ox, oy = object_pos[..., 0].contiguous(), object_pos[..., 1].contiguous()
    gx, gy = goals[:, 0].contiguous(), goals[:, 1].contiguous()
    # Each robot's selected object, kept per robot: moved by the object's own move each sub-step
    # (the same sums as gathering the moved object, one gather fewer per coordinate).
    tx, ty = ox.gather(1, selection), oy.gather(1, selection)  # [B, N]
    needed = mass / cfg.capacity - 1e-6  # robots in contact needed to move each object, [B, M]
    robot_step, object_step = cfg.robot_speed * cfg.dt, cfg.object_speed * cfg.dt
    reach = cfg.contact_radius + _CONTACT_EPS
    no_crew = torch.zeros_like(mass)
    for _ in range(cfg.substeps):
        to_x, to_y = gx - ox, gy - oy  # towards the goal, [B, M]
        goal_distance = torch.hypot(to_x, to_y)
        delivered = delivered | (goal_distance < cfg.delivery_tolerance)
        dx, dy = tx - rx, ty - ry  # [B, N]
        distance = torch.hypot(dx, dy)
        contact = distance <= reach
        crew = no_crew.scatter_add(1, selection, contact.to(no_crew.dtype))  # [B, M]
        moving = (crew >= needed) & ~delivered
        # Never overshoot: the last sub-step covers exactly the distance that is left.
        scale = (
            goal_distance.clamp(max=object_step).mul_(moving).div_(goal_distance.clamp_min(1e-9))
        )
        move_x, move_y = to_x * scale, to_y * scale
        ox, oy = ox + move_x, oy + move_y
        carry_x, carry_y = move_x.gather(1, selection), move_y.gather(1, selection)  # [B, N]
        tx, ty = tx + carry_x, ty + carry_y
        walk = (distance - cfg.contact_radius).clamp_(0.0, robot_step).mul_(~contact)
        walk = walk.div_(distance.clamp_min(1e-9))
        # In contact: carried along with the object, or a zero move if it does not move.
        rx = rx + torch.where(contact, carry_x, dx * walk)
        ry = ry + torch.where(contact, carry_y, dy * walk)
    delivered = delivered | (torch.hypot(gx - ox, gy - oy) < cfg.delivery_tolerance)
    return _pairs(rx, ry), _pairs(ox, oy), delivered


def _pairs(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """x, y [B, R] → [B, R, 2]; twice as fast as ``torch.stack(..., -1)``."""
    out = x.new_empty(*x.shape, 2)
    out[..., 0], out[..., 1] = x, y
    return out


def nearest_objects(
    robot_pos: torch.Tensor, object_pos: torch.Tensor, delivered: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each robot's k nearest undelivered objects, nearest first.

    Returns index [B, N, k] int64 and valid [B, N, k] bool; slots past the number of undelivered
    objects are invalid and point at object 0.
    """
    distance = squared_distances(robot_pos, object_pos)  # [B, N, M]
    return _k_smallest(distance.masked_fill(delivered.unsqueeze(1), math.inf), k)


def nearest_robots(robot_pos: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each robot's k nearest other robots. Returns index, valid [B, N, k]."""
    distance = squared_distances(robot_pos, robot_pos)  # [B, N, N]
    eye = torch.eye(robot_pos.shape[1], dtype=torch.bool, device=robot_pos.device)
    return _k_smallest(distance.masked_fill(eye, math.inf), k)


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """‖b_q − a_p‖² for a [B, P, 2], b [B, Q, 2]; returns [B, P, Q] (m²). Squared, since only
    the order matters, and per coordinate, which is faster than a norm over pairs."""
    dx = b[..., 0].unsqueeze(1) - a[..., 0].unsqueeze(2)
    dy = b[..., 1].unsqueeze(1) - a[..., 1].unsqueeze(2)
    return torch.addcmul(dx * dx, dy, dy)


def _k_smallest(distance: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices of the k smallest entries along the last axis, smallest first (ties: lowest
    index), by k passes of ``min``, which beat ``topk`` for the small k used here."""
    values, indices = [], []
    for slot in range(min(k, distance.shape[-1])):
        if slot:  # rule out the previous pass's pick
            distance = distance.scatter(-1, indices[-1], math.inf)
        value, index = distance.min(-1, keepdim=True)
        values.append(value)
        indices.append(index)
    value, index = torch.cat(values, -1), torch.cat(indices, -1)
    if index.shape[-1] < k:  # fewer candidates than slots: pad
        pad = (0, k - index.shape[-1])
        value = torch.nn.functional.pad(value, pad, value=math.inf)
        index = torch.nn.functional.pad(index, pad, value=0)
    valid = value.isfinite()
    return index.masked_fill(~valid, 0), valid


def observation_layout(cfg: TransportConfig) -> dict[str, slice]:
    """Where each feature of o_i sits along its last axis (see :func:`observe`)."""
    k = cfg.n_neighbours
    phi = cfg.observe_priorities
    sizes = [
        ("own_position", 2),
        ("own_priority", k if phi else 0),
        ("robot_position", 2 * k),
        ("robot_priority", k * k if phi else 0),
        ("robot_valid", k),
        ("object_position", 2 * k),
        ("object_velocity", 2 * k),
        ("goal_position", 2 * k),
        ("object_valid", k),
    ]
    layout, start = {}, 0
    for name, size in sizes:
        layout[name] = slice(start, start + size)
        start += size
    return layout


def observation_scaling(cfg: TransportConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The fixed affine map ``(o − shift) · scale`` that brings positions (0..10 m) and velocities
    (0..0.25 m/s) to comparable sizes before a network; a constant of the task, never learned.

    The own position is centred on the arena and every position divided by half its width;
    velocities are divided by the object speed; priorities and flags pass unchanged.
    Returns shift, scale [obs_dim] float32 on the cpu (the actor keeps them as buffers).
    """
    layout = observation_layout(cfg)
    shift, scale = torch.zeros(cfg.obs_dim), torch.ones(cfg.obs_dim)
    span = cfg.arena_high - cfg.arena_low
    shift[layout["own_position"]] = (cfg.arena_low + cfg.arena_high) / 2
    for name in ("own_position", "robot_position", "object_position", "goal_position"):
        scale[layout[name]] = 2.0 / span
    scale[layout["object_velocity"]] = 1.0 / max(cfg.object_speed, 1e-6)
    return shift, scale


def observe(
    robot_pos: torch.Tensor,
    object_pos: torch.Tensor,
    object_vel: torch.Tensor,
    goals: torch.Tensor,
    phi: torch.Tensor,
    object_index: torch.Tensor,
    object_valid: torch.Tensor,
    cfg: TransportConfig,
) -> torch.Tensor:
    """Local observation o_i (SPEC §2). Returns [B, N, obs_dim].

    Layout, feature by feature, slots nearest first: own position (absolute, 2); own φ of the K
    objects (K); the K nearest robots' positions relative to i (2K), their φ of i's K objects (K·K)
    and validity flags (K); the K objects' positions relative to i (2K), velocities (2K), goals
    relative to i (2K) and validity flags (K). Priorities are left out without
    ``observe_priorities``. Invalid slots are zero but for their flag.
    """
    batch, n, k = robot_pos.shape[0], cfg.n_robots, cfg.n_neighbours
    robot_index, robot_valid = nearest_robots(robot_pos, k)  # [B, N, K]
    # validity as 0/1 floats once: multiplying by a bool mask converts it on every use
    robot_flag, object_flag = robot_valid.to(robot_pos.dtype), object_valid.to(robot_pos.dtype)
    rv, ov = robot_flag.unsqueeze(-1), object_flag.unsqueeze(-1)  # [B, N, K, 1]

    def gather_rows(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """table [B, R, F], index [B, N, K] -> [B, N, K, F]."""
        flat = index.reshape(batch, -1, 1).expand(-1, -1, table.shape[-1])
        return table.gather(1, flat).view(batch, n, k, table.shape[-1])

    me = robot_pos.unsqueeze(2)  # [B, N, 1, 2]
    robot_rel = (gather_rows(robot_pos, robot_index) - me) * rv
    object_rel = (gather_rows(object_pos, object_index) - me) * ov
    object_v = gather_rows(object_vel, object_index) * ov
    goal = goals.index_select(0, object_index.reshape(-1)).view(batch, n, k, 2)
    goal_rel = (goal - me) * ov  # [B, N, K, 2]
    parts = [robot_pos]
    if cfg.observe_priorities:
        parts.append(phi.gather(2, object_index) * object_flag)  # [B, N, K]
    parts.append(robot_rel.flatten(2))
    if cfg.observe_priorities:
        # neighbour j's priorities of i's K objects: [B, N, K(robots), K(objects)]
        m = phi.shape[-1]
        flat = robot_index.unsqueeze(-1) * m + object_index.unsqueeze(2)  # into φ as [B, N*M]
        neighbour_phi = phi.reshape(batch, -1).gather(1, flat.reshape(batch, -1))
        neighbour_phi = neighbour_phi.view(batch, n, k, k) * rv * object_flag.unsqueeze(2)
        parts.append(neighbour_phi.flatten(2))
    parts += [robot_flag, object_rel.flatten(2), object_v.flatten(2), goal_rel.flatten(2)]
    parts.append(object_flag)
    return torch.cat(parts, -1)


def place_references(
    reference_k: torch.Tensor, object_index: torch.Tensor, object_valid: torch.Tensor, m: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """c_i placed at robot i's K objects: reference_k, object_index, object_valid [B, N, K].

    Returns reference [B, N, M] (0 off the K objects) and pulled [B, N, M] bool (i's K objects).
    Invalid (padding) slots go to a spare column, dropped after.
    """
    index = object_index.masked_fill(~object_valid, m)
    spare = reference_k.new_zeros(*reference_k.shape[:-1], m + 1)
    reference = spare.scatter(2, index, reference_k)[..., :m]
    pulled = spare.scatter(2, index, 1.0)[..., :m].bool()
    return reference, pulled


def transition(
    state: dict[str, torch.Tensor], action: torch.Tensor, goals: torch.Tensor, cfg: TransportConfig
) -> dict[str, torch.Tensor]:
    """One environment step, SPEC §2's order: gates, priorities, selection, then the physics.

    ``state`` holds the tensors of :meth:`TransportEnv._initial_state` ([B, ...]); ``action`` is
    checked and clipped ([B, N, K + 2] float or [B, N, 1] int64); goals [M, 2]. Returns the next
    state, a new dict (the inputs are not modified).
    """
    m = cfg.n_objects
    if cfg.action_mode == "priority":
        k = cfg.n_neighbours
        reference_k, alpha, beta = action[..., :k], action[..., k], action[..., k + 1]
        selected_moved = state["moved"].gather(1, state["selection"])
        sends, listens = communication_gates(alpha, beta, selected_moved, cfg.global_comm)
        reference, pulled = place_references(
            reference_k, state["object_index"], state["object_valid"], m
        )
        phi = integrate_priorities(state["phi"], reference, pulled, sends, listens, cfg)
        # Delivered objects' priorities were zeroed when they were delivered and stay 0 here:
        # nobody is pulled towards them and every broadcast value of theirs is 0.
        selection = select_objects(phi, state["delivered"])
    else:
        selection, phi = action.squeeze(-1), state["phi"]
        sends, listens = torch.zeros_like(state["sends"]), torch.zeros_like(state["listens"])
    robot_pos, object_pos, delivered = physics_period(
        state["robot_pos"],
        state["object_pos"],
        state["mass"],
        state["delivered"],
        selection,
        goals,
        cfg,
    )
    object_vel = (object_pos - state["object_pos"]) / cfg.period  # mean over the period
    moved = (object_vel != 0).any(-1)  # [B, M]
    newly = (delivered & ~state["delivered"]).sum(-1).to(phi.dtype)
    target = object_pos.gather(1, selection.unsqueeze(-1).expand(-1, -1, 2))
    at_object = length(target - robot_pos) <= cfg.contact_radius + _CONTACT_EPS
    stuck = at_object & ~moved.gather(1, selection) & ~delivered.gather(1, selection)
    object_index, object_valid = nearest_objects(robot_pos, object_pos, delivered, cfg.n_neighbours)
    return {
        "robot_pos": robot_pos,
        "object_pos": object_pos,
        "mass": state["mass"],
        "delivered": delivered,
        "object_vel": object_vel,
        "moved": moved,
        "phi": phi.masked_fill(delivered.unsqueeze(1), 0.0),
        "selection": selection,
        "sends": sends,
        "listens": listens,
        "stuck_time": torch.where(stuck, state["stuck_time"] + cfg.period, 0.0),
        "object_index": object_index,
        "object_valid": object_valid,
        "steps": state["steps"] + 1,
        "r1": newly,
        "r2": length(object_vel).sum(-1),  # Σ_l ‖v_l‖
        "n_moving": moved.sum(-1).to(phi.dtype),
    }


def observe_state(
    state: dict[str, torch.Tensor], goals: torch.Tensor, cfg: TransportConfig
) -> torch.Tensor:
    """:func:`observe` of a state dict. Returns [B, N, obs_dim]."""
    return observe(
        state["robot_pos"],
        state["object_pos"],
        state["object_vel"],
        goals,
        state["phi"],
        state["object_index"],
        state["object_valid"],
        cfg,
    )


def check_action(action: torch.Tensor | None, key, shape: torch.Size, cfg: TransportConfig):
    """The action of one step, checked against the spec and cast to its dtype.

    ``"priority"``: any floating dtype, cast to float32, finite (clipping comes later);
    ``"select"``: any integer dtype, cast to int64, every index in [0, M − 1]. The shape must be
    exactly ``shape``. Raises KeyError, TypeError or ValueError naming the key, what was expected
    and what came.
    """
    priority = cfg.action_mode == "priority"
    expected = "float32" if priority else "int64"
    if action is None:
        raise KeyError(
            f"action {key!r} missing: expected a {expected} tensor of shape {tuple(shape)}"
        )
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"action {key!r}: expected a {expected} tensor, got {type(action)}")
    if action.shape != shape:
        raise ValueError(
            f"action {key!r}: expected shape {tuple(shape)}, got {tuple(action.shape)}"
        )
    floating = action.is_floating_point()
    integral = not floating and not action.is_complex() and action.dtype != torch.bool
    if priority:
        if not floating:
            raise TypeError(
                f"action {key!r}: expected {expected} priorities (any float dtype is cast), "
                f"got {action.dtype}"
            )
        action = action.to(torch.float32)
        # the sum is finite unless some entry is not (or a huge one overflows): a cheap pass
        if not action.sum().isfinite() and not (finite := action.isfinite()).all():
            bad = (~finite).nonzero()[0].tolist()
            raise ValueError(
                f"action {key!r}: expected finite values, got {int((~finite).sum())} NaN or "
                f"infinite entries (first at index {bad}: {action[tuple(bad)].item()})"
            )
        return action
    if not integral:
        raise TypeError(
            f"action {key!r}: expected {expected} object indices (any integer dtype is cast), "
            f"got {action.dtype}"
        )
    action = action.to(torch.int64)
    bad = (action < 0) | (action >= cfg.n_objects)
    if bad.any():
        raise ValueError(
            f"action {key!r}: expected object indices in [0, {cfg.n_objects - 1}], "
            f"got {action[bad].unique().tolist()}"
        )
    return action


class _Kernel:
    """A pure kernel, run through ``torch.compile`` when asked; falls back to eager, with a
    warning, if compilation fails (no C++ compiler, an unsupported op)."""

    def __init__(self, fn, compiled: bool) -> None:
        self.fn = fn
        self.run = torch.compile(fn, dynamic=False) if compiled else fn

    def __call__(self, *args):
        if self.run is self.fn:
            return self.fn(*args)
        try:
            return self.run(*args)
        except Exception as error:  # noqa: BLE001 - any compiler failure: run eagerly instead
            warnings.warn(
                f"torch.compile of {self.fn.__name__} failed, running it eagerly: {error}",
                stacklevel=2,
            )
            self.run = self.fn
            return self.fn(*args)


# --------------------------------------------------------------------------------------------
# The environment: a thin shell that keeps the state and calls the kernels.
# --------------------------------------------------------------------------------------------


class TransportEnv(EnvBase):
    """Batched cooperative-transport environment; see the module docstring for keys and shapes.

    Args:
        cfg: the task, physics and method variant.
        num_envs: number of independent scenarios simulated together.
        device: where tensors live ("cpu" or "cuda").
        seed: seed of the environment's own generator, which draws every initial state;
            ``None`` draws a fresh one from the OS (kept in ``env.seed``).
    """

    batch_locked = True

    def __init__(
        self, cfg: TransportConfig, num_envs: int = 1, device: str = "cpu", seed: int | None = None
    ) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} must be an integer >= 1")
        if cfg.fused_kernel and torch.device(device).type != "cpu":
            raise ValueError(f"env.fused_kernel=true runs on the cpu only, not on device={device}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.cfg = cfg
        self.num_envs = num_envs
        # a buffer, so that env.to(device) moves it
        self.register_buffer("goals", goal_positions(cfg, self.device), persistent=False)
        self._make_specs()
        self.rng = torch.Generator(device=self.device)
        self.seed: int | None = None
        self.set_seed(seed)
        self._state: TensorDict | None = None
        self._restored = False
        if cfg.fused_kernel:
            from mtorch.envs import fused

            self._transition, self._observe = fused.transition, fused.observe_state
        else:
            self._transition = lambda *args: (transition(*args), None)
            self._observe = _Kernel(observe_state, cfg.compile_kernels)

    def _make_specs(self) -> None:
        cfg, n, m = self.cfg, self.cfg.n_robots, self.cfg.n_objects
        flag = {"dtype": torch.bool}
        self.full_observation_spec_unbatched = Composite(
            agents=Composite(
                observation=Unbounded((n, cfg.obs_dim)),
                position=Unbounded((n, 2)),
                phi=Bounded(0.0, 1.0, (n, m)),
                selection=Categorical(m, (n, 1), dtype=torch.int64),
                sends=Binary(1, (n, 1), **flag),
                listens=Binary(1, (n, 1), **flag),
                stuck_time=Unbounded((n, 1)),
                shape=(n,),
            ),
            objects=Composite(
                position=Unbounded((m, 2)),
                velocity=Unbounded((m, 2)),
                mass=Unbounded((m, 1)),
                delivered=Binary(1, (m, 1), **flag),
                shape=(m,),
            ),
            info=Composite(r1=Unbounded((1,)), r2=Unbounded((1,)), n_moving=Unbounded((1,))),
        )
        if cfg.action_mode == "priority":
            action = Bounded(0.0, 1.0, (n, cfg.action_dim))
        else:
            action = Categorical(m, (n, 1), dtype=torch.int64)
        self.full_action_spec_unbatched = Composite(agents=Composite(action=action, shape=(n,)))
        self.full_reward_spec_unbatched = Composite(
            agents=Composite(reward=Unbounded((n, 1)), shape=(n,))
        )
        done = {"n": 2, "dtype": torch.bool}
        self.full_done_spec_unbatched = Composite(
            done=Categorical(shape=(1,), **done),
            terminated=Categorical(shape=(1,), **done),
            truncated=Categorical(shape=(1,), **done),
            agents=Composite(
                done=Categorical(shape=(n, 1), **done),
                terminated=Categorical(shape=(n, 1), **done),
                shape=(n,),
            ),
        )

    def _set_seed(self, seed: int | None) -> None:
        # Without a seed, a fresh one from the OS: never the global torch generator, whose state
        # belongs to the caller (torch.seed() would reseed it).
        self.seed = int(seed) if seed is not None else int.from_bytes(os.urandom(8), "little") >> 1
        self.rng.manual_seed(self.seed)

    def to(self, device) -> TransportEnv:
        """Move the env, its goals, state and generator to ``device``. A generator cannot change
        device, so the new one is seeded from the old: reproducible, not the same stream."""
        old = self.device
        super().to(device)
        if self.device != old:
            seed = int(torch.randint(2**62, (1,), generator=self.rng, device=old).item())
            self.rng = torch.Generator(device=self.device).manual_seed(seed)
            if self._state is not None:
                self._state = self._state.to(self.device)
        return self

    def scale_observation(self, observation: torch.Tensor) -> torch.Tensor:
        """``(o − shift) · scale`` of :func:`observation_scaling`: what the project's actor feeds
        its network. observation [*B, N, obs_dim] → the same shape."""
        shift, scale = observation_scaling(self.cfg)
        return (observation - shift.to(observation.device)) * scale.to(observation.device)

    # -- state ----------------------------------------------------------------------------
    def _initial_state(self) -> TensorDict:
        cfg, b, n, m = self.cfg, self.num_envs, self.cfg.n_robots, self.cfg.n_objects
        drawn = sample_scenarios(cfg, b, self.rng, self.device)
        delivered = torch.zeros(b, m, dtype=torch.bool, device=self.device)
        object_index, object_valid = nearest_objects(
            drawn["robot_pos"], drawn["object_pos"], delivered, cfg.n_neighbours
        )
        zeros = {"device": self.device}
        return TensorDict(
            robot_pos=drawn["robot_pos"],
            object_pos=drawn["object_pos"],
            mass=drawn["mass"],
            delivered=delivered,
            object_vel=torch.zeros(b, m, 2, **zeros),
            moved=torch.zeros(b, m, dtype=torch.bool, **zeros),
            phi=torch.zeros(b, n, m, **zeros),
            selection=torch.zeros(b, n, dtype=torch.int64, **zeros),
            sends=torch.zeros(b, n, dtype=torch.bool, **zeros),
            listens=torch.zeros(b, n, dtype=torch.bool, **zeros),
            stuck_time=torch.zeros(b, n, **zeros),
            object_index=object_index,
            object_valid=object_valid,
            steps=torch.zeros(b, dtype=torch.int64, **zeros),
            r1=torch.zeros(b, **zeros),
            r2=torch.zeros(b, **zeros),
            n_moving=torch.zeros(b, **zeros),
            batch_size=[b],
            device=self.device,
        )

    def snapshot(self) -> dict:
        """Everything needed to continue these scenarios exactly: state and generator."""
        return {"state": self._state.clone(), "rng": self.rng.get_state()}

    def restore(self, snapshot: dict) -> None:
        """Continue from ``snapshot``: the next full reset returns it instead of new scenarios
        (so a collector built after a resume picks up where the interrupted run stopped)."""
        self._state = snapshot["state"].to(self.device)
        self.rng.set_state(snapshot["rng"])
        self._restored = True

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        restored, self._restored = self._restored, False
        if restored and mask is None:
            return self._output(self._state, with_reward=False)
        fresh = self._initial_state()
        if mask is None or self._state is None:
            self._state = fresh
        else:  # partial reset: one masked update, the other scenarios stay bit-identical
            self._state = fresh.where(mask.reshape(-1), self._state)
        return self._output(self._state, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._state is None:
            raise RuntimeError("TransportEnv.step() before reset(): call env.reset() first")
        key = self.action_key
        action = check_action(
            tensordict.get(key, None), key, self.full_action_spec[key].shape, self.cfg
        )
        if self.cfg.action_mode == "priority" and not self.cfg.fused_kernel:
            # out-of-range priorities are clipped (docstring); the fused kernel clips as it reads
            action = action.clamp(0.0, 1.0)
        state, observation = self._transition(self._state.to_dict(), action, self.goals, self.cfg)
        self._state = TensorDict(state, batch_size=self.batch_size, device=self.device)
        return self._output(self._state, with_reward=True, observation=observation)

    def _output(
        self, s: TensorDict, with_reward: bool, observation: torch.Tensor | None = None
    ) -> TensorDict:
        cfg, b, n = self.cfg, self.num_envs, self.cfg.n_robots
        if observation is None:  # (the fused kernel computes it with the step)
            observation = self._observe(s.to_dict(), self.goals, cfg)
        all_delivered = s["delivered"].all(-1, keepdim=True)  # [B, 1]
        truncated = (s["steps"] >= cfg.horizon).unsqueeze(-1) & ~all_delivered
        done = all_delivered | truncated
        agents = TensorDict(
            observation=observation,
            position=s["robot_pos"],
            phi=s["phi"],
            selection=s["selection"].unsqueeze(-1),
            sends=s["sends"].unsqueeze(-1),
            listens=s["listens"].unsqueeze(-1),
            stuck_time=s["stuck_time"].unsqueeze(-1),
            done=done.unsqueeze(1).expand(b, n, 1),  # [B, N, 1]
            terminated=all_delivered.unsqueeze(1).expand(b, n, 1),
            batch_size=[b, n],
            device=self.device,
        )
        if with_reward:
            reward = s["r1"] + cfg.motion_weight * s["r2"]
            agents.set("reward", reward[:, None, None].expand(-1, n, 1))
        return TensorDict(
            agents=agents,
            objects=TensorDict(
                position=s["object_pos"],
                velocity=s["object_vel"],
                mass=s["mass"].unsqueeze(-1),
                delivered=s["delivered"].unsqueeze(-1),
                batch_size=[b, cfg.n_objects],
                device=self.device,
            ),
            info=TensorDict(
                r1=s["r1"].unsqueeze(-1),
                r2=s["r2"].unsqueeze(-1),
                n_moving=s["n_moving"].unsqueeze(-1),
                batch_size=[b],
                device=self.device,
            ),
            done=done,
            terminated=all_delivered,
            truncated=truncated,
            batch_size=[b],
            device=self.device,
        )


def advance(env: EnvBase, td: TensorDictBase) -> TensorDictBase:
    """The input of the next step after ``env.step(td)``: TorchRL's ``step_mdp``, keeping every
    key outside "next" (``keep_other``) so a scripted policy's memory (e.g. Nearest-one's lock)
    carries over."""
    return step_mdp(
        td,
        keep_other=True,
        exclude_action=True,
        action_keys=env.action_keys,
        reward_keys=env.reward_keys,
        done_keys=env.done_keys,
    )
