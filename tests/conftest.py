"""Tiny shared fixtures: environments, hand-built states, rollouts and the composed Hydra config.

Everything here is small (N <= 3, M <= 4, a few scenarios) so the whole suite runs in seconds.
Helpers that tests call are handed out as fixtures returning plain functions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict, TensorDictBase

from mtorch.config import CONF_DIR, EvalConfig, register_configs, to_typed
from mtorch.envs.transport import TransportConfig, TransportEnv, advance, nearest_objects

register_configs()

TINY = TransportConfig(n_robots=3, n_objects=4, n_neighbours=2, horizon=20)
"""The task every environment test starts from."""

TINY_EVAL_OVERRIDES = [
    "trials=2",
    "methods=[nearest,one,nearest_one,handset]",
    "grid@grids.A=train_cell",
    "grid@grids.B=train_cell",
    "grids.A.n_objects=[2,3]",
    "grids.B.n_robots=[2]",
    "grids.B.n_objects=[2]",
    "grids.B.heavy_prob=[0.0]",
    "env.horizon=40",
    "jobs=1",
]
"""Real eval config shrunk to 2 trials, 3 cells, 4 scripted methods and a 40 s horizon."""


def _compose_eval(overrides: list[str]):
    """Compose ``conf/eval.yaml`` with Hydra's compose API (no typed conversion)."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("eval", overrides=overrides)


def _td_equal(a: TensorDictBase, b: TensorDictBase) -> bool:
    """Same leaf keys and every leaf bit-identical."""
    keys_a, keys_b = set(a.keys(True, True)), set(b.keys(True, True))
    assert keys_a == keys_b, keys_a ^ keys_b
    return all(torch.equal(a.get(k), b.get(k)) for k in keys_a)


@pytest.fixture
def tiny_cfg() -> TransportConfig:
    return TINY


@pytest.fixture
def compose_eval() -> Callable[[list[str]], object]:
    """``compose_eval(overrides)``: the composed (untyped) ``conf/eval.yaml``."""
    return _compose_eval


@pytest.fixture
def td_equal() -> Callable[[TensorDictBase, TensorDictBase], bool]:
    """``td_equal(a, b)``: same leaf keys, every leaf bit-identical."""
    return _td_equal


@pytest.fixture
def next_step() -> Callable[[TransportEnv, TensorDictBase], TensorDictBase]:
    """``next_step(env, td)``: ``step_mdp`` as a user loop calls it (memory keys kept)."""
    return advance


@pytest.fixture
def make_env() -> Callable[..., TransportEnv]:
    """``make_env(num_envs=1, seed=0, **changes)``: the tiny task with TransportConfig changes."""

    def make(num_envs: int = 1, seed: int = 0, **changes) -> TransportEnv:
        cfg = dataclasses.replace(TINY, **changes)
        return TransportEnv(cfg, num_envs=num_envs, seed=seed)

    return make


@pytest.fixture
def set_state() -> Callable[..., TensorDictBase]:
    """``set_state(env, robot_pos=..., object_pos=..., mass=..., [phi, delivered, selection,
    moved, stuck_time])`` overwrites the state of a reset env by hand (each value [B, ...],
    anything not given keeps its reset value) and returns the observation tensordict a policy
    would see, as ``env.reset()`` would."""

    def place(env: TransportEnv, **values) -> TensorDictBase:
        if env._state is None:
            env.reset()
        state = env._state.clone()
        for key, value in values.items():
            old = state.get(key)
            state.set(key, torch.as_tensor(value, dtype=old.dtype).reshape(old.shape))
        index, valid = nearest_objects(
            state["robot_pos"], state["object_pos"], state["delivered"], env.cfg.n_neighbours
        )
        state.set("object_index", index)
        state.set("object_valid", valid)
        env._state = state
        return env._output(state, with_reward=False)

    return place


@pytest.fixture
def run_policy() -> Callable[..., list[TensorDictBase]]:
    """``run_policy(env, policy, td, steps)``: step ``policy`` from observation ``td`` without
    resets; returns each step's tensordict (action at the root, result under "next"). Stops
    early once every scenario is done."""

    @torch.no_grad()
    def run(env: TransportEnv, policy, td: TensorDictBase, steps: int) -> list[TensorDictBase]:
        history = []
        for _ in range(steps):
            td = env.step(policy(td))
            history.append(td.clone())
            if td.get(("next", "done")).all():
                break
            td = advance(env, td)
        return history

    return run


@pytest.fixture
def random_actions() -> Callable[..., TensorDict]:
    """``random_actions(env, generator)``: a valid action tensordict drawn from ``generator``."""

    def draw(env: TransportEnv, generator: torch.Generator) -> TensorDict:
        cfg, b = env.cfg, env.num_envs
        if cfg.action_mode == "select":
            action = torch.randint(cfg.n_objects, (b, cfg.n_robots, 1), generator=generator)
        else:
            action = torch.rand(b, cfg.n_robots, cfg.action_dim, generator=generator)
        return TensorDict({env.action_key: action}, batch_size=[b])

    return draw


@pytest.fixture
def tiny_eval_cfg() -> EvalConfig:
    """The real ``conf/eval.yaml``, composed with TINY_EVAL_OVERRIDES and converted."""
    return to_typed(_compose_eval(TINY_EVAL_OVERRIDES), EvalConfig)


def _stochastic_checkpoint(directory, name: str, method, seed: int = 0):
    """A freshly initialised stochastic (PPO-style) actor saved as ``<dir>/<name>/seed<k>.pt``."""
    from mtorch.modules.actor import observation_signature
    from mtorch.modules.policy import make_stochastic_actor

    cfg = method.env_config(TransportConfig())
    torch.manual_seed(seed)
    actor = make_stochastic_actor(TransportEnv(cfg, num_envs=1, seed=0), depth=1, num_cells=8)
    path = directory / name / f"seed{seed}.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    architecture = {"kind": "stochastic", "depth": 1, "num_cells": 8}
    config = {"method": dataclasses.asdict(method)}
    payload = {"actor": actor.state_dict(), "signature": observation_signature(cfg)}
    torch.save({**payload, "architecture": architecture, "config": config}, path)
    return path


@pytest.fixture
def stochastic_checkpoint() -> Callable[..., object]:
    """``stochastic_checkpoint(dir, name, method, seed=0)``: a freshly initialised stochastic
    (PPO-style) actor saved as ``<dir>/<name>/seed<k>.pt``; returns its path."""
    return _stochastic_checkpoint
