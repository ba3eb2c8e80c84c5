"""MAPPO / IPPO: exact resume, a loss that learns, and a deadlock the learner can see."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from test_train import actor_params
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mtorch.algos import ppo
from mtorch.config import CONF_DIR, PPOConfig, TrainConfig, register_configs, to_typed
from mtorch.envs import TransportConfig, TransportEnv, advance
from mtorch.modules.actor import load_actor
from mtorch.modules.policy import LOG_PROB, StructuredAction, concentration_scaled
from mtorch.modules.scripted import HandsetPolicy
from mtorch.train import train

register_configs()

TINY_PPO = [
    "algo=mappo",
    "env.n_robots=2",
    "env.n_objects=3",
    "env.horizon=12",
    "algo.num_envs=4",
    "algo.rollout_steps=8",
    "algo.total_frames=96",
    "algo.minibatch_size=16",
    "algo.epochs=2",
    "algo.depth=2",
    "algo.num_cells=16",
    "eval_trials=2",
    "eval_horizon=30",
    "eval_every=32",
    "checkpoint_every=32",
    "progress=false",
    "threads=1",
]
"""Three collected batches of 32 frames, a tiny net, a 30-step evaluation."""


def compose_ppo(overrides: list[str]) -> TrainConfig:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return to_typed(compose("train", overrides=TINY_PPO + overrides), TrainConfig)


def weights(path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["actor"]


@pytest.mark.parametrize(
    "extra",
    [
        [],
        ["algo=ippo"],
        ["algo.gates=continuous", "algo.critic_state=true"],
        ["algo.extra_cells=[[3,4]]"],
        ["algo.stuck_clock=true"],
        ["algo.concentration_scale=3", "algo.concentration_scale_end=3"],
        ["matmul_precision=medium"],
    ],
)
def test_resume_is_bit_identical(tmp_path, extra):
    # constant schedules: the interrupted run is shortened by its total_frames, which the
    # schedules read (an interrupted run with its config unchanged resumes on the same schedule)
    extra = extra + ["algo.lr_end=3e-4", "algo.entropy_coef_end=0.01"]
    straight = train(compose_ppo(extra), tmp_path / "straight")
    train(compose_ppo(extra + ["algo.total_frames=32"]), tmp_path / "resumed")
    resumed = train(compose_ppo(extra + ["resume=true"]), tmp_path / "resumed")
    a = weights(tmp_path / "straight" / "checkpoints" / "actor.pt")
    b = weights(tmp_path / "resumed" / "checkpoints" / "actor.pt")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert straight["train/frames"] == resumed["train/frames"] >= 96
    assert straight["eval/SR"] == resumed["eval/SR"]
    assert straight.get("eval/3x4/SR") == resumed.get("eval/3x4/SR")


def test_metrics_are_finite_and_the_actor_loads_for_another_team(tmp_path):
    cfg = compose_ppo(["algo.gates=bernoulli"])
    metrics = train(cfg, tmp_path)
    for key in ("train/loss_objective", "train/loss_critic", "train/entropy"):
        assert math.isfinite(metrics[key]), key
    assert all(k.split("/")[0] in {"train", "eval", "best", "time"} for k in metrics)
    assert "select/SR" not in metrics  # one training cell: selection on its own SR and TT
    bigger = cfg.method.env_config(cfg.env, n_robots=5, n_objects=7)
    actor = load_actor(tmp_path / "checkpoints" / "best.pt", bigger)
    env = TransportEnv(bigger, num_envs=3, seed=0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(env.reset()).get(env.action_key)
    assert action.shape == (3, 5, 4) and ((action == 0) | (action == 1))[..., 2:].all()


def fixed_batch(overrides: list[str]):
    """A learner, its cell and one collected batch of 16 x 12 transitions, with GAE's targets."""
    cfg = compose_ppo(["algo.num_envs=16", "algo.rollout_steps=12", *overrides])
    torch.manual_seed(0)
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=16, seed=0)
    learner = ppo.PPO(cfg.algo, [env], "cpu")
    learner.start()
    cell = learner.cells[0]
    data = next(cell.batches).reshape(-1)
    learner.close()
    with torch.no_grad():
        cell.loss.value_estimator(data)
    return learner, cell, data


def test_loss_decreases_on_a_fixed_batch():
    learner, cell, data = fixed_batch([])

    def total() -> torch.Tensor:
        losses = cell.loss(data)
        return losses["loss_objective"] + losses["loss_critic"]

    before = total().item()
    for _ in range(30):
        learner.optimiser.zero_grad()
        total().backward()
        learner.optimiser.step()
    assert total().item() < before - 0.1 * abs(before)


@pytest.mark.skipif(
    getattr(torch._C._cpu, "_is_amx_tile_supported", lambda: False)(),
    reason="with bfloat16 matrix units oneDNN may round the products' inputs to bfloat16",
)
def test_medium_matmul_precision_keeps_the_loss_and_gradients_to_float_tolerance():
    """``matmul_precision=medium`` hands the products to oneDNN: another summation order, not
    bfloat16 arithmetic (which would be off by about 1e-2)."""
    learner, cell, data = fixed_batch(["algo.num_cells=64"])

    def loss_and_gradients(precision: str) -> list[torch.Tensor]:
        previous = torch.get_float32_matmul_precision()
        torch.set_float32_matmul_precision(precision)
        try:
            losses = cell.loss(data)
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            return [total.detach(), *torch.autograd.grad(total, learner.parameters)]
        finally:
            torch.set_float32_matmul_precision(previous)

    highest, medium = loss_and_gradients("highest"), loss_and_gradients("medium")
    for a, b in zip(highest, medium, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    assert torch.get_float32_matmul_precision() == "highest"


def test_step_cost_shapes_what_the_learner_trains_on_not_what_it_logs():
    """The same seed with and without a step cost collects the same first batch (same logged
    R1 and R2), but the value loss differs: the cost reaches the learner's rewards."""

    def first_step(step_cost: float) -> dict[str, float]:
        cfg = compose_ppo([f"algo.step_cost={step_cost}", "algo.num_envs=8", "env.horizon=4"])
        torch.manual_seed(0)
        env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=8, seed=0)
        learner = ppo.PPO(cfg.algo, [env], "cpu")
        learner.start()
        metrics = learner.step()
        learner.close()
        return metrics

    plain, shaped = first_step(0.0), first_step(1.0)
    assert plain["train/episodes"] == shaped["train/episodes"] > 0
    assert plain["train/R1"] == shaped["train/R1"] and plain["train/R2"] == shaped["train/R2"]
    assert not math.isclose(plain["train/loss_critic"], shaped["train/loss_critic"])


def test_comm_cost_charges_the_team_for_each_send_and_listen():
    """The shaped reward is the env's less comm_cost for every robot that sent and every one
    that listened in the step, the same for every robot of the team; 0 leaves it as it was."""
    cfg = compose_ppo(["algo.comm_cost=0.25", "algo.num_envs=8"])
    torch.manual_seed(0)
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=8, seed=0)
    learner = ppo.PPO(cfg.algo, [env], "cpu")
    learner.start()
    data = next(learner.cells[0].batches)
    learner.close()
    reward = data.get(("next", *env.reward_key))
    events = data.get(("next", "agents", "sends")).sum((-2, -1)) + data.get(
        ("next", "agents", "listens")
    ).sum((-2, -1))
    assert events.max() > 0 and events.min() == 0  # some steps talk, some do not
    paid = reward - ppo.shaped_reward(data, env, cfg.algo)  # [B, T, N, 1]
    torch.testing.assert_close(paid, 0.25 * events[..., None, None].expand_as(paid).float())
    free = dataclasses.replace(cfg.algo, comm_cost=0.0)
    assert torch.equal(ppo.shaped_reward(data, env, free), reward)
    local = TransportEnv(dataclasses.replace(env.cfg, global_comm=False), num_envs=8, seed=0)
    assert torch.equal(ppo.shaped_reward(data, local, cfg.algo), reward)  # its sends reach no one


@pytest.mark.parametrize("method", ["ours", "local"])
def test_training_logs_how_often_robots_send_and_listen(method):
    cfg = compose_ppo([f"method={method}", "algo.num_envs=8"])
    torch.manual_seed(0)
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=8, seed=0)
    learner = ppo.PPO(cfg.algo, [env], "cpu")
    learner.start()
    data = next(learner.cells[0].batches)
    metrics = learner.cells[0].returns.update(data)
    learner.close()
    sends = data.get(("next", "agents", "sends")).float().mean().item()
    assert metrics["train/sends"] == pytest.approx(sends) and 0 < sends < 1
    if method == "local":  # no global communication: nobody listens
        assert metrics["train/listens"] == 0
    else:
        assert 0 < metrics["train/listens"] < 1


def test_a_clocked_actor_reads_the_stuck_clock_and_loads_for_another_team(tmp_path):
    train(compose_ppo(["algo.stuck_clock=true"]), tmp_path)
    cfg = compose_ppo([])
    bigger = cfg.method.env_config(cfg.env, n_robots=4, n_objects=5)
    actor = load_actor(tmp_path / "checkpoints" / "best.pt", bigger)
    assert ("agents", "stuck_time") in actor.in_keys
    td = TransportEnv(bigger, num_envs=2, seed=0).reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        fresh = actor(td.clone()).get(("agents", "param"))
        td.set(("agents", "stuck_time"), torch.full((2, 4, 1), 20.0))
        waited = actor(td).get(("agents", "param"))
    assert fresh.shape == (2, 4, 8) and not torch.allclose(fresh, waited)


class Stubborn(TensorDictModuleBase):
    """Pulls towards its nearest object and never sends or listens: two robots at one heavy
    object and one at the other wait on each other forever."""

    def __init__(self, k: int) -> None:
        super().__init__()
        self.k = k
        self.in_keys, self.out_keys = [("agents", "observation")], [("agents", "action")]

    def forward(self, td):
        obs = td.get(("agents", "observation"))
        action = torch.zeros(*obs.shape[:-1], self.k + 2)
        action[..., 0] = 1.0
        return td.set(("agents", "action"), action)


def test_a_deadlock_costs_return_that_the_value_targets_see(set_state):
    """Two heavy objects; two robots at one, one at the other. Handset's broadcasts gather the
    team and deliver both; the stubborn policy deadlocks until truncation. GAE's value target at
    the first step, computed by the PPO learner's own estimator with its keys, is lower for the
    deadlock, and the finished episode ends terminated (no bootstrap) while the deadlock is
    truncated (bootstrapped). λ = 1 makes the target the discounted return itself (with the
    untrained value only at the truncation), so the test reads the return, not the critic."""
    cfg = compose_ppo(["env.n_robots=3", "env.n_objects=2", "env.horizon=120", "algo.gae_lambda=1"])
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=1, seed=0)
    learner = ppo.PPO(cfg.algo, [env], "cpu")
    start = {
        "robot_pos": [[[8.2, 5.0], [8.5, 5.3], [1.5, 5.3]]],
        "object_pos": [[[8.5, 5.0], [1.5, 5.0]]],
        "mass": [[3.0, 3.0]],
    }
    targets, ends = [], []
    for policy in (HandsetPolicy(2), Stubborn(2)):
        env.reset()
        td = set_state(env, **start)
        rollout = []
        with torch.no_grad():
            for _ in range(env.cfg.horizon):
                td = env.step(policy(td))
                td.set(LOG_PROB, torch.zeros(1, 3))
                rollout.append(td.clone())
                if td.get(("next", "done")).all():
                    break
                td = advance(env, td)
        data = torch.stack(rollout, 1)  # [1, T]
        with torch.no_grad():
            learner.cells[0].loss.value_estimator(data)
        targets.append(data.get("value_target")[0, 0].mean().item())
        ends.append((data.get(("next", "terminated"))[0, -1].item(), data.shape[1]))
    (finished, finished_steps), (deadlocked, deadlocked_steps) = ends
    assert finished and finished_steps < env.cfg.horizon
    assert not deadlocked and deadlocked_steps == env.cfg.horizon
    assert targets[1] < targets[0] - 0.5, targets


def test_structured_action_distribution():
    param = torch.randn(5, 3, 2 * 2 + 2)
    dist = StructuredAction(param, n_beta=2, n_bernoulli=2)
    sample = dist.sample()
    assert sample.shape == (5, 3, 4)
    assert ((sample[..., :2] >= 0) & (sample[..., :2] <= 1)).all()
    assert ((sample[..., 2:] == 0) | (sample[..., 2:] == 1)).all()
    assert dist.log_prob(sample).shape == (5, 3) and dist.entropy().shape == (5, 3)
    mode = dist.deterministic_sample
    assert torch.equal(mode[..., 2:], (param[..., 4:] > 0).float())
    continuous = StructuredAction(torch.randn(5, 3, 8), n_beta=4, n_bernoulli=0)
    assert torch.isfinite(continuous.log_prob(torch.tensor([0.0, 1.0, 0.5, 0.2]))).all()


def test_structured_action_is_torchs_beta_bit_for_bit():
    """The head's own Beta (no stacking, lgamma and digamma computed once) gives torch's
    log-density, entropy, mean, samples and gradients exactly, so training is unchanged."""
    param = torch.randn(512, 3, 8) * 2
    action = torch.rand(512, 3, 4)
    action[0, 0, :2] = torch.tensor([0.0, 1.0])  # the clamped edges
    results = []
    for reference in (False, True):
        leaf = param.clone().requires_grad_(True)
        scale = torch.tensor(3.0)
        dist = StructuredAction(leaf, n_beta=4, n_bernoulli=0, concentration_scale=scale)
        if reference:
            concentration = 3.0 * (1.0 + torch.nn.functional.softplus(leaf))
            dist.beta = torch.distributions.Beta(concentration[..., :4], concentration[..., 4:])
        log_prob, entropy = dist.log_prob(action), dist.entropy()
        weights = torch.linspace(-1, 1, log_prob.numel()).view_as(log_prob)
        surrogate = ((log_prob - log_prob.detach()).exp() * weights).mean()
        (surrogate - 0.01 * entropy.mean()).backward()
        torch.manual_seed(0)
        results.append((log_prob, entropy, dist.deterministic_sample, dist.sample(), leaf.grad))
    for ours, torchs in zip(*results, strict=True):
        assert torch.equal(ours, torchs)


@pytest.mark.parametrize(
    "override,match",
    [
        ("algo.gates=both", "algo.gates='both'"),
        ("algo.gamma=1.5", "algo.gamma=1.5"),
        ("algo.epochs=0", "algo.epochs=0"),
        ("algo.step_cost=-0.1", "algo.step_cost=-0.1"),
        ("algo.comm_cost=-1", "algo.comm_cost=-1"),
        ("algo.concentration_scale_end=0", "algo.concentration_scale_end=0"),
        ("algo.es_iterations=2 algo.stuck_clock=true", "algo.es_iterations=0, not 2"),
        ("algo.name=vdn", "algo.name='vdn'"),
        ("algo.extra_cells=[[6]]", r"entry \[6\]"),
        ("algo.extra_cells=[[6,10,1.5]]", r"entry \[6, 10, 1.5\]"),
        ("algo.extra_cells=[[6.5,10]]", r"entry \[6.5, 10\]"),
        ("algo.extra_cells=[[2,3]]", r"\[\[2, 3\]\] names a cell twice"),  # the env's own
        ("algo.extra_cells=[[3,4],[3,4,0.5]]", "names a cell twice"),
        ("eval_action=greedy", "eval_action='greedy'"),
        ("matmul_precision=low", "matmul_precision='low'"),
        ("eval_concentration_scale=30", "needs eval_action=sample"),
        ("eval_action=sample eval_concentration_scale=-1", "eval_concentration_scale=-1"),
    ],
)
def test_bad_ppo_values_fail(override, match):
    with pytest.raises(ValueError, match=match):
        compose_ppo(override.split())


def test_extra_cells_train_one_actor_and_evaluate_every_cell(tmp_path):
    """A curriculum over team sizes: the N=3 cells' actor is the N=2 actor's parameters
    themselves, one optimiser step moves both, and every cell is evaluated under a name of its
    own (two cells of one size told apart by P) and selects."""
    cfg = compose_ppo(["algo.extra_cells=[[3,4,0.25],[3,4]]"])
    envs = [
        TransportEnv(c, num_envs=4, seed=i)
        for i, c in enumerate(cfg.algo.training_cells(cfg.method.env_config(cfg.env)))
    ]
    assert [(e.cfg.n_robots, e.cfg.n_objects, e.cfg.heavy_prob) for e in envs] == [
        (2, 3, 0.5),
        (3, 4, 0.25),
        (3, 4, 0.5),
    ]
    learner = ppo.PPO(cfg.algo, envs, "cpu")
    small, large, _ = (cell.actor for cell in learner.cells)
    assert {id(p) for p in small.parameters()} == {id(p) for p in large.parameters()}
    before = [p.detach().clone() for p in large.parameters()]
    learner.start()
    metrics = learner.step()
    learner.close()
    assert any(not torch.equal(a, p) for a, p in zip(before, large.parameters()))
    assert learner.frames == 3 * cfg.algo.frames_per_batch
    assert math.isfinite(metrics["train/loss_objective"])
    metrics = train(cfg, tmp_path)
    cells = ("eval/", "eval/3x4_P0.25/", "eval/3x4/")
    for key in [c + m for c in cells for m in ("SR", "TT")] + ["select/SR", "select/TT"]:
        assert key in metrics, key
    assert metrics["select/SR"] == sum(metrics[c + "SR"] for c in cells) / 3


def test_schedules_are_linear_over_the_budget():
    algo = PPOConfig(total_frames=100, lr=1e-3, lr_end=1e-4, entropy_coef=0.1, entropy_coef_end=0)
    assert algo.schedule(0) == (1e-3, 0.1)
    lr, entropy = algo.schedule(50)
    assert math.isclose(lr, 5.5e-4) and math.isclose(entropy, 0.05)
    lr, entropy = algo.schedule(500)
    assert math.isclose(lr, 1e-4) and entropy == 0.0


def test_concentration_scale_keeps_the_mean_and_narrows_the_samples():
    param = torch.randn(4000, 3, 8)
    wide = StructuredAction(param, n_beta=4, n_bernoulli=0)
    narrow = StructuredAction(param, n_beta=4, n_bernoulli=0, concentration_scale=10.0)
    assert torch.allclose(wide.deterministic_sample, narrow.deterministic_sample)
    spread = [(d.sample() - d.deterministic_sample).pow(2).mean() for d in (wide, narrow)]
    assert spread[1] < spread[0] / 5
    algo = PPOConfig(total_frames=100, concentration_scale=1, concentration_scale_end=100)
    scales = [round(algo.concentration_scale_at(f), 6) for f in (0, 50, 100, 200)]
    assert scales == [1, 10, 100, 100]


def test_the_concentration_schedule_reaches_the_collector_and_the_checkpoint(tmp_path):
    cfg = compose_ppo(["algo.concentration_scale_end=1000"])
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=4, seed=0)
    learner = ppo.PPO(cfg.algo, [env], "cpu")
    learner.start()
    learner.step()
    scale = learner.actor_args["concentration_scale"]
    assert math.isclose(float(scale), cfg.algo.concentration_scale_at(learner.frames), rel_tol=1e-6)
    scale.fill_(1e7)  # the collector acts with the learner's actor: its actions become the mean
    data = next(learner.cells[0].batches)
    learner.close()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        mean = learner.actor(data.exclude(env.action_key)).get(env.action_key)
    assert (data.get(env.action_key) - mean).abs().max() < 1e-2
    train(cfg, tmp_path)
    saved = torch.load(tmp_path / "checkpoints" / "actor.pt", weights_only=True)
    assert math.isclose(saved["architecture"]["concentration_scale"], 1000, rel_tol=1e-5)
    actor = load_actor(tmp_path / "checkpoints" / "actor.pt", cfg.method.env_config(cfg.env))
    kwargs = actor.module[1].distribution_kwargs
    assert math.isclose(float(kwargs["concentration_scale"]), 1000, rel_tol=1e-5)


def test_sampled_evaluations_choose_best_pt_and_leave_the_training_alone(tmp_path):
    # two light objects and a long horizon: every trial ends, so TT tells the actions apart
    easy = ["env.n_objects=2", "env.heavy_prob=0", "eval_horizon=300", "eval_trials=6"]
    sample = ["eval_action=sample"]
    runs = {
        "mean": easy,
        "sampled": easy + sample,
        "again": easy + sample,
        "sharp": easy + sample + ["eval_concentration_scale=30"],
    }
    metrics = {name: train(compose_ppo(o), tmp_path / name) for name, o in runs.items()}
    assert all(m["eval/SR"] == 1 for m in metrics.values())
    tt = {name: m["eval/TT"] for name, m in metrics.items()}
    assert tt["sampled"] == tt["again"]  # seeded
    assert tt["sampled"] != tt["mean"] and tt["sharp"] != tt["sampled"]
    final = {name: weights(tmp_path / name / "checkpoints" / "actor.pt") for name in runs}
    for name in ("sampled", "sharp"):  # the evaluations draw from their own stream
        for key in final["mean"]:
            assert torch.equal(final[name][key], final["mean"][key]), (name, key)
    actor = ppo.PPO(compose_ppo([]).algo, [TransportEnv(TransportConfig(), 1)], "cpu").actor
    factor = actor.module[1].distribution_kwargs["concentration_scale"]
    with concentration_scaled(actor, 30.0):
        assert float(factor) == 30
    assert float(factor) == 1


def test_keep_evaluated_saves_the_actor_of_every_evaluation(tmp_path):
    metrics = train(compose_ppo(["keep_evaluated=true"]), tmp_path)
    ckpt = tmp_path / "checkpoints"
    kept = sorted(ckpt.glob("actor-*.pt"), key=lambda p: int(p.stem.split("-")[1]))
    assert [int(p.stem.split("-")[1]) for p in kept] == [32, 64, 96]
    for name in ("actor.pt", "best.pt"):
        actor = weights(ckpt / name)
        frames = 96 if name == "actor.pt" else int(metrics["best/frames"])
        same = weights(ckpt / f"actor-{frames}.pt")
        assert all(torch.equal(actor[k], same[k]) for k in actor), name
    assert not all(weights(kept[0])[k].equal(weights(kept[-1])[k]) for k in weights(kept[0]))
    train(compose_ppo([]), tmp_path / "default")
    assert not list((tmp_path / "default" / "checkpoints").glob("actor-*.pt"))


def test_sampled_evaluations_need_a_stochastic_actor():
    overrides = ["algo=maddpg", "eval_action=sample"]
    with (
        pytest.raises(ValueError, match="eval_action=sample needs a stochastic actor"),
        initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"),
    ):
        to_typed(compose("train", overrides=overrides), TrainConfig)


def test_stored_log_prob_matches_the_distribution():
    cfg = compose_ppo([])
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=4, seed=0)
    actor = ppo.PPO(cfg.algo, [env], "cpu").actor
    td = actor(env.reset())
    dist = actor.get_dist(td)
    assert torch.allclose(dist.log_prob(td.get(env.action_key)), td.get(LOG_PROB))
    assert isinstance(td, TensorDict)


def test_an_es_phase_after_mappo_moves_the_actor_and_resumes_exactly(tmp_path):
    """MAPPO then ES in one run equals MAPPO alone, then resumed with the ES phase added."""
    es = ["algo.es_iterations=2", "algo.es_trials=3", "algo.es_pairs=2", "algo.es_eval_every=1"]
    metrics = train(compose_ppo(es), tmp_path / "straight")
    assert metrics["es/iterations"] == 2 and metrics["es/frames"] > 0
    train(compose_ppo([]), tmp_path / "added")
    mappo = actor_params(tmp_path / "added" / "checkpoints" / "actor.pt")
    train(compose_ppo([*es, "resume=true"]), tmp_path / "added")
    straight = actor_params(tmp_path / "straight" / "checkpoints" / "actor.pt")
    added = actor_params(tmp_path / "added" / "checkpoints" / "actor.pt")
    assert any(not torch.equal(mappo[k], straight[k]) for k in mappo)  # ES moved the actor
    for key in straight:
        assert torch.equal(straight[key], added[key]), key
