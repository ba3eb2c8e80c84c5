"""Typed configs and the Hydra tree: every YAML composes, bad values and unknown keys fail."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from hydra.errors import ConfigCompositionException
from torchrl.envs.utils import check_env_specs

from mtorch.config import CONF_DIR, EvalConfig, GridConfig, MethodConfig, to_typed
from mtorch.envs.transport import TransportConfig, TransportEnv

METHOD_YAMLS = sorted(p.stem for p in (Path(CONF_DIR) / "method").glob("*.yaml"))
GRID_YAMLS = sorted(p.stem for p in (Path(CONF_DIR) / "grid").glob("*.yaml"))

EXPECTED_METHODS = {
    # name: (policy, global_comm, observe_priorities, priority_dynamics)
    "ours": ("learned", True, True, True),
    "ours_es": ("learned", True, True, True),
    "ours_mappo_es": ("learned", True, True, True),
    "ours_mix": ("learned", True, True, True),
    "ours_mixp": ("learned", True, True, True),
    "ours_clock": ("learned", True, True, True),
    "ours_nolisten": ("learned", False, True, True),
    "local": ("learned", False, True, True),
    "local_mix": ("learned", False, True, True),
    "nocom": ("learned", False, False, True),
    "nocom_mix": ("learned", False, False, True),
    "nodynamics": ("learned", False, False, False),
    "nodynamics_mix": ("learned", False, False, False),
    "nearest": ("nearest", True, True, True),
    "one": ("one", True, True, True),
    "nearest_one": ("nearest_one", True, True, True),
    "handset": ("handset", True, True, True),
    "eager_handset": ("eager_handset", True, True, True),
    "oracle": ("oracle", True, True, True),
}
"""SPEC §3's methods (and the hand-set ones) as the flags each YAML should come out with."""

EXPECTED_GRIDS = {
    "a": [(n, m, 0.5) for n in (3, 6) for m in (4, 6, 8, 10)],
    "b": [(6, 10, p) for p in (0.0, 0.25, 0.5, 0.75, 1.0)],
    "train_cell": [(3, 6, 0.5)],
    "c": [(n, m, 0.5) for n in (12, 24) for m in (20, 40)],
}
"""SPEC §4's grids, and grid C (large teams, [ours])."""


# --------------------------------------------------------------------------------------------
# Dataclass validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes,name,shown",
    [
        ({"heavy_prob": 1.5}, "heavy_prob", "1.5"),
        ({"heavy_prob": -0.1}, "heavy_prob", "-0.1"),
        ({"n_robots": 0}, "n_robots", "0"),
        ({"n_objects": -3}, "n_objects", "-3"),
        ({"n_neighbours": 0}, "n_neighbours", "0"),
        ({"n_robots": 2.5}, "n_robots", "2.5"),
        ({"horizon": 0}, "horizon", "0"),
        ({"action_mode": "bogus"}, "action_mode", "bogus"),
        ({"substeps": 1, "n_robots": 6}, "substeps", "1"),  # k·(1+N)·dt = 1.4 > 1
        ({"substeps": 0}, "substeps", "0"),
        ({"light_mass": 0.0}, "light_mass", "0.0"),
        ({"capacity": -1.0}, "capacity", "-1.0"),
        ({"robot_speed": 0.0}, "robot_speed", "0.0"),
        ({"period": 0.0}, "period", "0.0"),
        ({"delivery_tolerance": 0.0}, "delivery_tolerance", "0.0"),
        ({"contact_radius": -0.2}, "contact_radius", "-0.2"),
        ({"k_phi": -0.2}, "k_phi", "-0.2"),
        ({"arena_low": 9.0}, "arena_high", "8.0"),
        ({"goal_center": [1.0, 2.0, 3.0]}, "goal_center", "[1.0, 2.0, 3.0]"),
    ],
)
def test_bad_transport_values_name_the_key_and_value(changes, name, shown):
    with pytest.raises(ValueError) as error:
        TransportConfig(**changes)
    assert name in str(error.value) and shown in str(error.value)


def test_enough_substeps_are_accepted():
    # the bound k·(1+N)·dt <= 1 is inclusive: N = 4, k = 0.2, dt = 1 s
    assert TransportConfig(n_robots=4, substeps=1).dt == 1.0
    with pytest.raises(ValueError, match="substeps"):
        TransportConfig(n_robots=5, substeps=1)


@pytest.mark.parametrize(
    "changes,shown",
    [({"policy": "bogus"}, "bogus"), ({"stuck_threshold": -1.0}, "-1.0")],
)
def test_bad_method_values_name_the_key_and_value(changes, shown):
    with pytest.raises(ValueError) as error:
        MethodConfig(**changes)
    assert next(iter(changes)) in str(error.value) and shown in str(error.value)


def test_bad_eval_values_are_rejected():
    methods = {"nearest": MethodConfig(policy="nearest")}
    grids = {"A": GridConfig()}
    EvalConfig(method_defs=methods, methods=["nearest"], grids=grids)  # fine
    with pytest.raises(ValueError, match="trials=0"):
        EvalConfig(method_defs=methods, methods=["nearest"], grids=grids, trials=0)
    with pytest.raises(ValueError, match="bogus"):
        EvalConfig(method_defs=methods, methods=["bogus"], grids=grids)
    with pytest.raises(ValueError, match="grids"):
        EvalConfig(method_defs=methods, methods=["nearest"], grids={})


def test_method_env_config_sets_the_variant_and_nothing_else():
    base = TransportConfig(n_robots=4, heavy_prob=0.25)
    variant = MethodConfig(global_comm=False, observe_priorities=False).env_config(base)
    assert (variant.global_comm, variant.observe_priorities, variant.priority_dynamics) == (
        False,
        False,
        True,
    )
    assert variant.action_mode == "priority"
    assert dataclasses.replace(variant, global_comm=True, observe_priorities=True) == base
    assert MethodConfig(policy="one").env_config(base).action_mode == "select"
    assert base.global_comm and base.action_mode == "priority"  # not written back


# --------------------------------------------------------------------------------------------
# The Hydra tree
# --------------------------------------------------------------------------------------------


def test_default_eval_config_composes_and_converts(compose_eval):
    cfg = to_typed(compose_eval([]), EvalConfig)
    assert isinstance(cfg.env, TransportConfig) and cfg.env.horizon == 600
    assert set(cfg.method_defs) == set(EXPECTED_METHODS)
    assert all(isinstance(m, MethodConfig) for m in cfg.method_defs.values())
    assert set(cfg.methods) <= set(cfg.method_defs)
    assert cfg.grids["A"].cells() == EXPECTED_GRIDS["a"]
    assert cfg.grids["B"].cells() == EXPECTED_GRIDS["b"]


def test_every_method_and_grid_yaml_has_an_expectation():
    assert set(METHOD_YAMLS) == set(EXPECTED_METHODS)
    assert set(GRID_YAMLS) == set(EXPECTED_GRIDS)


@pytest.mark.parametrize("name", METHOD_YAMLS)
def test_every_method_yaml_composes(compose_eval, name):
    cfg = to_typed(compose_eval([f"+method@method_defs.probe={name}"]), EvalConfig)
    method = cfg.method_defs["probe"]
    assert isinstance(method, MethodConfig)
    flags = (method.policy, method.global_comm, method.observe_priorities, method.priority_dynamics)
    assert flags == EXPECTED_METHODS.get(name, flags)
    assert method == cfg.method_defs[name]  # same as the entry eval.yaml composes
    assert method.name == name  # what a checkpoint records


@pytest.mark.parametrize("name", METHOD_YAMLS)
def test_every_method_variant_passes_check_env_specs(compose_eval, name, tiny_cfg):
    method = to_typed(compose_eval([]), EvalConfig).method_defs[name]
    torch.manual_seed(0)
    check_env_specs(TransportEnv(method.env_config(tiny_cfg), num_envs=2))


@pytest.mark.parametrize("name", GRID_YAMLS)
def test_every_grid_yaml_composes(compose_eval, name):
    cfg = to_typed(compose_eval([f"+grid@grids.probe={name}"]), EvalConfig)
    assert isinstance(cfg.grids["probe"], GridConfig)
    assert cfg.grids["probe"].cells() == EXPECTED_GRIDS.get(name, cfg.grids["probe"].cells())


def test_overrides_reach_the_typed_config(compose_eval):
    cfg = to_typed(
        compose_eval(
            [
                "env.contact_radius=0.3",
                "env.n_neighbours=3",
                "trials=7",
                "method_defs.nearest_one.stuck_threshold=2.5",
            ]
        ),
        EvalConfig,
    )
    assert cfg.env.contact_radius == 0.3 and cfg.env.n_neighbours == 3 and cfg.trials == 7
    assert cfg.method_defs["nearest_one"].stuck_threshold == 2.5


def test_misspelt_key_fails_in_hydra(compose_eval):
    with pytest.raises(ConfigCompositionException, match="heavy_prb"):
        compose_eval(["env.heavy_prb=0.3"])


@pytest.mark.parametrize(
    "override",
    ["+env.unknown=1", "+method_defs.local.unknown=1", "+grids.A.unknown=[1]", "+unknown=1"],
)
def test_added_unknown_key_is_rejected(compose_eval, override):
    # Hydra accepts "+key=value" and OmegaConf.to_object would drop it: to_typed must refuse
    with pytest.raises((ConfigCompositionException, ValueError), match="unknown"):
        to_typed(compose_eval([override]), EvalConfig)


def test_wrong_type_fails_in_hydra(compose_eval):
    with pytest.raises(ConfigCompositionException, match="n_robots"):
        compose_eval(["env.n_robots=abc"])


def test_unknown_method_fails_with_a_clear_message(compose_eval):
    with pytest.raises(ValueError, match=r"bogus.*known"):
        to_typed(compose_eval(["methods=[bogus]"]), EvalConfig)


@pytest.mark.parametrize(
    "override,shown",
    [
        ("env.heavy_prob=1.5", "heavy_prob=1.5"),
        ("env.n_robots=0", "n_robots=0"),
        ("env.action_mode=bogus", "bogus"),
        ("method_defs.one.policy=bogus", "bogus"),
        ("trials=0", "trials=0"),
        ("seed=-1", "seed=-1"),
        ("train_seeds=[0,-2]", r"train_seeds=\[0, -2\]"),
    ],
)
def test_bad_value_through_hydra_names_key_and_value(compose_eval, override, shown):
    with pytest.raises(ValueError, match=shown):
        to_typed(compose_eval([override]), EvalConfig)


def test_tiny_eval_fixture_is_tiny(tiny_eval_cfg):
    cells = [cell for grid in tiny_eval_cfg.grids.values() for cell in grid.cells()]
    assert tiny_eval_cfg.trials == 2 and len(cells) == 3
    assert tiny_eval_cfg.env.horizon == 40
