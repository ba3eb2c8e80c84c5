"""The learned pieces of MADDPG (SPEC §2): the shared actor π(o_i) and the centralised critic.

The actor is one MLP applied to every robot (parameters shared), so a network trained with N=3
runs any N: :func:`load_actor` rebuilds it for the target env and loads the same weights.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhDelta

from mtorch.envs import TransportConfig

OBS = ("agents", "observation")
PARAM = ("agents", "param")
OBS_ACTION = ("agents", "obs_action")
Q_VALUE = ("agents", "state_action_value")


class ObservationScale(nn.Module):
    """Fixed affine scaling ``(o − shift) · scale`` of o_i, the env's one definition
    (:func:`mtorch.envs.transport.observation_scaling`); buffers, not learned, so checkpoints
    are portable."""

    def __init__(self, cfg: TransportConfig) -> None:
        super().__init__()
        from mtorch.envs.transport import observation_scaling

        shift, scale = observation_scaling(cfg)
        self.register_buffer("shift", shift)
        self.register_buffer("scale", scale)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.shift) * self.scale


def make_actor(
    env: EnvBase, depth: int = 4, num_cells: int = 64, action_margin: float = 0.0
) -> ProbabilisticActor:
    """π(o_i) → a_i = (c, α, β): a shared MultiAgentMLP, tanh mapped to the action bounds [0, 1]
    widened by ``action_margin`` on each side (TorchRL's TanhDelta); the env clips to [0, 1].
    Sizes come from the env's specs."""
    cfg: TransportConfig = env.cfg
    obs_dim = env.full_observation_spec_unbatched[OBS].shape[-1]
    action_spec = env.full_action_spec_unbatched[env.action_key]
    net = nn.Sequential(
        ObservationScale(cfg),
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=action_spec.shape[-1],
            n_agents=cfg.n_robots,
            centralized=False,
            share_params=True,
            depth=depth,
            num_cells=num_cells,
            activation_class=nn.ReLU,
        ),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[OBS], out_keys=[PARAM]),
        in_keys={"param": PARAM},
        out_keys=[env.action_key],
        spec=action_spec,
        distribution_class=TanhDelta,
        distribution_kwargs={
            "low": action_spec.space.low - action_margin,
            "high": action_spec.space.high + action_margin,
        },
        return_log_prob=False,
    )


GLOBAL_STATE = [
    ("agents", "phi"),
    ("objects", "position"),
    ("objects", "velocity"),
    ("objects", "delivered"),
    ("objects", "mass"),
]
"""Env state the critic may see besides the observations (``global_state=True``)."""


class CriticInput(nn.Module):
    """Per robot: its scaled observation and its action mapped to [-1, 1]; with global state,
    followed by every priority, every object's position, velocity, delivery flag and mass."""

    def __init__(self, cfg: TransportConfig, global_state: bool) -> None:
        super().__init__()
        self.scale = ObservationScale(cfg)
        self.global_state = global_state
        self.center = (cfg.arena_low + cfg.arena_high) / 2
        self.span = (cfg.arena_high - cfg.arena_low) / 2
        self.speed, self.heavy = max(cfg.object_speed, 1e-6), cfg.heavy_mass

    def forward(self, obs: torch.Tensor, action: torch.Tensor, *state: torch.Tensor):
        parts = [self.scale(obs), 2.0 * action - 1.0]  # [*B, N, F]
        if self.global_state:
            phi, position, velocity, delivered, mass = state
            shared = torch.cat(
                [
                    phi.flatten(-2),
                    ((position - self.center) / self.span).flatten(-2),
                    (velocity / self.speed).flatten(-2),
                    delivered.flatten(-2).float(),
                    (mass / self.heavy).flatten(-2),
                ],
                -1,
            )  # [*B, G]
            parts.append(shared.unsqueeze(-2).expand(*obs.shape[:-1], shared.shape[-1]))
        return torch.cat(parts, -1)

    @staticmethod
    def global_size(cfg: TransportConfig) -> int:
        return cfg.n_robots * cfg.n_objects + 6 * cfg.n_objects


def make_critic(
    env: EnvBase, depth: int = 4, num_cells: int = 64, global_state: bool = False
) -> TensorDictSequential:
    """Q(o_1..o_N, a_1..a_N): a centralised MultiAgentMLP over every robot's observation and
    action (and, with ``global_state``, the env state of ``GLOBAL_STATE``), linear output,
    written to ``("agents", "state_action_value")`` [*B, N, 1]."""
    cfg: TransportConfig = env.cfg
    obs_dim = env.full_observation_spec_unbatched[OBS].shape[-1]
    action_dim = env.full_action_spec_unbatched[env.action_key].shape[-1]
    inputs = obs_dim + action_dim + (CriticInput.global_size(cfg) if global_state else 0)
    state_keys = GLOBAL_STATE if global_state else []
    return TensorDictSequential(
        TensorDictModule(
            CriticInput(cfg, global_state),
            in_keys=[OBS, env.action_key, *state_keys],
            out_keys=[OBS_ACTION],
        ),
        TensorDictModule(
            MultiAgentMLP(
                n_agent_inputs=inputs,
                n_agent_outputs=1,
                n_agents=cfg.n_robots,
                centralized=True,
                share_params=True,
                depth=depth,
                num_cells=num_cells,
                activation_class=nn.ReLU,
            ),
            in_keys=[OBS_ACTION],
            out_keys=[Q_VALUE],
        ),
    )


def observation_signature(cfg: TransportConfig) -> dict:
    """What an actor checkpoint must agree on with the env it acts in."""
    return {
        "obs_dim": cfg.obs_dim,
        "n_neighbours": cfg.n_neighbours,
        "observe_priorities": cfg.observe_priorities,
        "action_dim": cfg.action_dim,
    }


def load_actor(
    path: str | Path,
    env_cfg: TransportConfig,
    device: str = "cpu",
    concentration_scale: float | None = None,
):
    """The actor of checkpoint ``path``, rebuilt for an env configured by ``env_cfg`` (any N, M).
    A stochastic actor's Beta concentrations are multiplied by ``concentration_scale`` where it
    is given, by the factor saved with it otherwise; a deterministic actor ignores it.

    Raises FileNotFoundError when there is no checkpoint, and ValueError when the checkpoint's
    observation layout differs from the env's.
    """
    from mtorch.envs import TransportEnv

    path = require_checkpoint(path)
    saved = torch.load(path, map_location=device, weights_only=True)
    check_signature(saved["signature"], env_cfg, path)
    env = TransportEnv(env_cfg, num_envs=1, device=device)
    architecture = dict(saved.get("architecture", {}))
    if architecture.pop("kind", "deterministic") == "stochastic":  # trained on-policy (PPO)
        from mtorch.modules.policy import make_stochastic_actor

        if concentration_scale is not None:
            architecture["concentration_scale"] = concentration_scale
        actor = make_stochastic_actor(env, **architecture)
    else:  # checkpoints older than action_margin get make_actor's default, 0: the range they had
        actor = make_actor(env, **architecture)
    actor.to(device).load_state_dict(saved["actor"])
    return actor.eval()


def require_checkpoint(path: str | Path) -> Path:
    """``path``, or a FileNotFoundError that says how to get the checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no actor checkpoint at {path}: train it with mtorch-train, "
            "or point checkpoint_dir=... at a run's checkpoints"
        )
    return path


def check_signature(saved: dict, env_cfg: TransportConfig, path: str | Path) -> None:
    """Fail clearly when a checkpoint was trained on another observation layout."""
    expected = observation_signature(env_cfg)
    diff = {k: (saved.get(k), v) for k, v in expected.items() if saved.get(k) != v}
    if diff:
        detail = ", ".join(f"{k}: checkpoint {a!r} vs env {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"checkpoint {path} does not match the env's observation layout ({detail})"
        )
