"""The learned modules: sizes from specs, decentralised actor, centralised critic, portability."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict

from mtorch.config import MethodConfig, TrainConfig
from mtorch.envs import TransportConfig, TransportEnv
from mtorch.modules.actor import load_actor, make_actor, make_critic
from mtorch.train import save_actor

CFG = TransportConfig(n_robots=3, n_objects=6)


def observation(env: TransportEnv, seed: int = 0) -> TensorDict:
    return env.reset() if seed == 0 else TransportEnv(env.cfg, env.num_envs, seed=seed).reset()


def test_sizes_come_from_the_specs():
    for cfg in (CFG, dataclasses.replace(CFG, observe_priorities=False, n_neighbours=3)):
        env = TransportEnv(cfg, num_envs=5)
        td = make_actor(env, depth=2, num_cells=8)(env.reset())
        assert td.get(env.action_key).shape == (5, cfg.n_robots, cfg.n_neighbours + 2)
        action = td.get(env.action_key)
        assert ((action >= 0) & (action <= 1)).all()
        q = make_critic(env, depth=2, num_cells=8)(td).get(("agents", "state_action_value"))
        assert q.shape == (5, cfg.n_robots, 1)


def test_action_margin_lets_the_actor_reach_the_bounds():
    """With a margin the tanh maps past [0, 1], so that 0 and 1 themselves are reached at a finite
    output (the env clips); without one they are only approached."""
    env = TransportEnv(CFG, num_envs=2)
    for margin in (0.0, 0.05):
        actor = make_actor(env, depth=1, num_cells=4, action_margin=margin)
        *_, weight, bias = actor.parameters()  # the output layer
        with torch.no_grad():
            weight.zero_()
            for value in (-3.0, 3.0):  # tanh(±3) = ±0.995
                bias.fill_(value)
                action = actor(env.reset()).get(env.action_key)
                beyond = (action < 0) if value < 0 else (action > 1)
                assert beyond.all() if margin else not beyond.any()


def test_actor_is_decentralised_and_shared():
    env = TransportEnv(dataclasses.replace(CFG, n_robots=6, n_neighbours=1), num_envs=4)
    actor = make_actor(env, depth=2, num_cells=16)
    td = env.reset()
    base = actor(td.clone()).get(env.action_key)
    perturbed = td.clone()
    perturbed.get(("agents", "observation"))[:, 5] += 3.0  # robot 5's own observation only
    out = actor(perturbed).get(env.action_key)
    assert torch.equal(out[:, :5], base[:, :5])  # nobody else's action moved
    assert not torch.equal(out[:, 5], base[:, 5])
    # shared parameters: two robots with the same observation act the same
    same = td.clone()
    obs = same.get(("agents", "observation"))
    obs[:, 1] = obs[:, 0]
    acted = actor(same).get(env.action_key)
    assert torch.allclose(acted[:, 0], acted[:, 1])


def test_critic_is_centralised():
    env = TransportEnv(CFG, num_envs=4)
    actor, critic = make_actor(env, 2, 16), make_critic(env, 2, 16)
    td = actor(env.reset())
    base = critic(td.clone()).get(("agents", "state_action_value"))
    for key in (("agents", "observation"), env.action_key):
        perturbed = td.clone()
        perturbed.get(key)[:, 2] += 0.3  # robot j = 2
        q = critic(perturbed).get(("agents", "state_action_value"))
        assert not torch.allclose(q[:, 0], base[:, 0]), key  # robot i = 0 sees it


def test_checkpoint_round_trip_and_any_n(tmp_path):
    env = TransportEnv(CFG, num_envs=3)
    cfg = TrainConfig()
    cfg = dataclasses.replace(cfg, algo=dataclasses.replace(cfg.algo, action_margin=0.05))
    actor = make_actor(env, depth=4, num_cells=64, action_margin=0.05)
    with torch.no_grad():  # make the weights differ from any fresh init
        for p in actor.parameters():
            p.add_(0.01 * torch.randn_like(p))
    path = tmp_path / "actor.pt"
    save_actor(path, actor, {"depth": 4, "num_cells": 64, "action_margin": 0.05}, cfg, CFG)
    loaded = load_actor(path, CFG)
    td = env.reset()
    assert torch.equal(
        actor(td.clone()).get(env.action_key), loaded(td.clone()).get(env.action_key)
    )
    big = dataclasses.replace(CFG, n_robots=6, n_objects=10)
    big_env = TransportEnv(big, num_envs=2)
    acted = load_actor(path, big)(big_env.reset()).get(big_env.action_key)
    assert acted.shape == (2, 6, 4)


def test_checkpoint_with_another_observation_layout_fails(tmp_path):
    env = TransportEnv(CFG, num_envs=1)
    path = tmp_path / "actor.pt"
    save_actor(path, make_actor(env, 2, 8), {"depth": 2, "num_cells": 8}, TrainConfig(), CFG)
    nocom = MethodConfig(global_comm=False, observe_priorities=False).env_config(CFG)
    with pytest.raises(ValueError, match="observation layout.*obs_dim"):
        load_actor(path, nocom)
    with pytest.raises(FileNotFoundError, match="no actor checkpoint"):
        load_actor(tmp_path / "missing.pt", CFG)
