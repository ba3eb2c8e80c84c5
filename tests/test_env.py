"""The transport environment (SPEC §1–2): specs, shapes, physics, priority dynamics, resets,
seeding, and every vectorised kernel against a plain per-scenario loop."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from mtorch.envs.transport import (
    TransportConfig,
    TransportEnv,
    communication_gates,
    goal_positions,
    integrate_priorities,
    nearest_objects,
    nearest_robots,
    observation_layout,
    observation_scaling,
    observe,
    physics_period,
    select_objects,
)
from mtorch.modules.actor import ObservationScale

VARIANTS = {
    "ours": {},
    "local": {"global_comm": False},
    "nocom": {"global_comm": False, "observe_priorities": False},
    "nodynamics": {"global_comm": False, "observe_priorities": False, "priority_dynamics": False},
    "select": {"action_mode": "select"},
}
"""The environment variants of SPEC §3, as TransportConfig changes."""

CPU = torch.device("cpu")


def _tensor(rows, dtype=torch.float32) -> torch.Tensor:
    """One scenario's values as a batch of one."""
    return torch.tensor(rows, dtype=dtype).unsqueeze(0)


def _action(env: TransportEnv, rows) -> TensorDict:
    dtype = torch.int64 if env.cfg.action_mode == "select" else torch.float32
    action = torch.as_tensor(rows, dtype=dtype).reshape(env.full_action_spec[env.action_key].shape)
    return TensorDict({env.action_key: action}, batch_size=[env.num_envs])


# --------------------------------------------------------------------------------------------
# Specs and shapes
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("num_envs", [1, 4])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_check_env_specs(make_env, variant, num_envs):
    torch.manual_seed(0)  # check_env_specs draws actions from the global generator
    check_env_specs(make_env(num_envs=num_envs, **VARIANTS[variant]))


def _expected_shapes(cfg: TransportConfig, b: int) -> dict:
    n, m, f, i, bl = cfg.n_robots, cfg.n_objects, torch.float32, torch.int64, torch.bool
    return {
        ("agents", "observation"): ((b, n, cfg.obs_dim), f),
        ("agents", "position"): ((b, n, 2), f),
        ("agents", "phi"): ((b, n, m), f),
        ("agents", "selection"): ((b, n, 1), i),
        ("agents", "sends"): ((b, n, 1), bl),
        ("agents", "listens"): ((b, n, 1), bl),
        ("agents", "stuck_time"): ((b, n, 1), f),
        ("objects", "position"): ((b, m, 2), f),
        ("objects", "velocity"): ((b, m, 2), f),
        ("objects", "mass"): ((b, m, 1), f),
        ("objects", "delivered"): ((b, m, 1), bl),
        ("info", "r1"): ((b, 1), f),
        ("info", "r2"): ((b, 1), f),
        ("info", "n_moving"): ((b, 1), f),
        ("agents", "done"): ((b, n, 1), bl),
        ("agents", "terminated"): ((b, n, 1), bl),
        "done": ((b, 1), bl),
        "terminated": ((b, 1), bl),
        "truncated": ((b, 1), bl),
    }


@pytest.mark.parametrize("num_envs", [1, 4])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_shapes_of_every_key(make_env, random_actions, variant, num_envs):
    env = make_env(num_envs=num_envs, **VARIANTS[variant])
    cfg, b, n = env.cfg, num_envs, env.cfg.n_robots
    expected = _expected_shapes(cfg, b)
    reset = env.reset()
    assert set(reset.keys(True, True)) == set(expected)
    for key, (shape, dtype) in expected.items():
        assert reset.get(key).shape == shape, key
        assert reset.get(key).dtype == dtype, key

    action = random_actions(env, torch.Generator().manual_seed(0))
    width, dtype = (
        (cfg.action_dim, torch.float32) if cfg.action_mode == "priority" else (1, torch.int64)
    )
    assert (
        action.get(env.action_key).shape
        == env.full_action_spec[env.action_key].shape
        == (b, n, width)
    )
    assert env.full_action_spec[env.action_key].dtype == dtype
    after = env.step(reset.update(action)).get("next")
    expected[("agents", "reward")] = ((b, n, 1), torch.float32)
    assert set(after.keys(True, True)) == set(expected)
    for key, (shape, dtype) in expected.items():
        assert after.get(key).shape == shape, key
        assert after.get(key).dtype == dtype, key

    torch.manual_seed(0)
    rollout = env.rollout(3)
    assert rollout.batch_size == (b, 3)
    assert rollout.get(("next", "agents", "reward")).shape == (b, 3, n, 1)
    assert rollout.get(("next", "done")).shape == (b, 3, 1)


def test_observation_size_follows_k_and_variant():
    k = 3
    ours = TransportConfig(n_neighbours=k)
    nocom = TransportConfig(n_neighbours=k, observe_priorities=False)
    # own pos, own φ(K), robots: pos(2K) φ(K·K) flag(K), objects: pos vel goal (6K) flag(K)
    assert ours.obs_dim == 2 + k + 2 * k + k * k + k + 6 * k + k
    assert nocom.obs_dim == 2 + 2 * k + k + 6 * k + k
    # independent of N and M, so one actor runs any cell
    assert TransportConfig(n_robots=6, n_objects=10, n_neighbours=k).obs_dim == ours.obs_dim


def test_truncated_at_horizon(make_env, random_actions, next_step):
    env = make_env(num_envs=2, horizon=3, heavy_prob=1.0)  # nothing gets delivered in 3 s
    td, g = env.reset(), torch.Generator().manual_seed(0)
    for step in range(3):
        td = env.step(td.update(random_actions(env, g)))
        last = step == 2
        assert td.get(("next", "truncated")).all() == last
        assert td.get(("next", "done")).all() == last
        assert not td.get(("next", "terminated")).any()
        td = next_step(env, td)


def test_done_and_terminated_are_repeated_per_robot(make_env, random_actions, next_step):
    env = make_env(num_envs=3, n_robots=2, n_objects=1, horizon=40)
    assert ("agents", "done") in env.done_keys and ("agents", "terminated") in env.done_keys
    td, g = env.reset(), torch.Generator().manual_seed(0)
    seen = set()
    for _ in range(40):
        td = env.step(td.update(random_actions(env, g)))
        after = td.get("next")
        for key in ("done", "terminated"):
            root = after.get(key)  # [B, 1]
            assert torch.equal(after.get(("agents", key)), root.unsqueeze(1).expand(3, 2, 1))
            seen.update(root.flatten().tolist())
        if after.get("done").all():
            break
        td = next_step(env, td)
    assert seen == {False, True}  # both values were exercised


# --------------------------------------------------------------------------------------------
# Physics, on hand-built states
# --------------------------------------------------------------------------------------------


def _one_period(cfg, robots, objects, mass, selection, delivered=None):
    m = len(objects)
    delivered = [False] * m if delivered is None else delivered
    return physics_period(
        _tensor(robots),
        _tensor(objects),
        _tensor(mass),
        _tensor(delivered, torch.bool),
        _tensor(selection, torch.int64),
        goal_positions(cfg, CPU),
        cfg,
    )


def test_goals_evenly_spaced_on_circle():
    cfg = TransportConfig(n_objects=4)
    expected = torch.tensor([[9.0, 5.0], [5.0, 9.0], [1.0, 5.0], [5.0, 1.0]])
    torch.testing.assert_close(goal_positions(cfg, CPU), expected, atol=1e-5, rtol=0)


def test_light_object_moves_with_one_robot():
    cfg = TransportConfig(n_robots=1, n_objects=1)  # goal 0 at (9, 5): straight along +x
    robot, obj, _ = _one_period(cfg, [[6.9, 5.0]], [[7.0, 5.0]], [1.0], [0])
    step = cfg.object_speed * cfg.period
    torch.testing.assert_close(obj[0, 0], torch.tensor([7.0 + step, 5.0]))
    torch.testing.assert_close(robot[0, 0], torch.tensor([6.9 + step, 5.0]))  # carried with it


def test_object_ignores_a_robot_in_contact_that_selected_another():
    cfg = TransportConfig(n_robots=1, n_objects=2)
    _, obj, _ = _one_period(cfg, [[6.9, 5.0]], [[7.0, 5.0], [3.0, 3.0]], [1.0, 1.0], [1])
    torch.testing.assert_close(obj[0, 0], torch.tensor([7.0, 5.0]), atol=0, rtol=0)


@pytest.mark.parametrize("crew", [1, 2, 3])
def test_heavy_object_needs_three_robots(crew):
    cfg = TransportConfig(n_robots=3, n_objects=2)  # goal 0 at (9, 5)
    robots = [[6.9, 5.0], [7.0, 5.1], [7.0, 4.9]]  # all three in contact with object 0
    selection = [0] * crew + [1] * (3 - crew)  # the others selected the far object
    robot, obj, _ = _one_period(cfg, robots, [[7.0, 5.0], [3.0, 3.0]], [3.0, 1.0], selection)
    shift = obj[0, 0] - torch.tensor([7.0, 5.0])  # object 0's displacement
    if crew == 3:
        torch.testing.assert_close(shift, torch.tensor([cfg.object_speed * cfg.period, 0.0]))
        carried = robot[0] - torch.tensor(robots)
        torch.testing.assert_close(carried, shift.expand(3, 2))  # the crew moves with it
    else:
        assert torch.equal(shift, torch.zeros(2))


def test_only_robots_in_contact_count():
    cfg = TransportConfig(n_robots=1, n_objects=1)
    robot, obj, _ = _one_period(cfg, [[6.0, 5.0]], [[7.0, 5.0]], [1.0], [0])  # 1 m away
    assert torch.equal(obj[0, 0], torch.tensor([7.0, 5.0]))
    # walked 0.25 m straight at it, not yet at the contact radius
    torch.testing.assert_close(robot[0, 0], torch.tensor([6.0 + cfg.robot_speed, 5.0]))


def test_robot_stops_at_contact_radius():
    cfg = TransportConfig(n_robots=1, n_objects=1)
    robot, obj = _tensor([[3.0, 3.0]]), _tensor([[5.0, 4.0]])
    mass, delivered, sel = _tensor([3.0]), _tensor([False], torch.bool), _tensor([0], torch.int64)
    goals = goal_positions(cfg, CPU)
    for _ in range(20):
        robot, obj, delivered = physics_period(robot, obj, mass, delivered, sel, goals, cfg)
    assert (robot - obj).norm().item() == pytest.approx(cfg.contact_radius, abs=1e-5)
    assert torch.equal(obj, _tensor([[5.0, 4.0]]))  # 3 kg, alone: never moved


@pytest.mark.parametrize("fast", [False, True])
def test_objects_never_overshoot_their_goal(fast):
    changes = {"object_speed": 1.0, "delivery_tolerance": 1e-3} if fast else {}
    cfg = TransportConfig(n_robots=1, n_objects=1, **changes)
    b = 16
    g = torch.Generator().manual_seed(1)
    goals = goal_positions(cfg, CPU)
    obj = 2.0 + 6.0 * torch.rand(b, 1, 2, generator=g)
    start = obj.clone()
    robot = obj + torch.tensor([0.1, 0.0])  # in contact
    mass, delivered = torch.ones(b, 1), torch.zeros(b, 1, dtype=torch.bool)
    sel = torch.zeros(b, 1, dtype=torch.int64)
    axis = (goals - start) / (goals - start).norm(dim=-1, keepdim=True)  # unit start → goal
    distance = (goals - obj).norm(dim=-1)
    for _ in range(60):  # 60 s at 0.25 m/s covers the 7.7 m diagonal of the arena
        robot, obj, delivered = physics_period(robot, obj, mass, delivered, sel, goals, cfg)
        now = (goals - obj).norm(dim=-1)
        assert (now <= distance + 1e-6).all()  # monotone
        assert (((goals - obj) * axis).sum(-1) >= -1e-5).all()  # never past the goal
        distance = now
    assert delivered.all()
    assert (distance < cfg.delivery_tolerance).all()
    if fast:  # the last sub-step covers exactly what is left: lands on the goal
        torch.testing.assert_close(obj, goals.expand(b, 1, 2), atol=1e-5, rtol=0)


def test_delivered_object_stays_put_and_priority_is_zeroed(make_env, set_state, next_step):
    env = make_env(n_robots=2, n_objects=2)  # goal 0 at (9, 5), goal 1 at (1, 5)
    td = set_state(
        env,
        robot_pos=[[8.8, 5.0], [4.0, 4.0]],
        object_pos=[[8.9, 5.0], [5.0, 3.0]],
        mass=[1.0, 1.0],
        phi=[[1.0, 0.0], [1.0, 0.0]],
    )
    # every robot wants object 0 as much as it can, step after step
    push = _action(env, [[1.0, 1.0, 1.0, 1.0]] * 2)
    td = env.step(td.update(push))
    after = td.get("next")
    assert after.get(("objects", "delivered"))[0, :, 0].tolist() == [True, False]
    assert (after.get(("agents", "phi"))[0, :, 0] == 0).all()
    assert after.get(("info", "r1")).item() == 1.0
    reward = after.get(("agents", "reward"))
    expected = 1.0 + env.cfg.motion_weight * after.get(("info", "r2")).item()
    assert torch.allclose(reward, torch.full_like(reward, expected))  # shared by every robot
    where = after.get(("objects", "position"))[0, 0].clone()
    for _ in range(5):
        td = env.step(next_step(env, td).update(push))
        after = td.get("next")
        assert torch.equal(after.get(("objects", "position"))[0, 0], where)
        assert torch.equal(after.get(("objects", "velocity"))[0, 0], torch.zeros(2))
        assert after.get(("objects", "delivered"))[0, 0, 0]
        assert (after.get(("agents", "phi"))[0, :, 0] == 0).all()
        assert (after.get(("agents", "selection"))[0] == 1).all()  # out of play
        assert after.get(("info", "r1")).item() == 0.0  # delivery is rewarded once


def test_reward_terms_motion_count_and_stuck_time(make_env, set_state, next_step):
    env = make_env(n_robots=3, n_objects=3, action_mode="select")
    # robots 0 and 1 each at a light object, robot 2 alone at a heavy one
    td = set_state(
        env,
        robot_pos=[[4.9, 5.0], [5.0, 3.9], [6.0, 6.9]],
        object_pos=[[5.0, 5.0], [5.0, 4.0], [6.0, 7.0]],
        mass=[1.0, 1.0, 3.0],
    )
    act = _action(env, [[0], [1], [2]])
    for step in (1, 2):
        td = env.step(td.update(act))
        after = td.get("next")
        speed = after.get(("objects", "velocity")).norm(dim=-1)[0]  # [M] m/s
        assert speed.tolist() == pytest.approx([env.cfg.object_speed] * 2 + [0.0], abs=1e-5)
        assert after.get(("info", "n_moving")).item() == 2
        assert after.get(("info", "r2")).item() == pytest.approx(speed.sum().item(), abs=1e-6)
        assert after.get(("info", "r1")).item() == 0
        reward = after.get(("agents", "reward"))[0, :, 0]
        assert reward.tolist() == pytest.approx([env.cfg.motion_weight * speed.sum().item()] * 3)
        # stuck: at the selected object, which did not move; one period per step
        assert after.get(("agents", "stuck_time"))[0, :, 0].tolist() == [0.0, 0.0, float(step)]
        td = next_step(env, td)


def test_priority_actions_are_clipped_to_the_unit_box(make_env, td_equal):
    outputs = []
    for scale in (1.0, 3.0):  # (c, α, β) in [-1, 2] clipped must equal the same action clipped
        env = make_env(num_envs=4, seed=2)
        td = env.reset()
        raw = torch.rand(4, 3, 4, generator=torch.Generator().manual_seed(0)) * 3 - 1
        action = raw.clamp(0, 1) if scale == 1.0 else raw
        outputs.append(env.step(td.set(env.action_key, action)).get("next"))
    assert td_equal(*outputs)


# --------------------------------------------------------------------------------------------
# Priority dynamics
# --------------------------------------------------------------------------------------------


def _no_comm(b: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.zeros(b, n, dtype=torch.bool), torch.zeros(b, n, dtype=torch.bool)


def test_priorities_converge_to_reference_with_time_constant_1_over_k():
    cfg = TransportConfig()
    b, n, m = 2, cfg.n_robots, cfg.n_objects
    g = torch.Generator().manual_seed(0)
    phi0, c = torch.rand(b, n, m, generator=g), torch.rand(b, n, m, generator=g)
    pulled = torch.rand(b, n, m, generator=g) < 0.5
    sends, listens = _no_comm(b, n)
    phi = phi0
    seconds = round(1.0 / cfg.k_phi)  # one time constant, 5 s
    for _ in range(seconds):
        phi = integrate_priorities(phi, c, pulled, sends, listens, cfg)
    steps = seconds * cfg.substeps
    euler = c + (phi0 - c) * (1 - cfg.k_phi * cfg.dt) ** steps
    exact = c + (phi0 - c) * math.exp(-1.0)  # 1 - e^-1 of the way
    torch.testing.assert_close(phi[pulled], euler[pulled], atol=1e-5, rtol=0)
    torch.testing.assert_close(phi[pulled], exact[pulled], atol=1e-2, rtol=0)
    assert torch.equal(phi[~pulled], phi0[~pulled])  # no pull and no listening: unchanged
    for _ in range(60):
        phi = integrate_priorities(phi, c, pulled, sends, listens, cfg)
    torch.testing.assert_close(phi[pulled], c[pulled], atol=1e-4, rtol=0)


def test_without_dynamics_phi_jumps_to_reference():
    cfg = TransportConfig(priority_dynamics=False)
    g = torch.Generator().manual_seed(0)
    phi0, c = torch.rand(2, 3, 6, generator=g), torch.rand(2, 3, 6, generator=g)
    pulled = torch.rand(2, 3, 6, generator=g) < 0.5
    phi = integrate_priorities(phi0, c, pulled, *_no_comm(2, 3), cfg)
    assert torch.equal(phi[pulled], c[pulled])
    assert torch.equal(phi[~pulled], phi0[~pulled])


def test_everyone_sending_and_listening_reaches_consensus():
    cfg = TransportConfig()
    b, n, m = 3, cfg.n_robots, cfg.n_objects
    phi = torch.rand(b, n, m, generator=torch.Generator().manual_seed(0))
    no_pull = torch.zeros(b, n, m, dtype=torch.bool)
    everyone = torch.ones(b, n, dtype=torch.bool)
    mean = phi.mean(1)
    spread = phi.amax(1) - phi.amin(1)  # [B, M]
    # each sub-step shrinks every robot's gap to the mean by (1 - k·dt·N)
    factor = (1 - cfg.k_phi * cfg.dt * n) ** cfg.substeps
    for _ in range(30):
        phi = integrate_priorities(phi, phi, no_pull, everyone, everyone, cfg)
        now = phi.amax(1) - phi.amin(1)
        assert (now <= spread + 1e-7).all()
        torch.testing.assert_close(now, spread * factor, atol=1e-6, rtol=1e-4)
        torch.testing.assert_close(phi.mean(1), mean, atol=1e-5, rtol=0)  # sum preserved
        spread = now
    assert spread.max() < 1e-5


def test_listeners_take_the_senders_priorities():
    cfg = TransportConfig()
    phi0 = torch.rand(1, 3, 6, generator=torch.Generator().manual_seed(0))
    no_pull = torch.zeros(1, 3, 6, dtype=torch.bool)
    sends = torch.tensor([[True, False, False]])
    listens = torch.tensor([[False, True, False]])
    phi = phi0
    for _ in range(40):
        phi = integrate_priorities(phi, phi, no_pull, sends, listens, cfg)
    assert torch.equal(phi[0, 0], phi0[0, 0])  # the sender does not listen
    assert torch.equal(phi[0, 2], phi0[0, 2])  # robot 2 neither sends nor listens
    torch.testing.assert_close(phi[0, 1], phi0[0, 0], atol=1e-3, rtol=0)


def test_communication_gates_close_while_the_selected_object_moves():
    alpha = torch.tensor([[0.9, 0.9, 0.1, 0.9]])
    beta = torch.tensor([[0.9, 0.1, 0.9, 0.9]])
    moved = torch.tensor([[False, False, False, True]])
    sends, listens = communication_gates(alpha, beta, moved, global_comm=True)
    assert sends.tolist() == [[True, True, False, False]]
    assert listens.tolist() == [[True, False, True, False]]
    sends, listens = communication_gates(alpha, beta, moved, global_comm=False)
    assert sends.tolist() == [[True, True, False, False]]
    assert not listens.any()  # Local: nobody listens
    # exactly 0.5 is not "> 0.5"
    sends, listens = communication_gates(
        torch.tensor([[0.5]]), torch.tensor([[0.5]]), torch.tensor([[False]]), True
    )
    assert not sends.any() and not listens.any()


@pytest.mark.parametrize("variant", ["ours", "local"])
def test_gates_in_env_follow_the_selected_objects_motion(make_env, set_state, next_step, variant):
    env = make_env(n_robots=2, n_objects=2, **VARIANTS[variant])  # goals (9, 5) and (1, 5)
    # robot 0 in contact with light object 0, which it already prefers; robot 1 1.5 m from
    # object 1, both far from anything else
    td = set_state(
        env,
        robot_pos=[[5.9, 5.0], [3.0, 6.5]],
        object_pos=[[6.0, 5.0], [3.0, 5.0]],
        mass=[1.0, 1.0],
        phi=[[1.0, 0.0], [0.0, 1.0]],
    )
    # robot 0 sends and listens; robot 1 keeps c on its object, sends and listens
    gates_open = _action(env, [[1.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, 1.0]])
    td = env.step(td.update(gates_open))
    first = td.get("next")
    # at reset nothing moved: both gates open (listening only with global communication)
    assert first.get(("agents", "sends"))[0, :, 0].tolist() == [True, True]
    assert first.get(("agents", "listens"))[0, :, 0].tolist() == [variant == "ours"] * 2
    assert first.get(("agents", "selection"))[0, :, 0].tolist() == [0, 1]
    assert first.get(("objects", "velocity"))[0, 0].norm() > 0  # robot 0 carried object 0
    td = env.step(next_step(env, td).update(gates_open))
    second = td.get("next")
    # robot 0's object moved in the last period: it neither sends nor listens
    assert second.get(("agents", "sends"))[0, :, 0].tolist() == [False, True]
    assert second.get(("agents", "listens"))[0, :, 0].tolist() == [False, variant == "ours"]


def test_non_listener_ignores_broadcast_in_env(make_env, set_state):
    env = make_env(n_robots=2, n_objects=2)
    td = set_state(
        env,
        robot_pos=[[4.0, 4.0], [6.0, 6.0]],
        object_pos=[[3.0, 3.0], [7.0, 7.0]],
        mass=[3.0, 3.0],
        phi=[[0.2, 0.7], [0.9, 0.1]],
    )
    # robot 0 sends only, robot 1 listens only; both keep c equal to their own priorities
    own = td.get(("agents", "phi")).gather(2, env._state["object_index"])[0]
    action = torch.cat([own, torch.tensor([[1.0, 0.0], [0.0, 1.0]])], -1)
    after = env.step(td.update(_action(env, action))).get("next")
    phi = after.get(("agents", "phi"))[0]
    torch.testing.assert_close(phi[0], torch.tensor([0.2, 0.7]))  # deaf to robot 1
    # robot 1 is pulled equally to its own start and to robot 0: halfway, at rate 2 k_φ
    sender, start = torch.tensor([0.2, 0.7]), torch.tensor([0.9, 0.1])
    gap = (1 - 2 * env.cfg.k_phi * env.cfg.dt) ** env.cfg.substeps
    expected = (sender + start) / 2 + (start - sender) / 2 * gap
    torch.testing.assert_close(phi[1], expected, atol=1e-5, rtol=0)


# Padding slots point at object 0: they must not overwrite object 0's own c and pull.
@pytest.mark.parametrize("left", [1, 0])
def test_reference_pulls_the_last_object_whatever_its_index(make_env, set_state, left):
    env = make_env(n_robots=1, n_objects=2)  # K = 2 > one object left
    delivered = [True, True]
    delivered[left] = False
    td = set_state(
        env,
        robot_pos=[[5.0, 5.0]],
        object_pos=[[4.0, 4.0], [6.0, 6.0]],
        mass=[3.0, 3.0],
        delivered=delivered,
    )
    after = env.step(td.update(_action(env, [[1.0, 1.0, 0.0, 0.0]]))).get("next")
    pulled = 1 - (1 - env.cfg.k_phi * env.cfg.dt) ** env.cfg.substeps  # 0 → c = 1
    assert after.get(("agents", "phi"))[0, 0, left].item() == pytest.approx(pulled, abs=1e-5)


def test_reference_pulls_when_fewer_objects_than_neighbour_slots(make_env, set_state):
    env = make_env(n_robots=1, n_objects=1, n_neighbours=2)
    td = env.reset()
    after = env.step(td.update(_action(env, [[1.0, 1.0, 0.0, 0.0]]))).get("next")
    assert after.get(("agents", "phi"))[0, 0, 0].item() > 0.1


def test_robot_can_select_object_0_when_fewer_than_k_remain(make_env, set_state, next_step):
    env = make_env(n_robots=1, n_objects=3, n_neighbours=3)
    # object 0 is the nearest of the two left; φ starts in favour of object 1
    td = set_state(
        env,
        robot_pos=[[5.0, 5.0]],
        object_pos=[[5.5, 5.0], [3.0, 3.0], [7.0, 7.0]],
        mass=[3.0, 3.0, 3.0],
        delivered=[False, False, True],
        phi=[[0.0, 0.5, 0.0]],
    )
    want_nearest = _action(env, [[1.0, 0.0, 0.0, 0.0, 0.0]])  # c = 1 for the nearest, 0 else
    for _ in range(15):
        td = next_step(env, env.step(td.update(want_nearest)))
    assert td.get(("agents", "selection")).item() == 0


# --------------------------------------------------------------------------------------------
# Resets and seeding
# --------------------------------------------------------------------------------------------


def _run(env, random_actions, next_step, steps, seed, td=None):
    g = torch.Generator().manual_seed(seed)
    td = env.reset() if td is None else td
    history = []
    for _ in range(steps):
        td = env.step(td.update(random_actions(env, g)))
        history.append(td.clone())
        td = next_step(env, td)
    return history, td


@pytest.mark.parametrize("variant", ["ours", "select"])
def test_partial_reset_leaves_other_scenarios_bit_identical(
    make_env, random_actions, next_step, td_equal, variant
):
    env = make_env(num_envs=4, **VARIANTS[variant])
    _, td = _run(env, random_actions, next_step, 3, seed=0)
    before = td.clone()
    mask = torch.tensor([True, False, True, False])
    out = env._reset(TensorDict(_reset=mask.unsqueeze(-1), batch_size=[4]))
    keep = ~mask
    assert td_equal(out[keep], before.select(*out.keys(True, True))[keep])
    # the reset scenarios did start afresh
    fresh = out[mask]
    assert not (fresh.get(("agents", "position")) == before.get(("agents", "position"))[mask]).all()
    assert (fresh.get(("agents", "phi")) == 0).all()
    assert (fresh.get(("agents", "stuck_time")) == 0).all()
    assert (fresh.get(("objects", "velocity")) == 0).all()
    assert not fresh.get(("objects", "delivered")).any()
    assert not fresh.get("done").any()


def test_partial_reset_then_steps_match_a_run_without_reset(
    make_env, random_actions, next_step, td_equal
):
    control, reset = make_env(num_envs=4, seed=5), make_env(num_envs=4, seed=5)
    _, td_control = _run(control, random_actions, next_step, 3, seed=1)
    _, td_reset = _run(reset, random_actions, next_step, 3, seed=1)
    mask = torch.tensor([[False], [True], [False], [False]])
    td_reset = reset.reset(td_reset.set("_reset", mask))  # the user-facing, torchrl path
    keep = ~mask.squeeze(-1)
    assert td_equal(td_reset[keep], td_control[keep])
    ran_control, _ = _run(control, random_actions, next_step, 4, seed=2, td=td_control)
    ran_reset, _ = _run(reset, random_actions, next_step, 4, seed=2, td=td_reset)
    for a, b in zip(ran_control, ran_reset):
        assert td_equal(a[keep], b[keep])
        assert not torch.equal(
            a.get(("next", "agents", "position"))[1], b.get(("next", "agents", "position"))[1]
        )


@pytest.mark.parametrize("variant", ["ours", "nodynamics", "select"])
def test_same_seed_same_rollout_other_seed_differs(
    make_env, random_actions, next_step, td_equal, variant
):
    changes = VARIANTS[variant]
    first, _ = _run(make_env(num_envs=3, seed=11, **changes), random_actions, next_step, 20, 0)
    again, _ = _run(make_env(num_envs=3, seed=11, **changes), random_actions, next_step, 20, 0)
    other, _ = _run(make_env(num_envs=3, seed=12, **changes), random_actions, next_step, 20, 0)
    assert all(td_equal(a, b) for a, b in zip(first, again))
    assert not torch.equal(
        first[0].get(("agents", "position")), other[0].get(("agents", "position"))
    )
    assert not all(td_equal(a, b) for a, b in zip(first, other))


def test_set_seed_reproduces_the_constructor_seed(make_env, td_equal):
    env = make_env(num_envs=2, seed=0)
    env.reset()
    env.set_seed(7)
    assert td_equal(env.reset(), make_env(num_envs=2, seed=7).reset())


def test_initial_state_is_drawn_per_spec(make_env):
    env = make_env(num_envs=512, heavy_prob=0.25)
    td = env.reset()
    for key in (("agents", "position"), ("objects", "position")):
        pos = td.get(key)
        assert pos.min() >= env.cfg.arena_low and pos.max() <= env.cfg.arena_high
    mass = td.get(("objects", "mass"))
    assert set(mass.unique().tolist()) == {1.0, 3.0}
    assert (mass == 3.0).float().mean().item() == pytest.approx(0.25, abs=0.04)
    assert (td.get(("agents", "phi")) == 0).all()  # [ours] φ starts at 0


def test_without_a_seed_each_env_draws_its_own(make_env):
    torch.manual_seed(0)
    state = torch.get_rng_state()
    first, second = (TransportEnv(make_env().cfg, num_envs=2) for _ in range(2))
    assert torch.equal(torch.get_rng_state(), state)  # the global generator is left alone
    assert first.seed != second.seed
    assert not torch.equal(
        first.reset()["agents", "position"], second.reset()["agents", "position"]
    )
    # the drawn seed reproduces the env
    again = TransportEnv(first.cfg, num_envs=2, seed=first.seed)
    assert torch.equal(again.reset()["agents", "position"], first._state["robot_pos"])


def _workers_differ(batched) -> bool:
    try:
        position = batched.reset().get(("agents", "position"))  # [workers, B, N, 2]
    finally:
        batched.close()
    return not torch.equal(position[0], position[1])


def test_serial_env_workers_without_set_seed_differ(tiny_cfg):
    assert _workers_differ(SerialEnv(2, lambda: TransportEnv(tiny_cfg, num_envs=2)))


@pytest.mark.slow
def test_parallel_env_workers_without_set_seed_differ(tiny_cfg):
    assert _workers_differ(ParallelEnv(2, lambda: TransportEnv(tiny_cfg, num_envs=2)))


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"n_robots": True}, "env.n_robots=True must be an integer"),
        ({"substeps": 10.0}, "env.substeps=10.0 must be an integer"),
        ({"object_speed": math.inf}, "env.object_speed=inf must be a finite number"),
        ({"heavy_prob": math.nan}, "env.heavy_prob=nan must be a finite number"),
        ({"k_phi": "0.2"}, "env.k_phi='0.2' must be a finite number"),
        ({"capacity": False}, "env.capacity=False must be a finite number"),
        ({"goal_center": [math.nan, 5.0]}, r"env.goal_center=\[nan, 5.0\] must be \[x, y\]"),
        ({"goal_center": [5.0, 5.0, 1.0]}, r"env.goal_center=\[5.0, 5.0, 1.0\] must be"),
        ({"light_mass": 4.0}, "env.light_mass=4.0 must not exceed heavy_mass=3.0"),
        ({"global_comm": 1}, "env.global_comm=1 must be true or false"),
        ({"fused_kernel": "yes"}, "env.fused_kernel='yes' must be true or false"),
        ({"fused_kernel": True, "compile_kernels": True}, "compile_kernels=True has no effect"),
    ],
)
def test_bad_config_values_are_rejected_by_name(changes, match):
    with pytest.raises(ValueError, match=match):
        TransportConfig(**changes)


def _devices(env: TransportEnv) -> dict[str, torch.device]:
    """The device of every tensor, tensordict and generator the env holds."""
    held = {}
    for name, value in {**vars(env), **dict(env.named_buffers())}.items():
        if isinstance(value, (torch.Tensor, TensorDictBase, torch.Generator)):
            held[name] = torch.device(value.device)
    return held


def test_everything_the_env_holds_moves_with_it(make_env):
    env = make_env(num_envs=2)
    env.reset()
    held = _devices(env)
    assert {"goals", "rng", "_state"} <= set(held)
    for target in ["cpu"] + (["cuda"] if torch.cuda.is_available() else []):
        env.to(target)
        device = torch.device(target)
        assert env.device.type == device.type
        assert {name: d.type for name, d in _devices(env).items()} == dict.fromkeys(
            held, device.type
        )
        assert env.full_observation_spec[("agents", "observation")].device.type == device.type
        env.rollout(2)  # and it still steps there


def test_observation_scaling_is_the_actors(make_env, random_actions, next_step):
    cfg = make_env().cfg
    shift, scale = observation_scaling(cfg)
    layout = observation_layout(cfg)
    module = ObservationScale(cfg)
    assert set(module.state_dict()) == {"shift", "scale"}
    assert torch.equal(module.shift, shift) and torch.equal(module.scale, scale)
    # the numbers the published checkpoints were trained with
    assert shift[layout["own_position"]].tolist() == [5.0, 5.0]
    assert (shift[layout["own_position"].stop :] == 0).all()
    for name in ("own_position", "robot_position", "object_position", "goal_position"):
        assert (scale[layout[name]] == torch.tensor(2.0 / 6.0)).all()
    assert (scale[layout["object_velocity"]] == torch.tensor(1.0 / 0.25)).all()
    assert (scale[layout["own_priority"]] == 1).all() and (scale[layout["object_valid"]] == 1).all()
    env = make_env(num_envs=3)
    td, _ = env.reset(), None
    td = next_step(env, env.step(td.update(random_actions(env, torch.Generator().manual_seed(0)))))
    obs = td.get(("agents", "observation"))
    assert torch.equal(env.scale_observation(obs), module(obs))


# --------------------------------------------------------------------------------------------
# Bad actions
# --------------------------------------------------------------------------------------------


def test_nan_action_is_rejected(make_env):
    env = make_env()
    td = env.reset()
    action = torch.full(env.full_action_spec[env.action_key].shape, 0.5)
    action[0, 1, 0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(td.set(env.action_key, action))


@pytest.mark.parametrize("index", [-1, 4])
def test_out_of_range_selection_is_rejected(make_env, index):
    env = make_env(action_mode="select")  # M = 4
    td = env.reset()
    action = torch.zeros(env.full_action_spec[env.action_key].shape, dtype=torch.int64)
    action[0, 2, 0] = index
    with pytest.raises(ValueError, match=rf"\[0, 3\].*{index}"):
        env.step(td.set(env.action_key, action))


def _priority_action(env: TransportEnv, **kw) -> torch.Tensor:
    return torch.full(env.full_action_spec[env.action_key].shape, 0.5, **kw)


@pytest.mark.parametrize(
    "make_action, error, match",
    [
        (lambda a: a[..., :3], ValueError, r"expected shape \(1, 3, 4\), got \(1, 3, 3\)"),
        (lambda a: torch.cat([a, a[..., :1]], -1), ValueError, r"expected shape .*got \(1, 3, 5\)"),
        (lambda a: a[..., None], ValueError, r"expected shape .*got \(1, 3, 4, 1\)"),
        (lambda a: a.long(), TypeError, "expected float32 .*got torch.int64"),
        (lambda a: a.bool(), TypeError, "expected float32 .*got torch.bool"),
        (lambda a: a.index_fill(2, torch.tensor([1]), math.inf), ValueError, "finite.*inf"),
    ],
)
def test_bad_priority_actions_are_rejected_with_what_was_expected(
    make_env, make_action, error, match
):
    env = make_env()
    td = env.reset()
    with pytest.raises(error, match=match) as caught:
        env.step(td.set(env.action_key, make_action(_priority_action(env))))
    assert "('agents', 'action')" in str(caught.value)  # the message names the key


def test_float64_priorities_are_cast_to_float32(make_env, td_equal):
    outputs = []
    for dtype in (torch.float32, torch.float64):
        env = make_env(num_envs=2, seed=3)
        td = env.reset()
        action = torch.rand(2, 3, 4, generator=torch.Generator().manual_seed(0)).to(dtype)
        outputs.append(env.step(td.set(env.action_key, action)).get("next"))
    assert td_equal(*outputs)


@pytest.mark.parametrize(
    "dtype, error, match",
    [
        (torch.float32, TypeError, "expected int64 .*got torch.float32"),
        (torch.bool, TypeError, "expected int64 .*got torch.bool"),
    ],
)
def test_select_indices_must_be_integers(make_env, dtype, error, match):
    env = make_env(action_mode="select")
    td = env.reset()
    action = torch.ones(env.full_action_spec[env.action_key].shape, dtype=dtype)
    with pytest.raises(error, match=match):
        env.step(td.set(env.action_key, action))
    # other integer dtypes are cast
    env.step(
        td.set(env.action_key, action.to(torch.int32) if dtype != torch.bool else action.int())
    )


def test_missing_action_and_step_before_reset_are_clear_errors(make_env):
    env = make_env()
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        env.step(TensorDict({env.action_key: _priority_action(env)}, batch_size=[1]))
    td = env.reset()
    with pytest.raises(KeyError, match=r"'agents', 'action'.*missing.*float32.*\(1, 3, 4\)"):
        env.step(td.exclude(env.action_key))


@pytest.mark.parametrize("num_envs", [0, -2, 1.5, True])
def test_bad_num_envs_is_rejected(num_envs):
    with pytest.raises(ValueError, match="num_envs"):
        TransportEnv(TransportConfig(), num_envs=num_envs)


# --------------------------------------------------------------------------------------------
# The vectorised kernels against plain per-scenario loops
# --------------------------------------------------------------------------------------------


def _dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _ref_goals(cfg: TransportConfig) -> list[list[float]]:
    m, (cx, cy), r = cfg.n_objects, cfg.goal_center, cfg.goal_radius
    return [
        [cx + r * math.cos(2 * math.pi * l / m), cy + r * math.sin(2 * math.pi * l / m)]
        for l in range(m)
    ]


def _ref_physics(robot_pos, object_pos, mass, delivered, selection, cfg):
    """SPEC §1's physics, one scenario, robot and object at a time, in float64."""
    goals, dt = _ref_goals(cfg), cfg.dt
    out_r, out_o, out_d = [], [], []
    for b in range(robot_pos.shape[0]):
        r = robot_pos[b].double().tolist()
        o = object_pos[b].double().tolist()
        dl = delivered[b].tolist()
        sel = selection[b].tolist()
        n, m = len(r), len(o)
        for _ in range(cfg.substeps):
            for l in range(m):
                if _dist(o[l], goals[l]) < cfg.delivery_tolerance:
                    dl[l] = True
            contact = [_dist(r[i], o[sel[i]]) <= cfg.contact_radius + 1e-5 for i in range(n)]
            moving, disp = [], []
            for l in range(m):
                crew = sum(1 for i in range(n) if contact[i] and sel[i] == l)
                go = crew * cfg.capacity >= float(mass[b, l]) - 1e-6 and not dl[l]
                left = _dist(o[l], goals[l])
                step = min(left, cfg.object_speed * dt) if go else 0.0
                frac = step / left if left > 0 else 0.0
                moving.append(go)
                disp.append([(goals[l][0] - o[l][0]) * frac, (goals[l][1] - o[l][1]) * frac])
            for i in range(n):
                l = sel[i]
                if contact[i]:
                    if moving[l]:  # carried along
                        r[i] = [r[i][0] + disp[l][0], r[i][1] + disp[l][1]]
                else:  # walk straight at the object, stopping at the contact radius
                    d = _dist(r[i], o[l])
                    walk = min(d - cfg.contact_radius, cfg.robot_speed * dt) / d
                    r[i] = [
                        r[i][0] + (o[l][0] - r[i][0]) * walk,
                        r[i][1] + (o[l][1] - r[i][1]) * walk,
                    ]
            o = [[o[l][0] + disp[l][0], o[l][1] + disp[l][1]] for l in range(m)]
        for l in range(m):
            if _dist(o[l], goals[l]) < cfg.delivery_tolerance:
                dl[l] = True
        out_r.append(r)
        out_o.append(o)
        out_d.append(dl)
    return torch.tensor(out_r), torch.tensor(out_o), torch.tensor(out_d)


def _random_physics_state(cfg: TransportConfig, b: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    n, m = cfg.n_robots, cfg.n_objects
    goals = goal_positions(cfg, CPU)
    object_pos = 2.0 + 6.0 * torch.rand(b, m, 2, generator=g)
    near_goal = torch.rand(b, m, 1, generator=g) < 0.3  # some start a few cm from their goal
    offset = 0.03 + 0.3 * torch.rand(b, m, 2, generator=g)
    object_pos = torch.where(near_goal, goals + offset, object_pos)
    mass = torch.where(torch.rand(b, m, generator=g) < 0.5, 3.0, 1.0)
    delivered = torch.rand(b, m, generator=g) < 0.15
    selection = torch.randint(m, (b, n), generator=g)
    selection[:2] = 0  # two scenarios where the whole crew works on object 0
    mass[:1, 0] = 3.0
    robot_pos = 2.0 + 6.0 * torch.rand(b, n, 2, generator=g)
    in_contact = torch.rand(b, n, 1, generator=g) < 0.6
    at_object = object_pos.gather(1, selection.unsqueeze(-1).expand(-1, -1, 2))
    angle = 2 * math.pi * torch.rand(b, n, generator=g)
    ring = 0.15 * torch.rand(b, n, 1, generator=g) * torch.stack([angle.cos(), angle.sin()], -1)
    robot_pos = torch.where(in_contact, at_object + ring, robot_pos)
    return robot_pos, object_pos, mass, delivered, selection


def test_physics_period_matches_loop_reference():
    cfg = TransportConfig(n_robots=3, n_objects=4)
    robot_pos, object_pos, mass, delivered, selection = _random_physics_state(cfg, 8, seed=0)
    goals = goal_positions(cfg, CPU)
    moved_any = delivered_any = False
    for _ in range(12):  # chained periods: robots arrive, crews form, objects get delivered
        ref = _ref_physics(robot_pos, object_pos, mass, delivered, selection, cfg)
        out = physics_period(robot_pos, object_pos, mass, delivered, selection, goals, cfg)
        torch.testing.assert_close(out[0], ref[0].float(), atol=1e-5, rtol=0)
        torch.testing.assert_close(out[1], ref[1].float(), atol=1e-5, rtol=0)
        assert torch.equal(out[2], ref[2])
        moved_any |= bool((out[1] != object_pos).any())
        delivered_any |= bool((out[2] & ~delivered).any())
        robot_pos, object_pos, delivered = out
    assert moved_any and delivered_any  # the random states did exercise carrying and delivery


def _ref_priorities(phi, reference, pulled, sends, listens, cfg):
    """SPEC §2's priority ODE, explicit Euler, one scenario, robot and object at a time."""
    out = []
    for b in range(phi.shape[0]):
        p = phi[b].double().tolist()
        c, pl = reference[b].double().tolist(), pulled[b].tolist()
        d, s = sends[b].tolist(), listens[b].tolist()
        n, m = len(p), len(p[0])
        if not cfg.priority_dynamics:
            p = [[c[i][l] if pl[i][l] else p[i][l] for l in range(m)] for i in range(n)]
        for _ in range(cfg.substeps):
            new = [[0.0] * m for _ in range(n)]
            for i in range(n):
                for l in range(m):
                    rate = 0.0
                    if cfg.priority_dynamics and pl[i][l]:
                        rate += cfg.k_phi * (c[i][l] - p[i][l])
                    if s[i]:
                        rate += sum(cfg.k_phi * (p[j][l] - p[i][l]) for j in range(n) if d[j])
                    new[i][l] = min(1.0, max(0.0, p[i][l] + cfg.dt * rate))
            p = new
        out.append(p)
    return torch.tensor(out)


@pytest.mark.parametrize("dynamics", [True, False])
def test_integrate_priorities_matches_loop_reference(dynamics):
    cfg = TransportConfig(n_robots=4, n_objects=5, priority_dynamics=dynamics)
    g = torch.Generator().manual_seed(3)
    b, n, m = 6, 4, 5
    phi, c = torch.rand(b, n, m, generator=g), torch.rand(b, n, m, generator=g)
    pulled = torch.rand(b, n, m, generator=g) < 0.4
    sends, listens = torch.rand(b, n, generator=g) < 0.5, torch.rand(b, n, generator=g) < 0.5
    for _ in range(3):
        out = integrate_priorities(phi, c, pulled, sends, listens, cfg)
        ref = _ref_priorities(phi, c, pulled, sends, listens, cfg)
        torch.testing.assert_close(out, ref.float(), atol=1e-5, rtol=0)
        phi = out


def test_select_objects_matches_loop_reference():
    g = torch.Generator().manual_seed(4)
    b, n, m = 32, 3, 5
    phi = torch.randint(3, (b, n, m), generator=g) / 2.0  # values in {0, .5, 1}: many ties
    delivered = torch.rand(b, m, generator=g) < 0.4
    out = select_objects(phi, delivered)
    assert out.shape == (b, n) and out.dtype == torch.int64
    for s in range(b):
        if delivered[s].all():
            continue
        for i in range(n):
            best, best_value = None, -math.inf
            for l in range(m):
                if not delivered[s, l] and phi[s, i, l] > best_value:  # ">" keeps the lowest
                    best, best_value = l, phi[s, i, l].item()
            assert out[s, i].item() == best


def _ref_k_nearest(points, me, excluded, k):
    order = sorted((_dist(p, me), j) for j, p in enumerate(points) if not excluded[j])
    index = [j for _, j in order[:k]]
    valid = [True] * len(index) + [False] * (k - len(index))
    return index + [0] * (k - len(index)), valid


@pytest.mark.parametrize("k", [2, 5])
def test_nearest_objects_matches_loop_reference(k):
    g = torch.Generator().manual_seed(5)
    b, n, m = 16, 3, 4
    robot_pos, object_pos = (
        10 * torch.rand(b, n, 2, generator=g),
        10 * torch.rand(b, m, 2, generator=g),
    )
    delivered = torch.rand(b, m, generator=g) < 0.4
    delivered[0] = True  # nothing left
    index, valid = nearest_objects(robot_pos, object_pos, delivered, k)
    for s in range(b):
        for i in range(n):
            ref_index, ref_valid = _ref_k_nearest(
                object_pos[s].tolist(), robot_pos[s, i].tolist(), delivered[s].tolist(), k
            )
            assert index[s, i].tolist() == ref_index
            assert valid[s, i].tolist() == ref_valid


@pytest.mark.parametrize("n", [1, 2, 4])
def test_nearest_robots_matches_loop_reference(n):
    g = torch.Generator().manual_seed(6)
    robot_pos = 10 * torch.rand(8, n, 2, generator=g)
    index, valid = nearest_robots(robot_pos, 2)
    for s in range(8):
        for i in range(n):
            others = [j == i for j in range(n)]
            ref_index, ref_valid = _ref_k_nearest(
                robot_pos[s].tolist(), robot_pos[s, i].tolist(), others, 2
            )
            assert index[s, i].tolist() == ref_index
            assert valid[s, i].tolist() == ref_valid


def _ref_observe(robot_pos, object_pos, object_vel, delivered, phi, cfg):
    """o_i of SPEC §2 in the documented layout, built scalar by scalar."""
    goals, k = _ref_goals(cfg), cfg.n_neighbours
    out = []
    for s in range(robot_pos.shape[0]):
        r, o, v = robot_pos[s].tolist(), object_pos[s].tolist(), object_vel[s].tolist()
        p, n = phi[s].tolist(), len(robot_pos[s])
        rows = []
        for i in range(n):
            objs, ovalid = _ref_k_nearest(o, r[i], delivered[s].tolist(), k)
            mates, rvalid = _ref_k_nearest(r, r[i], [j == i for j in range(n)], k)
            row = list(r[i])
            if cfg.observe_priorities:
                row += [p[i][objs[a]] if ovalid[a] else 0.0 for a in range(k)]
            for a in range(k):
                j = mates[a]
                row += [r[j][0] - r[i][0], r[j][1] - r[i][1]] if rvalid[a] else [0.0, 0.0]
            if cfg.observe_priorities:
                for a in range(k):
                    for c in range(k):
                        ok = rvalid[a] and ovalid[c]
                        row.append(p[mates[a]][objs[c]] if ok else 0.0)
            row += [float(x) for x in rvalid]
            for a in range(k):
                l = objs[a]
                row += [o[l][0] - r[i][0], o[l][1] - r[i][1]] if ovalid[a] else [0.0, 0.0]
            for a in range(k):
                row += list(v[objs[a]]) if ovalid[a] else [0.0, 0.0]
            for a in range(k):
                l = objs[a]
                row += [goals[l][0] - r[i][0], goals[l][1] - r[i][1]] if ovalid[a] else [0.0, 0.0]
            row += [float(x) for x in ovalid]
            assert len(row) == cfg.obs_dim
            rows.append(row)
        out.append(rows)
    return torch.tensor(out)


@pytest.mark.parametrize("observe_priorities", [True, False])
@pytest.mark.parametrize("n,m", [(4, 5), (2, 3), (1, 2)])
def test_observe_matches_loop_reference(n, m, observe_priorities):
    cfg = TransportConfig(n_robots=n, n_objects=m, observe_priorities=observe_priorities)
    g = torch.Generator().manual_seed(7)
    b = 6
    robot_pos, object_pos = (
        2 + 6 * torch.rand(b, n, 2, generator=g),
        2 + 6 * torch.rand(b, m, 2, generator=g),
    )
    object_vel = torch.rand(b, m, 2, generator=g) - 0.5
    phi = torch.rand(b, n, m, generator=g)
    delivered = torch.rand(b, m, generator=g) < 0.4
    delivered[0] = True
    index, valid = nearest_objects(robot_pos, object_pos, delivered, cfg.n_neighbours)
    out = observe(
        robot_pos, object_pos, object_vel, goal_positions(cfg, CPU), phi, index, valid, cfg
    )
    ref = _ref_observe(robot_pos, object_pos, object_vel, delivered, phi, cfg)
    torch.testing.assert_close(out, ref.float(), atol=1e-5, rtol=0)


@pytest.mark.parametrize("variant", ["ours", "nocom"])
def test_env_observation_is_the_documented_layout(make_env, random_actions, next_step, variant):
    env = make_env(num_envs=4, **VARIANTS[variant])
    history, _ = _run(env, random_actions, next_step, 6, seed=0)
    for td in [env.reset()] + [h.get("next") for h in history[-1:]]:
        ref = _ref_observe(
            td.get(("agents", "position")),
            td.get(("objects", "position")),
            td.get(("objects", "velocity")),
            td.get(("objects", "delivered")).squeeze(-1),
            td.get(("agents", "phi")),
            env.cfg,
        )
        torch.testing.assert_close(
            td.get(("agents", "observation")), ref.float(), atol=1e-5, rtol=0
        )


def test_kernels_do_not_mutate_inputs():
    cfg = TransportConfig(n_robots=3, n_objects=4)
    state = _random_physics_state(cfg, 4, seed=9)  # robot_pos, object_pos, mass, delivered, sel
    copies = [t.clone() for t in state]
    physics_period(*state, goal_positions(cfg, CPU), cfg)
    phi, c = torch.rand(4, 3, 4), torch.rand(4, 3, 4)
    phi_copy = phi.clone()
    everyone = torch.ones(4, 3, dtype=torch.bool)
    integrate_priorities(phi, c, torch.ones(4, 3, 4, dtype=torch.bool), everyone, everyone, cfg)
    assert all(torch.equal(a, b) for a, b in zip(state, copies))
    assert torch.equal(phi, phi_copy)


def test_restore_continues_exactly_and_only_once(make_env, random_actions):
    env = make_env(num_envs=3, seed=4)
    generator = torch.Generator().manual_seed(0)
    env.reset()
    env.step(env._output(env._state, with_reward=False).update(random_actions(env, generator)))
    snapshot = env.snapshot()
    other = make_env(num_envs=3, seed=99)
    other.restore(snapshot)
    assert torch.equal(
        other.reset().get(("agents", "observation")),
        env._output(env._state, False).get(("agents", "observation")),
    )
    # a partial reset consumes the restore too: the next full reset draws fresh scenarios
    other.restore(snapshot)
    other.reset(
        env._output(env._state, False).set("_reset", torch.tensor([[True], [False], [False]]))
    )
    assert not torch.equal(
        other.reset().get(("agents", "position")), snapshot["state"]["robot_pos"]
    )


# --------------------------------------------------------------------------------------------
# Bit for bit against the kernels of c46af1e (before the speed work of issue 16)
# --------------------------------------------------------------------------------------------


def _c46af1e_physics_period(robot_pos, object_pos, mass, delivered, selection, goals, cfg):
    """physics_period as of c46af1e, verbatim but for names: the reference the faster kernel
    must match bit for bit."""
    rx, ry = robot_pos[..., 0].contiguous(), robot_pos[..., 1].contiguous()
    ox, oy = object_pos[..., 0].contiguous(), object_pos[..., 1].contiguous()
    gx, gy = goals[:, 0], goals[:, 1]
    needed = mass / cfg.capacity - 1e-6
    robot_step, object_step = cfg.robot_speed * cfg.dt, cfg.object_speed * cfg.dt
    reach = cfg.contact_radius + 1e-5
    no_crew = torch.zeros_like(mass)
    for _ in range(cfg.substeps):
        to_x, to_y = gx - ox, gy - oy
        goal_distance = torch.hypot(to_x, to_y)
        delivered = delivered | (goal_distance < cfg.delivery_tolerance)
        dx, dy = ox.gather(1, selection) - rx, oy.gather(1, selection) - ry
        distance = torch.hypot(dx, dy)
        contact = distance <= reach
        crew = no_crew.scatter_add(1, selection, contact.to(no_crew.dtype))
        moving = (crew >= needed) & ~delivered
        scale = (
            goal_distance.clamp(max=object_step).mul_(moving).div_(goal_distance.clamp_min(1e-9))
        )
        move_x, move_y = to_x * scale, to_y * scale
        ox, oy = ox + move_x, oy + move_y
        carried = contact & moving.gather(1, selection)
        walk = (distance - cfg.contact_radius).clamp_(0.0, robot_step).mul_(~contact)
        walk = walk.div_(distance.clamp_min(1e-9))
        rx = rx + torch.where(carried, move_x.gather(1, selection), dx * walk)
        ry = ry + torch.where(carried, move_y.gather(1, selection), dy * walk)
    delivered = delivered | (torch.hypot(gx - ox, gy - oy) < cfg.delivery_tolerance)
    return torch.stack([rx, ry], -1), torch.stack([ox, oy], -1), delivered


def _c46af1e_integrate_priorities(phi, reference, pulled, sends, listens, cfg):
    """integrate_priorities as of c46af1e."""
    gain = cfg.k_phi * cfg.dt
    if cfg.priority_dynamics:
        pull = gain * pulled.to(phi.dtype)
    else:
        phi = torch.where(pulled, reference, phi)
        pull = torch.zeros_like(phi)
    d = sends.to(phi.dtype).unsqueeze(1)
    listen = gain * listens.to(phi.dtype).unsqueeze(-1)
    keep = 1.0 - pull - listen * d.sum(-1, keepdim=True)
    drive = pull * reference
    for _ in range(cfg.substeps):
        broadcast = torch.bmm(d, phi)
        phi = torch.addcmul(drive, keep, phi).addcmul_(listen, broadcast).clamp_(0.0, 1.0)
    return phi


def _c46af1e_k_smallest(distance, k):
    """_k_smallest as of c46af1e."""
    values, indices = [], []
    for _ in range(min(k, distance.shape[-1])):
        value, index = distance.min(-1, keepdim=True)
        values.append(value)
        indices.append(index)
        distance = distance.scatter(-1, index, math.inf)
    value, index = torch.cat(values, -1), torch.cat(indices, -1)
    if index.shape[-1] < k:
        pad = (0, k - index.shape[-1])
        value = torch.nn.functional.pad(value, pad, value=math.inf)
        index = torch.nn.functional.pad(index, pad, value=0)
    valid = value.isfinite()
    return index.masked_fill(~valid, 0), valid


def test_physics_period_is_bit_identical_to_c46af1e():
    cfg = TransportConfig(n_robots=6, n_objects=10)
    state = _random_physics_state(cfg, 256, seed=10)
    robot_pos, object_pos, mass, delivered, selection = state
    goals = goal_positions(cfg, CPU)
    g = torch.Generator().manual_seed(11)
    for period in range(40):  # chained: robots arrive, crews form, objects are delivered
        if period % 8 == 7:  # new selections now and then
            selection = torch.randint(cfg.n_objects, selection.shape, generator=g)
        args = (robot_pos, object_pos, mass, delivered, selection, goals, cfg)
        new, old = physics_period(*args), _c46af1e_physics_period(*args)
        assert all(torch.equal(a, b) for a, b in zip(new, old)), period
        robot_pos, object_pos, delivered = new
    assert delivered.float().mean() > 0.2  # the run did carry and deliver


@pytest.mark.parametrize("dynamics", [True, False])
def test_integrate_priorities_is_bit_identical_to_c46af1e(dynamics):
    cfg = TransportConfig(n_robots=6, n_objects=10, priority_dynamics=dynamics)
    g = torch.Generator().manual_seed(12)
    b, n, m = 512, 6, 10
    phi, c = torch.rand(b, n, m, generator=g), torch.rand(b, n, m, generator=g)
    pulled = torch.rand(b, n, m, generator=g) < 0.3
    sends, listens = torch.rand(b, n, generator=g) < 0.5, torch.rand(b, n, generator=g) < 0.5
    for _ in range(5):
        out = integrate_priorities(phi, c, pulled, sends, listens, cfg)
        assert torch.equal(out, _c46af1e_integrate_priorities(phi, c, pulled, sends, listens, cfg))
        phi = out


def test_rollout_is_bit_identical_with_c46af1e_kernels(monkeypatch, random_actions, next_step):
    """The whole env (specs, gates, selection, bookkeeping, observation) with the new kernels
    against the same env with the c46af1e kernels swapped back in."""
    from mtorch.envs import transport

    cfg = TransportConfig(n_robots=6, n_objects=10, horizon=200)

    def rollout():
        env = TransportEnv(cfg, num_envs=64, seed=3)
        td, g, out = env.reset(), torch.Generator().manual_seed(0), []
        for _ in range(60):
            td = env.step(td.update(random_actions(env, g)))
            out.append(td.get("next").clone())
            td = next_step(env, td)
        return out

    new = rollout()
    monkeypatch.setattr(transport, "physics_period", _c46af1e_physics_period)
    monkeypatch.setattr(transport, "integrate_priorities", _c46af1e_integrate_priorities)
    monkeypatch.setattr(transport, "_k_smallest", _c46af1e_k_smallest)
    old = rollout()
    for a, b in zip(new, old):
        assert all(torch.equal(a.get(k), b.get(k)) for k in a.keys(True, True))
    assert new[-1].get(("objects", "delivered")).any()


@pytest.mark.slow
def test_compiled_observation_is_bit_identical(random_actions, next_step):
    """compile_kernels=True (inductor) gives the eager env's outputs bit for bit."""

    def rollout(compiled: bool):
        cfg = TransportConfig(n_robots=6, n_objects=10, compile_kernels=compiled)
        env = TransportEnv(cfg, num_envs=64, seed=3)
        td, g, out = env.reset(), torch.Generator().manual_seed(0), []
        for _ in range(20):
            td = env.step(td.update(random_actions(env, g)))
            out.append(td.get("next").clone())
            td = next_step(env, td)
        assert (env._observe.run is not env._observe.fn) == compiled  # no eager fallback
        return out

    for a, b in zip(rollout(False), rollout(True)):
        assert all(torch.equal(a.get(k), b.get(k)) for k in a.keys(True, True))


# --------------------------------------------------------------------------------------------
# The fused (numba) kernel: the same model to float tolerance
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize(("n", "m", "k"), [(3, 6, 2), (6, 10, 2), (2, 1, 3)])
def test_fused_kernel_steps_like_the_torch_kernels(variant, n, m, k, random_actions):
    """From the same state and action (some outside the unit box), every output of a fused step
    equals the torch step's: integers and flags exactly, floats to 2e-6 (the priority sums run
    in another order); and a reset observes alike. 80 steps of a 40-step horizon, so deliveries
    and resets occur."""
    cfg = TransportConfig(n_robots=n, n_objects=m, n_neighbours=k, horizon=40, **VARIANTS[variant])
    torch_env = TransportEnv(cfg, num_envs=64, seed=5)
    fused_env = TransportEnv(dataclasses.replace(cfg, fused_kernel=True), num_envs=64, seed=5)
    td, g = torch_env.reset(), torch.Generator().manual_seed(0)
    assert_close(fused_env.reset(), td)  # the same seed: the same scenarios, observed alike
    delivered = 0
    for _ in range(80):
        fused_env._state = torch_env._state.clone()
        if cfg.action_mode == "select":  # each robot's nearest object: random ones deliver none
            td.set(torch_env.action_key, torch_env._state["object_index"][..., :1].clone())
        else:  # some outside [0, 1], which both clip
            td.set(
                torch_env.action_key, 1.4 * random_actions(torch_env, g)[torch_env.action_key] - 0.2
            )
        fused = fused_env.step(td.clone())
        td, following = torch_env.step_and_maybe_reset(td)  # done scenarios start again
        assert_close(fused, td)
        delivered += int(td.get(("next", "info", "r1")).sum())
        td = following
    assert delivered > 0
    check_env_specs(fused_env)


def test_fused_kernel_is_cpu_only():
    with pytest.raises(
        ValueError, match="fused_kernel=true runs on the cpu only, not on device=meta"
    ):
        TransportEnv(TransportConfig(fused_kernel=True), device="meta")


def assert_close(actual: TensorDictBase, expected: TensorDictBase) -> None:
    assert set(actual.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        a, e = actual.get(key), expected.get(key)
        assert a.dtype == e.dtype and a.shape == e.shape, key
        if e.is_floating_point():
            torch.testing.assert_close(
                a, e, rtol=0, atol=2e-6, msg=lambda msg, key=key: f"{key}: {msg}"
            )
        else:
            assert torch.equal(a, e), key
