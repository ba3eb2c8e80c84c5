"""Policy pieces: scripted policies, and (with training) the actor and critic."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from mtorch.config import REFERENCE_CHECKPOINTS, MethodConfig
from mtorch.envs import TransportConfig
from mtorch.modules.scripted import SCRIPTED


def make_policy(
    name: str,
    method: MethodConfig,
    env_cfg: TransportConfig,
    generator: torch.Generator | None = None,
    checkpoint_dir: str = REFERENCE_CHECKPOINTS,
    train_seed: int | None = None,
    device: str = "cpu",
) -> TensorDictModuleBase:
    """The policy that acts for ``method`` in an env configured by ``env_cfg``."""
    if method.policy == "nearest_one":
        return SCRIPTED["nearest_one"](method.stuck_threshold, generator=generator)
    if method.policy in SCRIPTED and SCRIPTED[method.policy].action_mode == "priority":
        return SCRIPTED[method.policy](env_cfg.n_neighbours, generator=generator)
    if method.policy in SCRIPTED:
        return SCRIPTED[method.policy](generator=generator)
    from mtorch.modules.actor import load_actor

    return load_actor(checkpoint_path(checkpoint_dir, name, train_seed), env_cfg, device=device)


def checkpoint_path(checkpoint_dir: str | Path, name: str, train_seed: int | None) -> Path:
    """The actor of ``name`` trained with ``train_seed``: a published ``<dir>/<name>/seed<k>.pt``,
    or the selected actor of a training run dir, ``<dir>/<name>/seed<k>/checkpoints/best.pt``."""
    published = Path(checkpoint_dir) / name / f"seed{train_seed}.pt"
    run = Path(checkpoint_dir) / name / f"seed{train_seed}" / "checkpoints" / "best.pt"
    return run if not published.is_file() and run.is_file() else published
