"""Policy pieces: scripted policies, and (with training) the actor and critic."""

from __future__ import annotations

import pickle
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from mtorch.config import REFERENCE_CHECKPOINTS, MethodConfig
from mtorch.envs import TransportConfig
from mtorch.modules.scripted import SCRIPTED

VARIANT_FLAGS = ("global_comm", "observe_priorities", "priority_dynamics")
"""The MethodConfig fields that make a learned method what it is (SPEC §3)."""


def make_policy(
    name: str,
    method: MethodConfig,
    env_cfg: TransportConfig,
    generator: torch.Generator | None = None,
    checkpoint_dir: str = REFERENCE_CHECKPOINTS,
    train_seed: int | None = None,
    device: str = "cpu",
    allow_method_mismatch: bool = False,
    concentration_scale: float | None = None,
    run_checkpoint: str = "best",
) -> TensorDictModuleBase:
    """The policy that acts for ``method`` in an env configured by ``env_cfg``.

    A learned method loads its actor from :func:`checkpoint_path` of ``checkpoint_dir``, ``name``,
    ``train_seed`` and ``run_checkpoint``
    after :func:`read_checkpoint` and :func:`check_method` accepted the file (a ValueError when
    it was trained as another method, unless ``allow_method_mismatch``); a stochastic actor's
    Beta concentrations are multiplied by ``concentration_scale`` instead of its saved factor.
    """
    if method.policy == "nearest_one":
        return SCRIPTED["nearest_one"](method.stuck_threshold, generator=generator)
    if method.policy in SCRIPTED and SCRIPTED[method.policy].action_mode == "priority":
        return SCRIPTED[method.policy](env_cfg.n_neighbours, generator=generator)
    if method.policy in SCRIPTED:
        return SCRIPTED[method.policy](generator=generator)
    from mtorch.modules.actor import load_actor

    path = checkpoint_path(checkpoint_dir, name, train_seed, run_checkpoint)
    check_method(read_checkpoint(path), name, method, path, allow_method_mismatch)
    return load_actor(path, env_cfg, device=device, concentration_scale=concentration_scale)


def checkpoint_path(
    checkpoint_dir: str | Path, name: str, train_seed: int | None, run_checkpoint: str = "best"
) -> Path:
    """The actor of ``name`` trained with ``train_seed``: a published ``<dir>/<name>/seed<k>.pt``,
    or one of a training run dir, ``<dir>/<name>/seed<k>/checkpoints/<run_checkpoint>.pt``
    (``best``: the actor mtorch-train selected; ``actor``: its final one; ``selected``: the one
    ``python -m mtorch.eval.select`` chose). ``mtorch-train`` writes runs under
    ``outputs/train/<algo>``."""
    published = Path(checkpoint_dir) / name / f"seed{train_seed}.pt"
    run = Path(checkpoint_dir) / name / f"seed{train_seed}" / "checkpoints" / f"{run_checkpoint}.pt"
    return run if not published.is_file() and run.is_file() else published


def read_checkpoint(path: str | Path) -> dict:
    """The actor checkpoint at ``path``, read with ``torch.load(weights_only=True)``: tensors and
    plain data only, so a shared file cannot run code. Every failure names the path."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no actor checkpoint at {path}: train it with mtorch-train, "
            "or point checkpoint_dir=... at a run's checkpoints"
        )
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise ValueError(
            f"checkpoint {path} holds objects other than tensors and plain data, which "
            f"torch.load(weights_only=True) refuses (they could run code): {error}"
        ) from error
    except (EOFError, OSError, RuntimeError) as error:
        raise ValueError(
            f"checkpoint {path} is unreadable (truncated or corrupt?): {error}"
        ) from error
    if not isinstance(saved, dict) or "actor" not in saved:
        keys = sorted(saved) if isinstance(saved, dict) else type(saved).__name__
        raise ValueError(f"{path} is not an actor checkpoint (it holds {keys})")
    return saved


def stored_method(saved: dict) -> dict | None:
    """The variant flags the checkpoint's actor was trained with, or None when it stores none."""
    method = (saved.get("config") or {}).get("method")
    if not isinstance(method, dict) or not all(flag in method for flag in VARIANT_FLAGS):
        return None
    return {flag: method[flag] for flag in VARIANT_FLAGS}


def check_method(
    saved: dict,
    name: str,
    method: MethodConfig,
    path: str | Path,
    allow_mismatch: bool = False,
    known: dict[str, MethodConfig] | None = None,
) -> None:
    """Refuse an actor trained as another method than ``method`` (evaluated as ``name``): its
    stored variant flags (``config.method``, in old and new checkpoints alike) must equal the
    method's; names may differ (a method may be evaluated under another name). The stored name
    (``saved["method"]``, newer checkpoints), or else the ``known`` method definitions that have
    the stored flags, tell the message what the checkpoint is. With ``allow_mismatch`` nothing
    is refused."""
    if allow_mismatch:
        return
    flags = stored_method(saved)
    if flags is None:
        raise ValueError(
            f"checkpoint {path} does not store the method it was trained as, so it cannot be "
            f"checked against {name!r}; pass allow_method_mismatch=true to evaluate it anyway"
        )
    expected = {flag: getattr(method, flag) for flag in VARIANT_FLAGS}
    if flags == expected:
        return
    diff = ", ".join(
        f"{k}={flags[k]} (not {expected[k]})" for k in VARIANT_FLAGS if flags[k] != expected[k]
    )
    trained_as = [saved["method"]] if isinstance(saved.get("method"), str) else []
    trained_as = trained_as or [
        other
        for other, definition in (known or {}).items()
        if definition.policy == "learned"
        and all(getattr(definition, flag) == flags[flag] for flag in VARIANT_FLAGS)
    ]
    alias = f" (as {' / '.join(map(repr, trained_as))})" if trained_as else ""
    raise ValueError(
        f"checkpoint {path} was trained with {diff}{alias}, but is evaluated as {name!r}; "
        "evaluate it under its own method, or pass allow_method_mismatch=true"
    )
