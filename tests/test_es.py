"""Evolution-strategies fine-tuning: the population policy, common trials, the gradient
estimate, and the phase inside mtorch-train (exact resume, model selection)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from test_train import actor_params, compose_train

from mtorch.algos.es import (
    EvolutionStrategies,
    rank_gradient,
    repeated_trials,
    trial_costs,
)
from mtorch.envs import TransportConfig, TransportEnv
from mtorch.eval.evaluate import Population
from mtorch.modules.actor import make_actor
from mtorch.train import train

TINY_ES = ["algo.es_iterations=3", "algo.es_trials=3", "algo.es_pairs=2", "algo.es_eval_every=2"]


def test_population_member_acts_as_the_actor_with_its_parameters():
    cfg = TransportConfig(n_robots=2, n_objects=3)
    env = TransportEnv(cfg, num_envs=4, seed=1)
    actor, other = make_actor(env, 2, 16, 0.05), make_actor(env, 2, 16, 0.05)
    td = env.reset()
    network = lambda a: a.module[0].module
    params = torch.stack(
        [TensorDict.from_module(network(actor)).data, TensorDict.from_module(network(other)).data]
    )
    both = torch.cat([td, td])  # member 0 acts in the first 4 scenarios, member 1 in the next 4
    action = Population(actor, params, [4, 4])(both.clone()).get(env.action_key)
    assert torch.allclose(action[:4], actor(td.clone()).get(env.action_key))
    assert torch.allclose(action[4:], other(td.clone()).get(env.action_key))
    assert not torch.allclose(action[:4], action[4:])


def test_a_population_of_stochastic_actors_acts_as_each_mean_action_without_log_probs():
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from mtorch.modules.policy import LOG_PROB, make_stochastic_actor

    env = TransportEnv(TransportConfig(n_robots=2, n_objects=3), num_envs=4, seed=1)
    actors = [make_stochastic_actor(env, 2, 16) for _ in range(2)]
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        population = Population.of_actors(actors, [4, 4])
        out = population(torch.cat([td, td]).clone())
        alone = [actor(td.clone()) for actor in actors]
    assert LOG_PROB not in population.out_keys and LOG_PROB not in out.keys(True)
    assert all(LOG_PROB in a.keys(True) for a in alone)  # the actors themselves still write it
    action = out.get(env.action_key)
    assert torch.equal(action[:4], alone[0].get(env.action_key))
    assert torch.equal(action[4:], alone[1].get(env.action_key))


def test_a_population_refuses_a_network_it_cannot_stack_and_names_it():
    from mtorch.modules.policy import make_stochastic_actor

    env = TransportEnv(TransportConfig(n_robots=2, n_objects=3), num_envs=4, seed=1)
    actor = make_stochastic_actor(env, 2, 16, stuck_clock=True)  # reads o_i and its stuck clock
    params = torch.stack([TensorDict.from_module(actor.module[0].module)] * 2)
    with pytest.raises(ValueError, match="ClockedNetwork"):
        Population(actor, params, [4, 4])
    assert not Population.fits([actor, actor])


def test_es_perturbs_the_parameters_not_the_observation_scaling():
    cfg = compose_train(TINY_ES)
    env_cfg = cfg.method.env_config(cfg.env)
    actor = make_actor(TransportEnv(env_cfg, num_envs=1), 2, 16)
    directions = EvolutionStrategies(actor, cfg.algo, env_cfg, seed=0).directions()
    scaling = [name for name, _ in actor.module[0].module.named_buffers()]
    assert scaling  # the observation scaling's shift and scale
    for name in scaling:
        assert not directions.get(tuple(name.split("."))).any(), name
    for name, _ in actor.module[0].module.named_parameters():
        assert directions.get(tuple(name.split("."))).std() > 0.5, name


def test_every_copy_rolls_the_same_trials():
    cfg = TransportConfig(n_robots=2, n_objects=3)
    state = repeated_trials(cfg, trials=5, copies=3, seed=7).reset()
    positions = state.get(("objects", "position")).view(3, 5, 3, 2)
    assert torch.equal(positions[0], positions[1]) and torch.equal(positions[0], positions[2])
    fresh = TransportEnv(cfg, num_envs=5, seed=7).reset().get(("objects", "position"))
    assert torch.equal(positions[0], fresh)
    assert not torch.equal(positions[0, 0], positions[0, 1])


def test_failed_trials_cost_the_failure_time():
    result = {
        "success": torch.tensor([True, False]),
        "completion_time": torch.tensor([120.0, float("nan")]),
    }
    assert trial_costs(result, 1500.0).tolist() == [120.0, 1500.0]


def test_rank_gradient_points_uphill_on_a_quadratic():
    torch.manual_seed(0)
    theta, optimum = torch.zeros(20), torch.randn(20)
    pairs, sigma = 50, 0.1
    directions = TensorDict({"w": torch.randn(pairs, 20)}, batch_size=[pairs])
    population = torch.cat([theta + sigma * directions["w"], theta - sigma * directions["w"]])
    cost = (population - optimum).pow(2).sum(-1)
    estimate = rank_gradient(directions, cost, sigma)["w"]
    true = 2 * (theta - optimum)
    assert torch.nn.functional.cosine_similarity(estimate, true, dim=0) > 0.5


def test_es_phase_resume_is_exact(tmp_path):
    train(compose_train(TINY_ES), tmp_path / "straight")
    train(compose_train(TINY_ES + ["algo.es_iterations=2"]), tmp_path / "resumed")
    train(compose_train(TINY_ES + ["resume=true"]), tmp_path / "resumed")
    for name in ("actor.pt", "best.pt"):
        straight = actor_params(tmp_path / "straight" / "checkpoints" / name)
        resumed = actor_params(tmp_path / "resumed" / "checkpoints" / name)
        for key in straight:
            assert torch.equal(straight[key], resumed[key]), (name, key)


def test_es_phase_moves_the_actor_and_keeps_the_best(tmp_path):
    train(compose_train([]), tmp_path / "maddpg")
    metrics = train(compose_train(TINY_ES), tmp_path / "es")
    before = actor_params(tmp_path / "maddpg" / "checkpoints" / "actor.pt")
    after = actor_params(tmp_path / "es" / "checkpoints" / "actor.pt")
    assert any(not torch.equal(before[k], after[k]) for k in before)  # same seed: ES moved it
    assert metrics["es/iterations"] == 3 and 0.0 <= metrics["eval/SR"] <= 1.0
    best = torch.load(tmp_path / "es" / "checkpoints" / "best.pt", weights_only=True)
    assert best["config"]["algo"]["es_iterations"] == 3
    scalars = tmp_path / "es" / "train" / "scalars"
    assert (scalars / "es" / "cost_mean.csv").is_file() and (scalars / "train" / "R1.csv").is_file()
    evaluated_at = [
        int(line.split(",")[0]) for line in (scalars / "eval" / "SR.csv").read_text().split()
    ]
    assert evaluated_at[-1] == metrics["train/frames"] + metrics["es/frames"] > evaluated_at[0]


def test_es_only_after_a_warm_start_resumes_without_cloning_again(tmp_path):
    overrides = TINY_ES + ["algo=es", "algo.warm_start_frames=32", "algo.total_frames=0"]
    metrics = train(compose_train(overrides), tmp_path)
    assert metrics["train/frames"] == 0 and "warm_start/mse" in metrics
    assert (tmp_path / "checkpoints" / "last.pt").is_file()
    resumed = train(compose_train(overrides + ["resume=true"]), tmp_path)
    assert "warm_start/mse" not in resumed and resumed["es/iterations"] == 3


def test_es_phase_stops_at_its_frame_budget(tmp_path):
    one = train(compose_train(TINY_ES + ["algo.es_iterations=1"]), tmp_path / "one")
    budget = [f"algo.es_frames={one['es/frames']}", "algo.es_iterations=5"]
    metrics = train(compose_train(TINY_ES + budget), tmp_path / "budget")
    assert metrics["es/iterations"] == 1 and metrics["es/frames"] == one["es/frames"]
    resumed = train(compose_train(TINY_ES + budget + ["resume=true"]), tmp_path / "budget")
    assert resumed["es/iterations"] == 1  # the budget is spent: no further iteration
    more = [f"algo.es_frames={one['es/frames'] + 1}", "algo.es_iterations=5"]
    assert train(compose_train(TINY_ES + more), tmp_path / "more")["es/iterations"] == 2


@pytest.mark.parametrize(
    "override",
    ["algo.es_sigma=0", "algo.es_pairs=0", "algo.es_iterations=-1", "algo.es_frames=-1"],
)
def test_bad_es_value_fails(override):
    with pytest.raises(ValueError, match=override.replace(".", r"\.")):
        compose_train([override])
