"""The scripted policies of SPEC §3 and §5 on constructed cases."""

from __future__ import annotations

import math

import pytest
import torch

from mtorch.config import MethodConfig
from mtorch.modules import make_policy
from mtorch.modules.scripted import (
    SCRIPTED,
    EagerHandsetPolicy,
    HandsetPolicy,
    NearestOnePolicy,
    NearestPolicy,
    OnePolicy,
    OraclePolicy,
    assign_teams,
    robots_needed,
)

ACTION = ("agents", "action")
DELIVERED = ("objects", "delivered")


def _deadlock(make_env, set_state):
    """N = 3, two 3 kg objects: robots 0 and 1 are nearest to object 0, robot 2 to object 1, so
    Nearest's groups (2 and 1 robots) can never lift either. Goals are (9, 5) and (1, 5)."""
    env = make_env(n_robots=3, n_objects=2, action_mode="select", horizon=100)
    td = set_state(
        env,
        robot_pos=[[6.5, 5.5], [6.5, 4.5], [3.5, 5.0]],
        object_pos=[[7.0, 5.0], [3.0, 5.0]],
        mass=[3.0, 3.0],
    )
    return env, td


def test_nearest_deadlocks_where_nearest_one_finishes(make_env, set_state, run_policy):
    env, td = _deadlock(make_env, set_state)
    nearest = run_policy(env, NearestPolicy(), td.clone(), env.cfg.horizon)
    assert len(nearest) == env.cfg.horizon
    last = nearest[-1].get("next")
    assert not last.get(DELIVERED).any()
    assert last.get("truncated").all() and not last.get("terminated").any()

    env, td = _deadlock(make_env, set_state)
    history = run_policy(env, NearestOnePolicy(stuck_threshold=1.0), td, env.cfg.horizon)
    assert history[-1].get(("next", "terminated")).all()
    assert len(history) < env.cfg.horizon
    # a robot that switched keeps its choice while walking away from its nearest object
    actions = torch.stack([h.get(ACTION)[0, :, 0] for h in history])  # [T, N]
    switched = (actions[:, :2] == 1).all(-1).nonzero()
    assert len(switched) > 5, actions.T
    first = switched[0].item()
    assert (actions[first : first + 5, :2] == 1).all()


def test_nearest_picks_the_nearest_undelivered_object(make_env, set_state):
    env = make_env(n_robots=2, n_objects=3, action_mode="select")
    # object 0 is the nearest to both robots but delivered; object 1 is next for robot 0,
    # object 2 for robot 1
    td = set_state(
        env,
        robot_pos=[[5.0, 5.0], [6.0, 6.0]],
        object_pos=[[5.5, 5.5], [4.0, 5.0], [7.0, 7.0]],
        mass=[1.0, 1.0, 1.0],
        delivered=[True, False, False],
    )
    assert NearestPolicy()(td).get(ACTION)[0, :, 0].tolist() == [1, 2]


def test_nearest_matches_a_loop_on_random_states(make_env):
    env = make_env(num_envs=16, n_robots=3, n_objects=5, action_mode="select")
    td = env.reset()
    delivered = torch.rand(16, 5, generator=torch.Generator().manual_seed(0)) < 0.5
    delivered[:, 0] = False  # at least one left
    td.set(DELIVERED, delivered.unsqueeze(-1))
    action = NearestPolicy()(td).get(ACTION)
    robots, objects = td.get(("agents", "position")), td.get(("objects", "position"))
    for s in range(16):
        for i in range(3):
            distances = [
                math.dist(robots[s, i].tolist(), objects[s, l].tolist())
                if not delivered[s, l]
                else math.inf
                for l in range(5)
            ]
            assert action[s, i, 0].item() == distances.index(min(distances))


def test_one_puts_every_robot_on_one_undelivered_object(make_env, run_policy):
    env = make_env(
        num_envs=4, n_robots=3, n_objects=3, heavy_prob=0.0, action_mode="select", horizon=150
    )
    policy = OnePolicy(generator=torch.Generator().manual_seed(0))
    history = run_policy(env, policy, env.reset(), env.cfg.horizon)
    switches = torch.zeros(4, dtype=torch.int64)
    for t, td in enumerate(history):
        action = td.get(ACTION)[..., 0]  # [B, N]
        target = action[:, 0]
        assert (action == target.unsqueeze(-1)).all()  # all robots on the same object
        before = td.get(DELIVERED)[..., 0]  # [B, M] when the action was chosen
        left = ~before.all(-1)
        assert not before.gather(1, target.unsqueeze(-1))[left].any()  # an undelivered one
        if t + 1 < len(history):
            after = td.get(("next",) + DELIVERED)[..., 0]
            change = history[t + 1].get(ACTION)[:, 0, 0] != target
            # the target only changes once it has been delivered
            assert after.gather(1, target.unsqueeze(-1))[change].all()
            switches += change
    assert (switches >= 1).all()  # every scenario delivered at least one object and moved on


def test_one_is_reproducible_from_its_generator(make_env, run_policy):
    def actions(seed):
        env = make_env(num_envs=8, n_objects=4, action_mode="select")
        policy = OnePolicy(generator=torch.Generator().manual_seed(seed))
        return torch.stack([td.get(ACTION) for td in run_policy(env, policy, env.reset(), 5)])

    assert torch.equal(actions(3), actions(3))
    assert not torch.equal(actions(3), actions(4))


def test_handset_action_follows_spec(make_env, run_policy):
    env = make_env(num_envs=8, n_robots=3, n_objects=4, horizon=60)
    k = env.cfg.n_neighbours
    history = run_policy(env, HandsetPolicy(k), env.reset(), env.cfg.horizon)
    moving_seen = stuck_seen = False
    for td in history:
        action = td.get(ACTION)
        assert action.shape == (8, 3, k + 2)
        assert (action >= 0).all() and (action <= 1).all()
        assert (action[..., k:] == 1).all()  # α = β = 1
        selection = td.get(("agents", "selection"))[..., 0]  # [B, N]
        speed = td.get(("objects", "velocity")).norm(dim=-1)  # [B, M]
        moving = speed.gather(1, selection) > 0  # [B, N]
        # while the selected object moves: c = (1, 0.5) on the valid slots
        ladder = torch.tensor([1.0, 0.5])
        valid = td.get(("agents", "observation"))[..., -k:].bool()  # object validity flags
        reference = action[..., :k]
        assert torch.equal(reference[moving], (ladder * valid)[moving])
        # otherwise: c equals its own observed priorities of its K objects (no pull)
        own = td.get(("agents", "observation"))[..., 2 : 2 + k]
        idle = (~moving).unsqueeze(-1) & valid  # [B, N, K]
        assert torch.equal(reference[idle], own[idle])
        moving_seen |= bool(moving.any())
        stuck_seen |= bool((~moving).any())
    assert moving_seen and stuck_seen


def test_handset_finishes_the_nearest_deadlock(make_env, set_state, run_policy):
    env = make_env(n_robots=3, n_objects=2, horizon=150)
    td = set_state(
        env,
        robot_pos=[[6.5, 5.5], [6.5, 4.5], [3.5, 5.0]],
        object_pos=[[7.0, 5.0], [3.0, 5.0]],
        mass=[3.0, 3.0],
    )
    history = run_policy(env, HandsetPolicy(env.cfg.n_neighbours), td, env.cfg.horizon)
    assert history[-1].get(("next", "terminated")).all()
    # communication happened: some robot listened while others sent
    assert any(h.get(("next", "agents", "listens")).any() for h in history)


def test_eager_handset_sends_robots_to_their_own_nearest_objects_at_the_start(
    make_env, set_state, run_policy
):
    """Two 1 kg objects, one robot next to each: SPEC §5's action sends both to object 0 (all
    priorities start at 0), the eager one sends each to its own and pulls less from farther."""
    env = make_env(n_robots=2, n_objects=2, horizon=5)
    place = {"robot_pos": [[3.0, 5.0], [7.5, 5.0]], "object_pos": [[3.5, 5.0], [7.0, 5.0]]}
    place["mass"] = [1.0, 1.0]
    first = run_policy(env, HandsetPolicy(2), set_state(env, **place), 1)[0]
    assert (first.get(("next", "agents", "selection")) == 0).all()
    first = run_policy(env, EagerHandsetPolicy(2), set_state(env, **place), 1)[0]
    assert first.get(("next", "agents", "selection"))[0, :, 0].tolist() == [0, 1]
    reference = first.get(ACTION)[0, :, :2]  # nearest, second nearest
    assert (reference[:, 0] < 1.0).all() and (reference[:, 0] > reference[:, 1]).all()


def test_eager_handset_finishes_where_equal_pulls_tie_for_ever(make_env, set_state, run_policy):
    """Three 3 kg objects on a triangle, robot i already at object i (0.21, 0.25 and 0.29 m from
    it, on the side towards object i + 1). Each pulls towards its own object for the first step,
    then all listen. Equal references would give every object the same mean priority, a consensus
    that ties exactly, and each robot would wait at its own object for ever; the eager reference
    falls with distance, which breaks the tie."""
    env = make_env(n_robots=3, n_objects=3, horizon=200)
    objects = torch.tensor([[5.0, 6.5], [3.701, 4.25], [6.299, 4.25]])
    toward = objects.roll(-1, 0) - objects
    gaps = torch.tensor([[0.21], [0.25], [0.29]])
    robots = objects + gaps * toward / toward.norm(dim=-1, keepdim=True)
    td = set_state(env, robot_pos=robots, object_pos=objects, mass=[3.0, 3.0, 3.0])
    history = run_policy(env, EagerHandsetPolicy(2), td, env.cfg.horizon)
    assert history[-1].get(("next", "terminated")).all()


def test_eager_handset_listens_only_at_its_object(make_env, set_state):
    """Robot 0 stands at an object, robot 1 walks to another: both send, only robot 0 listens, and
    neither pulls (both copy their own priorities)."""
    env = make_env(n_robots=2, n_objects=2, horizon=5)
    td = set_state(
        env,
        robot_pos=[[3.0, 5.0], [6.0, 5.0]],
        object_pos=[[3.2, 5.0], [7.0, 5.0]],
        phi=[[[0.4, 0.3], [0.2, 0.5]]],
    )
    action = EagerHandsetPolicy(2)(td).get(ACTION)[0]  # per robot: c (nearest first), α, β
    assert action[:, 2:].tolist() == [[1.0, 1.0], [1.0, 0.0]]
    assert torch.allclose(action[:, :2], torch.tensor([[0.4, 0.3], [0.5, 0.2]]))


def test_eager_handset_reads_only_the_robots_own_objects(make_env, set_state):
    """What the robot does not observe (its priority of an object beyond its K nearest) does not
    change its action, so a learned actor can imitate it from o_i alone."""
    env = make_env(n_robots=2, n_objects=3, horizon=5)
    place = {
        "robot_pos": [[3.0, 5.0], [7.0, 5.0]],
        "object_pos": [[3.5, 5.0], [4.0, 5.0], [8.0, 5.0]],
    }
    phi = torch.tensor([[[0.01, 0.02, 0.0], [0.0, 0.0, 0.4]]])  # robot 0 has set none yet
    policy = EagerHandsetPolicy(2)
    action = policy(set_state(env, phi=phi, **place)).get(ACTION)
    phi[0, 0, 2] = 0.9  # robot 0's third object
    assert torch.equal(policy(set_state(env, phi=phi, **place)).get(ACTION)[0, 0], action[0, 0])


def _greedy_reference(distance, need, delivered):
    """assign_teams for one scenario with plain loops: distance [M][N], need [M], delivered [M]."""
    m, n = len(distance), len(distance[0])
    free, unstaffed, choice = set(range(n)), {l for l in range(m) if not delivered[l]}, [-1] * n
    while True:
        options = []
        for l in sorted(unstaffed):
            team = sorted(free, key=lambda i: (distance[l][i], i))[: need[l]]
            if len(team) == need[l]:
                options.append((distance[l][team[-1]], l, team))
        if not options:
            break
        _, l, team = min(options, key=lambda o: (o[0], o[1]))
        for i in team:
            choice[i] = l
        free -= set(team)
        unstaffed.discard(l)
    staffed = [l for l in range(m) if not delivered[l] and l not in unstaffed]
    targets = staffed or [l for l in range(m) if not delivered[l]] or list(range(m))
    for i in free:
        choice[i] = min(targets, key=lambda l: (distance[l][i], l))
    return choice


def _random_states(batch, n, m, seed):
    g = torch.Generator().manual_seed(seed)
    distance = torch.rand(batch, m, n, generator=g)
    need = torch.where(torch.rand(batch, m, generator=g) < 0.5, 3, 1)
    delivered = torch.rand(batch, m, generator=g) < 0.3
    return distance, need, delivered


@pytest.mark.parametrize(("n", "m"), [(3, 4), (6, 7), (12, 5)])
def test_oracle_assignment_matches_a_loop_on_random_states(n, m):
    distance, need, delivered = _random_states(32, n, m, seed=n * m)
    choice = assign_teams(distance, need, delivered)
    for s in range(32):
        expected = _greedy_reference(distance[s].tolist(), need[s].tolist(), delivered[s].tolist())
        assert choice[s].tolist() == expected, s


@pytest.mark.parametrize(("n", "m"), [(3, 6), (6, 10), (24, 40)])
def test_oracle_never_leaves_an_object_short_while_idle_robots_exist(n, m):
    """Every object has no robot or at least the robots it needs, and the robots beyond what
    their objects need are too few to staff any object left without robots."""
    distance, need, delivered = _random_states(256, n, m, seed=m)
    choice = assign_teams(distance, need, delivered)  # [B, N]
    count = torch.zeros(256, m, dtype=torch.int64).scatter_add(1, choice, torch.ones_like(choice))
    left = ~delivered.all(-1)
    assert not delivered.gather(1, choice)[left].any()  # never a delivered object
    short = (count > 0) & (count < need)
    assert not short.any()
    surplus = (count - need).clamp_min(0).masked_fill(delivered | (count == 0), 0).sum(-1)
    unstaffed_need = need.masked_fill(delivered | (count > 0), 10**6).amin(-1)  # [B]
    assert (surplus < unstaffed_need).all()


def test_oracle_sends_no_robot_to_an_object_it_cannot_move(make_env, set_state):
    """Two robots: the 3 kg object next to both can never move, so both go to the 1 kg one (the
    nearer robot as its team, the other joining it) rather than wait at the heavy one."""
    env = make_env(n_robots=2, n_objects=2, action_mode="select")
    td = set_state(
        env,
        robot_pos=[[3.0, 5.0], [3.4, 5.0]],
        object_pos=[[3.2, 5.2], [7.0, 5.0]],
        mass=[3.0, 1.0],
    )
    assert OraclePolicy()(td).get(ACTION)[0, :, 0].tolist() == [1, 1]


def test_oracle_staffs_the_nearest_team_first(make_env, set_state):
    """Three robots in a row: the 3 kg object among them is staffed by all three (its team is
    assembled within 0.9 m) before the 1 kg object 3 m away from the nearest robot."""
    env = make_env(n_robots=3, n_objects=2, action_mode="select")
    td = set_state(
        env,
        robot_pos=[[3.0, 5.0], [3.5, 5.0], [4.0, 5.0]],
        object_pos=[[3.2, 5.3], [7.0, 5.0]],
        mass=[3.0, 1.0],
    )
    assert OraclePolicy()(td).get(ACTION)[0, :, 0].tolist() == [0, 0, 0]
    # with the heavy object delivered, one robot (the nearest) carries the light one
    delivered = set_state(env, delivered=[True, False])
    assert OraclePolicy()(delivered).get(ACTION)[0, :, 0].tolist() == [1, 1, 1]


def test_robots_needed_follows_the_capacity_rule():
    mass = torch.tensor([[1.0, 3.0, 2.5, 0.5]])
    assert robots_needed(mass, 1.0).tolist() == [[1, 3, 3, 1]]
    assert robots_needed(mass, 1.5).tolist() == [[1, 2, 2, 1]]


def test_oracle_finishes_the_nearest_deadlock_and_random_trials(make_env, set_state, run_policy):
    env, td = _deadlock(make_env, set_state)
    history = run_policy(env, OraclePolicy(), td, env.cfg.horizon)
    assert history[-1].get(("next", "terminated")).all()
    env = make_env(num_envs=32, n_robots=3, n_objects=4, action_mode="select", horizon=400)
    history = run_policy(env, OraclePolicy(), env.reset(), env.cfg.horizon)
    assert history[-1].get(("next", "terminated")).all()
    for td in history:  # at no step is an object short of robots while it is selected
        choice = td.get(ACTION)[..., 0]
        need = robots_needed(td.get(("objects", "mass"))[..., 0], env.cfg.capacity)
        count = torch.zeros_like(need).scatter_add(1, choice, torch.ones_like(choice))
        assert not ((count > 0) & (count < need)).any()


@pytest.mark.parametrize("name", sorted(SCRIPTED))
def test_make_policy_builds_each_scripted_policy_for_its_action_mode(name, tiny_cfg):
    method = MethodConfig(policy=name, stuck_threshold=2.0)
    policy = make_policy(name, method, method.env_config(tiny_cfg))
    assert isinstance(policy, SCRIPTED[name])
    assert method.action_mode == SCRIPTED[name].action_mode
    assert method.env_config(tiny_cfg).action_mode == policy.action_mode
    if name == "nearest_one":
        assert policy.stuck_threshold == 2.0
