"""Policy pieces: scripted policies, and (with training) the actor and critic."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase

from mtorch.config import MethodConfig
from mtorch.envs import TransportConfig
from mtorch.modules.scripted import SCRIPTED


def make_policy(
    name: str,
    method: MethodConfig,
    env_cfg: TransportConfig,
    generator: torch.Generator | None = None,
    checkpoint_dir: str = "outputs/reference/checkpoints",
    train_seed: int | None = None,
    device: str = "cpu",
) -> TensorDictModuleBase:
    """The policy that acts for ``method`` in an env configured by ``env_cfg``."""
    if method.policy == "nearest_one":
        return SCRIPTED["nearest_one"](method.stuck_threshold, generator=generator)
    if method.policy == "handset":
        return SCRIPTED["handset"](env_cfg.n_neighbours, generator=generator)
    if method.policy in SCRIPTED:
        return SCRIPTED[method.policy](generator=generator)
    from mtorch.modules.actor import load_actor

    return load_actor(f"{checkpoint_dir}/{name}/seed{train_seed}.pt", env_cfg, device=device)
