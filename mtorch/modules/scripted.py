"""Scripted policies of SPEC §3 and §5, as TensorDict modules on the one transport environment.

Nearest, One and Nearest-one act in the environment's ``"select"`` mode (the action is the object
index per robot, ``[B, N, 1]``). Handset acts in ``"priority"`` mode with SPEC §5's hand-set action
and tests the priority mechanism end to end. Policies that remember something between steps keep
it in the tensordict under their own key; ``step_mdp(keep_other=True)`` carries it to the next step
and its absence means "first step of the episode". Oracle (``"select"`` mode, [ours]) is the
reference bound: a centralised assignment that reads the true masses.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from mtorch.envs.transport import nearest_objects, squared_distances

ACTION = ("agents", "action")
ROBOT_POS = ("agents", "position")
OBJECT_POS = ("objects", "position")
DELIVERED = ("objects", "delivered")
MASS = ("objects", "mass")


def _nearest(td: TensorDictBase) -> torch.Tensor:
    """Index of each robot's nearest undelivered object, [B, N]."""
    index, _ = nearest_objects(td.get(ROBOT_POS), td.get(OBJECT_POS), _delivered(td), 1)
    return index[..., 0]


def _delivered(td: TensorDictBase) -> torch.Tensor:
    return td.get(DELIVERED).squeeze(-1)  # [B, M]


class NearestPolicy(TensorDictModuleBase):
    """Every robot selects its nearest undelivered object, every step."""

    action_mode = "select"

    def __init__(self, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.in_keys = [ROBOT_POS, OBJECT_POS, DELIVERED]
        self.out_keys = [ACTION]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        return td.set(ACTION, _nearest(td).unsqueeze(-1))


class OnePolicy(TensorDictModuleBase):
    """All robots select the same object, drawn at random among the undelivered ones, and a new
    one once it is delivered. Remembers the object under ``"one_target"`` ([B, 1])."""

    action_mode = "select"
    memory_key = "one_target"

    def __init__(self, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.generator = generator
        self.in_keys = [DELIVERED]
        self.out_keys = [ACTION, self.memory_key]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        delivered = _delivered(td)  # [B, M]
        target = td.get(self.memory_key, None)
        # weights over undelivered objects; once all are delivered any choice will do
        weights = (~delivered).float() + delivered.all(-1, keepdim=True).float()
        drawn = torch.multinomial(weights, 1, generator=self.generator)  # [B, 1]
        if target is None:
            target = drawn
        else:
            target = torch.where(delivered.gather(1, target), drawn, target)
        td.set(self.memory_key, target)
        n_robots = td.get(ROBOT_POS).shape[-2]
        return td.set(ACTION, target.unsqueeze(1).expand(-1, n_robots, 1))


class NearestOnePolicy(TensorDictModuleBase):
    """Nearest, but a robot stuck for at least ``stuck_threshold`` s (at its selected object, which
    does not move) switches to the object of the robot stuck the longest (ties: lowest index) and
    keeps it until it is delivered or the same rule switches it again (SPEC §3). Remembers the
    kept object per robot under ``("agents", "lock")`` ([B, N, 1], -1 for none)."""

    action_mode = "select"
    memory_key = ("agents", "lock")

    def __init__(self, stuck_threshold: float = 1.0, generator: torch.Generator | None = None):
        super().__init__()
        self.stuck_threshold = stuck_threshold
        self.in_keys = [
            ROBOT_POS,
            OBJECT_POS,
            DELIVERED,
            ("agents", "stuck_time"),
            ("agents", "selection"),
        ]
        self.out_keys = [ACTION, self.memory_key]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        delivered = _delivered(td)
        stuck_time = td.get(("agents", "stuck_time")).squeeze(-1)  # [B, N]
        selection = td.get(("agents", "selection")).squeeze(-1)  # [B, N]
        lock = td.get(self.memory_key, None)
        lock = torch.full_like(selection, -1) if lock is None else lock.squeeze(-1)
        lock = torch.where((lock >= 0) & ~delivered.gather(1, lock.clamp_min(0)), lock, -1)
        leader = stuck_time.argmax(-1, keepdim=True)  # longest stuck, first index on ties
        stuck = stuck_time >= self.stuck_threshold
        lock = torch.where(stuck, selection.gather(1, leader), lock)
        action = torch.where(lock >= 0, lock, _nearest(td))
        td.set(self.memory_key, lock.unsqueeze(-1))
        return td.set(ACTION, action.unsqueeze(-1))


class HandsetPolicy(TensorDictModuleBase):
    """SPEC §5's hand-set priority action: c = (1.0, 0.5, 0, ...) for the nearest objects, α = β = 1,
    and, while the robot's selected object does not move, c equal to its own current priorities
    (no pull towards c), so a stuck group converges on one object through communication."""

    action_mode = "priority"
    reads = (
        ROBOT_POS,
        OBJECT_POS,
        DELIVERED,
        ("agents", "phi"),
        ("agents", "selection"),
        ("objects", "velocity"),
    )

    def __init__(
        self, n_neighbours: int = 2, generator: torch.Generator | None = None, action_key=ACTION
    ) -> None:
        super().__init__()
        self.n_neighbours = n_neighbours
        self.in_keys = list(self.reads)
        self.out_keys = [action_key]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        k = self.n_neighbours
        index, valid = nearest_objects(td.get(ROBOT_POS), td.get(OBJECT_POS), _delivered(td), k)
        own = td.get(("agents", "phi")).gather(2, index)  # [B, N, K]
        ladder = torch.tensor([1.0, 0.5] + [0.0] * max(k - 2, 0), device=own.device)[:k]
        speed = td.get(("objects", "velocity")).abs().sum(-1)  # [B, M]
        pull = speed.gather(1, td.get(("agents", "selection")).squeeze(-1)) > 0  # [B, N]
        reference = torch.where(pull.unsqueeze(-1), ladder * valid, own)
        gates = torch.ones(*reference.shape[:-1], 2, device=own.device)
        return td.set(self.out_keys[0], torch.cat([reference, gates], -1))


class EagerHandsetPolicy(HandsetPolicy):
    """[ours] A faster hand-set priority action that reads only what the robot's observation o_i
    holds (its K nearest objects: own priorities, distances, velocities), so that the learned
    actor can imitate it from o_i alone:

    - it pulls, c = (1 − SLOPE·d₁, 0, ...), while it carries its nearest object (within ``AT`` of
      it, and the object moves) and while none of its K priorities is above ``UNSET`` yet (at the
      start, where SPEC §5's action sends every robot to object 0);
      otherwise c is its own priorities (no pull);
    - it always sends, and listens only while it stands at its nearest object (not while walking,
      so a robot on its way keeps the object it chose).

    The slope matters: with equal references, robots that pulled towards different objects for
    the same time reach a consensus with exactly tied priorities, and each keeps selecting its
    own object for ever.
    """

    UNSET = 0.05
    SLOPE = 0.02  # /m
    AT = 0.3  # m: the contact radius (0.2 m) and a margin

    reads = (ROBOT_POS, OBJECT_POS, DELIVERED, ("agents", "phi"), ("objects", "velocity"))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        k = self.n_neighbours
        robots, objects = td.get(ROBOT_POS), td.get(OBJECT_POS)
        index, valid = nearest_objects(robots, objects, _delivered(td), k)
        own = td.get(("agents", "phi")).gather(2, index)  # [B, N, K]
        nearest, valid = index[..., 0], valid[..., 0]  # [B, N]
        distance = squared_distances(robots, objects).gather(2, index[..., :1]).sqrt()[..., 0]
        speed = td.get(("objects", "velocity")).abs().sum(-1)  # [B, M]
        at = (distance < self.AT) & valid
        pull = (at & (speed.gather(1, nearest) > 0)) | (own.amax(-1) < self.UNSET)
        pulled = torch.zeros_like(own)  # pull the nearest object only
        pulled[..., 0] = (1.0 - self.SLOPE * distance).clamp_min(0.0) * valid
        reference = torch.where(pull.unsqueeze(-1), pulled, own)
        alpha = torch.ones_like(distance)
        beta = at.to(alpha.dtype)
        return td.set(self.out_keys[0], torch.stack([*reference.unbind(-1), alpha, beta], -1))


class OraclePolicy(TensorDictModuleBase):
    """[ours] A centralised reference that knows every mass (``("objects", "mass")``, which no
    other method sees). Each period it staffs the undelivered objects greedily, nearest team
    first: an object's team is its ``need = ⌈mass / capacity⌉`` nearest unassigned robots, and of
    the objects that the unassigned robots can still staff it takes the one whose team is
    assembled soonest (the smallest distance of the team's farthest member), until no further
    object can be staffed. The robots left over (too few for any unstaffed object) join the
    nearest staffed object, so no robot ever waits at an object its team cannot move (sending them
    ahead to the next object instead was measured slower, TT 136.9 s against 134.8 s at (3, 6)).
    Stateless: every period is planned afresh from the current positions.

    A bound in what it knows and how it coordinates, not a proven optimum: the greedy assignment
    is not an optimal schedule. ``capacity`` is the env's (kg per robot; ``make_policy`` builds
    the policy with the default 1 kg).
    """

    action_mode = "select"

    def __init__(self, capacity: float = 1.0, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.capacity = capacity
        self.in_keys = [ROBOT_POS, OBJECT_POS, DELIVERED, MASS]
        self.out_keys = [ACTION]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        delivered = _delivered(td)
        need = robots_needed(td.get(MASS).squeeze(-1), self.capacity)  # [B, M]
        distance = squared_distances(td.get(ROBOT_POS), td.get(OBJECT_POS))  # [B, N, M]
        return td.set(ACTION, assign_teams(distance.transpose(1, 2), need, delivered).unsqueeze(-1))


def robots_needed(mass: torch.Tensor, capacity: float) -> torch.Tensor:
    """Robots whose capacities together reach each mass, ⌈mass / capacity⌉ (the physics' "≥"
    with its rounding margin). mass [B, M] (kg). Returns [B, M] int64."""
    return torch.ceil(mass / capacity - 1e-6).clamp_min(1).to(torch.int64)


def assign_teams(
    distance: torch.Tensor, need: torch.Tensor, delivered: torch.Tensor
) -> torch.Tensor:
    """The oracle's assignment (:class:`OraclePolicy`): each robot's object, [B, N] int64.

    distance [B, M, N]: object-to-robot distances (any increasing function of them); need [B, M]
    int64 robots per object; delivered [B, M] bool. Greedy rounds, each staffing one object per
    scenario, at most min(N, M) of them; no loop over scenarios.
    """
    batch, m, n = distance.shape
    ranked, order = distance.sort(-1)  # robots nearest first, per object, [B, M, N]
    free = torch.ones(batch, n, dtype=torch.bool, device=distance.device)
    unstaffed = ~delivered
    choice = torch.full((batch, n), -1, dtype=torch.int64, device=distance.device)
    rows = torch.arange(batch, device=distance.device)
    for _ in range(min(n, m)):
        free_ranked = free.unsqueeze(1).expand(-1, m, -1).gather(2, order)  # [B, M, N]
        count = free_ranked.cumsum(-1)  # free robots among the nearest k
        # the team's last member: the need-th nearest free robot
        last = free_ranked & (count == need.unsqueeze(-1))
        cost = ranked.masked_fill(~last, math.inf).amin(-1)  # [B, M]
        cost = cost.masked_fill(~unstaffed, math.inf)
        best = cost.argmin(-1)  # [B]
        staff = cost[rows, best].isfinite()  # [B]: some object could still be staffed
        if not staff.any():
            break
        team_ranked = free_ranked[rows, best] & (count[rows, best] <= need[rows, best, None])
        team = torch.zeros_like(free).scatter(1, order[rows, best], team_ranked) & staff[:, None]
        choice = torch.where(team, best[:, None], choice)
        free &= ~team
        unstaffed[rows, best] &= ~staff
    # leftovers join the nearest staffed object (or, with none, the nearest undelivered one)
    staffed = ~unstaffed & ~delivered
    targets = torch.where(staffed.any(-1, keepdim=True), staffed, ~delivered)  # [B, M]
    nearest = distance.masked_fill(~targets.unsqueeze(-1), math.inf).argmin(1)  # [B, N]
    return torch.where(choice >= 0, choice, nearest)


SCRIPTED = {
    "nearest": NearestPolicy,
    "one": OnePolicy,
    "nearest_one": NearestOnePolicy,
    "handset": HandsetPolicy,
    "eager_handset": EagerHandsetPolicy,
    "oracle": OraclePolicy,
}
"""Scripted policies by the ``policy`` name a method config gives."""
