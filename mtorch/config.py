"""Typed configuration schemas behind every YAML in ``conf/``, and their conversion.

The Hydra entry points compose a config, call :func:`to_typed` once and hand the plain dataclass
to a library function that never imports Hydra.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from mtorch.envs.transport import TransportConfig

CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")
"""The repository's ``conf/`` (the package is installed in editable mode)."""
POLICIES = ("learned", "nearest", "one", "nearest_one", "handset")


@dataclass
class MethodConfig:
    """One method of SPEC §3: which policy acts, and the environment variant it acts in."""

    policy: str = "learned"
    """"learned" (an actor checkpoint) or a scripted policy: nearest, one, nearest_one, handset."""
    global_comm: bool = True
    """Robots may listen to broadcast priorities (False: Local)."""
    observe_priorities: bool = True
    """Priorities are in the observation (False: No-com)."""
    priority_dynamics: bool = True
    """First-order lag of φ towards c (False: No-dynamics)."""
    stuck_threshold: float = 1.0
    """t_s of Nearest-one (s)."""

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"method.policy={self.policy!r} must be one of {POLICIES}")
        if self.stuck_threshold < 0:
            raise ValueError(f"method.stuck_threshold={self.stuck_threshold!r} must be >= 0")

    @property
    def action_mode(self) -> str:
        """The env action mode this method's policy acts in."""
        from mtorch.modules.scripted import SCRIPTED

        return SCRIPTED[self.policy].action_mode if self.policy in SCRIPTED else "priority"

    def env_config(self, env: TransportConfig, **changes: Any) -> TransportConfig:
        """``env`` turned into this method's variant, with any further field changes."""
        return dataclasses.replace(
            env,
            global_comm=self.global_comm,
            observe_priorities=self.observe_priorities,
            priority_dynamics=self.priority_dynamics,
            action_mode=self.action_mode,
            **changes,
        )


@dataclass
class GridConfig:
    """A grid of evaluation cells: the product of its three axes."""

    n_robots: list[int] = field(default_factory=lambda: [3])
    """N values."""
    n_objects: list[int] = field(default_factory=lambda: [6])
    """M values."""
    heavy_prob: list[float] = field(default_factory=lambda: [0.5])
    """P values."""

    def cells(self) -> list[tuple[int, int, float]]:
        """Every (N, M, P) of the grid, in order."""
        return list(itertools.product(self.n_robots, self.n_objects, self.heavy_prob))


@dataclass
class EvalConfig:
    """``mtorch-eval``: methods x grids x trials (SPEC §4)."""

    env: TransportConfig = field(default_factory=lambda: TransportConfig(horizon=600))
    """Task and physics; N, M and P are set per cell by the grids."""
    method_defs: dict[str, MethodConfig] = field(default_factory=dict)
    """Every known method by name (composed from conf/method/)."""
    methods: list[str] = field(default_factory=lambda: ["nearest", "one", "nearest_one"])
    """Names of the methods to evaluate."""
    grids: dict[str, GridConfig] = field(default_factory=dict)
    """Named grids of cells (A: scalability, B: versatility)."""
    trials: int = 100
    """Trials per cell, run as one batched environment; every method sees the same seeds."""
    seed: int = 0
    """Seed of the trial initial states (and of the One policy's draws)."""
    train_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Training seeds whose checkpoints are evaluated for learned methods."""
    checkpoint_dir: str = "outputs/reference/checkpoints"
    """Learned methods load ``<checkpoint_dir>/<method>/seed<k>.pt``."""
    device: str = "cpu"
    """Where the evaluation runs."""

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"trials={self.trials!r} must be >= 1")
        unknown = [m for m in self.methods if m not in self.method_defs]
        if unknown:
            raise ValueError(f"methods={unknown} unknown; known: {sorted(self.method_defs)}")
        if not self.grids:
            raise ValueError("grids is empty: give at least one grid of cells")


def register_configs() -> None:
    """Put the schemas in Hydra's ConfigStore, for the YAMLs' ``defaults`` to name."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="eval_schema", node=EvalConfig)
    cs.store(group="env", name="transport_schema", node=TransportConfig)
    cs.store(group="method", name="method_schema", node=MethodConfig)


def to_typed(cfg: DictConfig, schema: type) -> Any:
    """Convert a composed config to its dataclass, refusing keys the schema does not have.

    ``OmegaConf.to_object`` silently drops keys added with ``+key=value``; they fail here.
    """
    _reject_unknown(cfg, schema, prefix="")
    return OmegaConf.to_object(cfg)


def _reject_unknown(node: Any, schema: Any, prefix: str) -> None:
    if isinstance(node, ListConfig) or not isinstance(node, DictConfig):
        return
    if dataclasses.is_dataclass(schema):
        fields = {f.name: f.type for f in dataclasses.fields(schema)}
        hints = _type_hints(schema)
        for key in node.keys():
            if key not in fields:
                raise ValueError(f"unknown config key {prefix + str(key)!r}; "
                                 f"{schema.__name__} has {sorted(fields)}")
            _reject_unknown(node[key], hints.get(key), f"{prefix}{key}.")
    elif getattr(schema, "__origin__", None) is dict:
        value_type = schema.__args__[1]
        for key in node.keys():
            _reject_unknown(node[key], value_type, f"{prefix}{key}.")


def _type_hints(schema: type) -> dict[str, Any]:
    import typing

    return typing.get_type_hints(schema)
