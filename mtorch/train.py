"""``mtorch-train``: one learned method, one seed, trained by the algorithm of ``algo=...``.

    mtorch-train method=local seed=2 algo=mappo
    python -m mtorch.train algo=maddpg algo.total_frames=2000000

This module only composes phases: an optional warm start (MADDPG recipes), the algorithm's
iterations (mtorch/algos/maddpg.py or ppo.py, behind the interface of mtorch/algos/), an optional
evolution-strategies phase (mtorch/algos/es.py) and the evaluations on held-out trials that
choose the kept actor. It writes into the run dir ``train/**.csv`` metrics (torchrl logger),
``config.yaml`` (the resolved config), ``checkpoints/last.pt`` (everything, for ``resume=true``;
``buffer-<frames>/`` beside it for MADDPG, ``es.pt`` in the ES phase), ``checkpoints/actor.pt``
(the final actor, small) and ``checkpoints/best.pt`` (the actor with the best held-out
evaluation: highest SR, then lowest TT).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import pickle
import shutil
import time
from pathlib import Path

import hydra
import torch
import yaml
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import set_exploration_type
from torchrl.record.loggers import get_logger
from tqdm import tqdm

from mtorch.algos import maddpg, ppo
from mtorch.algos.es import EvolutionStrategies
from mtorch.config import (
    CONF_DIR,
    PPOConfig,
    TrainConfig,
    cell_name,
    register_configs,
    to_typed,
    usage_errors,
)
from mtorch.envs import TransportEnv
from mtorch.eval.evaluate import EXPLORATION, BlockPolicy, RNGStream, evaluate_cell, stream_seed
from mtorch.io import atomic_write, atomic_write_text, crash_point, removed_if_left_empty
from mtorch.modules.actor import observation_signature
from mtorch.modules.policy import concentration_scaled

register_configs()

ES_STATE = "es.pt"  # the ES phase's state, next to last.pt
RESUMABLE_CHANGES = {  # keys a resumed run may change: budgets, cadence and how it runs
    "resume",
    "progress",
    "threads",
    "device",
    "logger",
    "eval_every",
    "checkpoint_every",
    "algo.total_frames",
    "algo.es_iterations",
    "algo.es_frames",
}


def make_learner(cfg: TrainConfig, envs: list[TransportEnv]):
    """The algorithm of ``cfg.algo`` (mtorch/algos/) on the training cells' ``envs``, with the
    actor it trains."""
    if isinstance(cfg.algo, PPOConfig):
        return ppo.PPO(cfg.algo, envs, cfg.device)
    return maddpg.MADDPG(cfg.algo, envs[0], cfg.device)


def training_cells(cfg: TrainConfig) -> list:
    """The env configs the run trains on: the method's variant of ``cfg.env`` and, with PPO's
    ``algo.extra_cells``, of the other cells."""
    env_cfg = cfg.method.env_config(cfg.env)
    return cfg.algo.training_cells(env_cfg) if isinstance(cfg.algo, PPOConfig) else [env_cfg]


def train(cfg: TrainConfig, output_dir: str | Path) -> dict[str, float]:
    """Train ``cfg.method`` with ``cfg.algo``; returns the final metrics (``train/…``,
    ``eval/…``, ``best/…``). Products run at ``cfg.matmul_precision``, the process's own
    precision again afterwards."""
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(cfg.matmul_precision)
    try:
        return _train(cfg, output_dir)
    finally:
        torch.set_float32_matmul_precision(previous)


def _train(cfg: TrainConfig, output_dir: Path) -> dict[str, float]:
    output_dir = Path(output_dir)
    ckpt_dir = output_dir / "checkpoints"
    resuming = cfg.resume and (ckpt_dir / "last.pt").is_file()
    saved = load_checkpoint(ckpt_dir / "last.pt", cfg) if resuming else None
    write_config(output_dir / "config.yaml", cfg)

    # -- seeding ---------------------------------------------------------------------------
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    cells = training_cells(cfg)
    env_cfg = cells[0]

    # -- environments and the algorithm --------------------------------------------------------
    envs = [  # the study's cell with the run's seed, any extra cell with a seed of its own
        TransportEnv(cell, num_envs=cfg.algo.num_envs, device=cfg.device, seed=cfg.seed + 7 * i)
        for i, cell in enumerate(cells)
    ]
    learner = make_learner(cfg, envs)
    actor = learner.actor
    actors = [cell.actor for cell in learner.cells] if hasattr(learner, "cells") else [actor]

    # -- resume, or warm start ---------------------------------------------------------------
    counters = {"iterations": 0, "last_eval": 0, "last_checkpoint": 0, "wall_time": 0.0}
    warm: dict[str, float] = {}
    if saved is not None:
        actor.load_state_dict(saved["actor"])
        learner.load_state_dict(saved["algorithm"])
        if saved.get("buffer"):
            learner.load(ckpt_dir / saved["buffer"])
        for each, snapshot in zip(envs, [saved["env"], *saved.get("extra_envs", [])], strict=True):
            each.restore(_snapshot_from_plain(snapshot, each))
        counters = saved["counters"]
        _truncate_logs(output_dir, counters)
    elif hasattr(learner, "warm_start"):
        warm = learner.warm_start(seed=cfg.seed + 7919)
    learner.start()  # the collector, after the env's restore
    if saved is not None:
        torch.set_rng_state(saved["rng"])

    # -- logging ---------------------------------------------------------------------------
    logger = get_logger(
        cfg.logger,
        logger_name=str(output_dir),
        experiment_name="train",
        wandb_kwargs={"config": OmegaConf.to_container(OmegaConf.structured(cfg))},
    )
    bar = tqdm(
        total=cfg.algo.total_frames,
        initial=learner.frames,
        unit="frame",
        disable=not cfg.progress,
        dynamic_ncols=True,
        mininterval=10.0,
    )
    for name, value in warm.items():
        logger.log_scalar(name, value, step=0)
    metrics: dict[str, float] = dict(warm)
    clock = time.perf_counter()

    def checkpoint() -> None:
        save_checkpoint(ckpt_dir, cfg, envs, learner, counters)

    def evaluate(frames: int) -> dict[str, float]:
        if counters.get("evaluated_at") == frames:  # this actor was evaluated already
            return dict(counters["evaluation"])
        evaluation = _evaluate(actors, cfg, cells)
        counters["evaluated_at"], counters["evaluation"] = frames, evaluation
        for name, value in evaluation.items():
            logger.log_scalar(name, value, step=frames)
        _keep_best(evaluation, counters, frames, ckpt_dir / "best.pt", learner, cfg, env_cfg)
        if cfg.keep_evaluated:
            save_actor(
                ckpt_dir / f"actor-{frames}.pt", learner.actor, learner.architecture, cfg, env_cfg
            )
        return evaluation

    # -- loop ------------------------------------------------------------------------------
    first = True
    while not learner.done():
        frames_before = learner.frames
        metrics.update(learner.step())
        crash_point("iteration")
        counters["iterations"] += 1
        frames = learner.frames
        elapsed = counters["wall_time"] + time.perf_counter() - clock
        if first:  # the projected wall time, from the first batch of this invocation
            first, spent = False, time.perf_counter() - clock
            left = (cfg.algo.total_frames - frames) * spent / max(frames - frames_before, 1)
            tqdm.write(
                f"mtorch-train: {cfg.algo.total_frames:,} frames, projected "
                f"{left / 60:.1f} min more at the first batch's {(frames - frames_before) / spent:,.0f} "
                "frames/s (evaluations extra)"
            )
        metrics["train/frames_per_s"] = frames / max(elapsed, 1e-9)
        for name, value in metrics.items():
            if name not in warm:
                logger.log_scalar(name, value, step=frames)
        if frames - counters["last_eval"] >= cfg.eval_every:
            counters["last_eval"] = frames
            evaluation = evaluate(frames)
            bar.set_postfix(SR=evaluation["eval/SR"], TT=evaluation["eval/TT"], refresh=False)
        bar.update(frames - frames_before)
        bar.set_description(
            f"R1={metrics.get('train/R1', math.nan):.2f} "
            f"R2={metrics.get('train/R2', math.nan):.1f}",
            refresh=False,
        )
        if learner.done() or frames - counters["last_checkpoint"] >= cfg.checkpoint_every:
            counters["last_checkpoint"] = frames
            clock, counters["wall_time"] = time.perf_counter(), elapsed
            checkpoint()
    learner.close()
    bar.close()
    if not (ckpt_dir / "last.pt").is_file():  # a warm start and no iteration
        checkpoint()

    # -- final evaluation (done already if a resumed run had reached the ES phase) -------------
    in_es_phase = cfg.resume and (ckpt_dir / ES_STATE).is_file()
    if not in_es_phase:
        metrics.update(evaluate(learner.frames))
    if getattr(cfg.algo, "es_iterations", 0):  # the ES phase of the MADDPG recipes
        metrics.update(_evolve(learner, cfg, env_cfg, ckpt_dir, logger, counters))
    save_actor(ckpt_dir / "actor.pt", actor, learner.architecture, cfg, env_cfg)
    metrics.update({f"best/{k.split('/')[-1]}": v for k, v in counters["best"].items()})
    metrics["train/frames"] = learner.frames
    if hasattr(learner, "summary"):
        metrics.update(learner.summary())
    return metrics


def _evolve(learner, cfg: TrainConfig, env_cfg, ckpt_dir: Path, logger, counters: dict) -> dict:
    """The ES phase (mtorch/algos/es.py) on trials of the held-out evaluation's cell and horizon,
    for ``algo.es_iterations`` iterations or until it has rolled ``algo.es_frames``, evaluated
    every ``algo.es_eval_every`` iterations (and at its end) to choose ``best.pt``.
    Its state goes to ``checkpoints/es.pt`` after every iteration, for ``resume=true``.

    The population's mean R1 and R2 (``train/R1``, ``train/R2``) and the evaluations
    (``eval/…``) continue the curves of the phase before, at the frames rolled so far. The
    population's trials run to completion (up to the evaluation horizon), so their returns
    compare across methods of this phase, not with 150-step training episodes."""
    algo, path, actor = cfg.algo, ckpt_dir / ES_STATE, learner.actor
    es = EvolutionStrategies(
        actor, algo, dataclasses.replace(env_cfg, horizon=cfg.eval_horizon), cfg.seed, cfg.device
    )
    if cfg.resume and path.is_file():
        saved = _load(path, cfg.device)
        es.load_state_dict(saved["es"])
        counters.update(saved["counters"])
    evaluation: dict[str, float] = {}
    bar = tqdm(
        range(es.iteration, algo.es_iterations),
        initial=es.iteration,
        total=algo.es_iterations,
        unit="it",
        desc="ES",
        disable=not cfg.progress,
        dynamic_ncols=True,
    )

    def spent() -> bool:
        return 0 < algo.es_frames <= counters.get("es_frames", 0)

    for _ in bar:
        if spent():
            break
        rolled = es.step()
        crash_point("es.iteration")
        counters["es_iterations"] = es.iteration
        counters["es_frames"] = counters.get("es_frames", 0) + int(rolled.pop("es/frames"))
        frames = learner.frames + counters["es_frames"]
        for name, value in rolled.items():  # the returns continue the curves (by frames)
            logger.log_scalar(
                name, value, step=frames if name.startswith("train/") else es.iteration
            )
        bar.set_postfix(cost=rolled["es/cost_mean"], refresh=False)
        last = es.iteration == algo.es_iterations or spent()
        if es.iteration % algo.es_eval_every == 0 or last:
            evaluation = _evaluate([actor], cfg, [env_cfg])
            for name, value in evaluation.items():
                logger.log_scalar(name, value, step=frames)
            _keep_best(
                evaluation, counters, learner.frames, ckpt_dir / "best.pt", learner, cfg, env_cfg
            )
        state = {"es": es.state_dict(), "counters": counters}
        atomic_write(path, lambda tmp, state=state: torch.save(state, tmp))
    bar.close()
    if not evaluation:  # resumed after the last iteration
        evaluation = _evaluate([actor], cfg, [env_cfg])
    return {**evaluation, "es/iterations": es.iteration, "es/frames": counters.get("es_frames", 0)}


# --------------------------------------------------------------------------------------------
# Evaluation and model selection
# --------------------------------------------------------------------------------------------


@torch.no_grad()
def _evaluate(actors: list, cfg: TrainConfig, cells: list) -> dict[str, float]:
    """SR and TT over held-out trials (SPEC §4), with the action ``cfg.eval_action`` says (the
    mean by default), at each training cell (``actors[i]`` acts in ``cells[i]``): ``eval/…`` at
    the first, ``eval/<name>/…`` at the others (``cell_name``), and with several cells
    ``select/SR``, ``select/TT``, their means, which choose ``best.pt``. Sampled actions draw from
    a private stream, so the training RNG is untouched."""
    evaluation = {}
    prefixes = ["eval/"] + [f"eval/{cell_name(c, cells[0])}/" for c in cells[1:]]
    for actor, cell, prefix in zip(actors, cells, prefixes, strict=True):
        eval_cfg = dataclasses.replace(cell, horizon=cfg.eval_horizon)
        policy = actor
        if cfg.eval_action == "sample":
            key = stream_seed(cfg.eval_seed, cell.n_robots, cell.n_objects, cell.heavy_prob)
            policy = BlockPolicy([actor], cfg.eval_trials, [RNGStream(key, cfg.device)])
        with (
            set_exploration_type(EXPLORATION[cfg.eval_action]),
            concentration_scaled(actor, cfg.eval_concentration_scale),
        ):
            result = evaluate_cell(
                eval_cfg, cfg.method, cfg.eval_trials, cfg.eval_seed, policy, cfg.device
            )
        evaluation.update({prefix + k: v for k, v in result.items()})
    if len(cells) > 1:
        for metric in ("SR", "TT"):
            values = [evaluation[prefix + metric] for prefix in prefixes]
            evaluation[f"select/{metric}"] = sum(values) / len(values)  # NaN if one has NaN
    return evaluation


def _keep_best(evaluation: dict, counters: dict, frames: int, path: Path, learner, cfg, env_cfg):
    """Save the actor to ``path`` when ``evaluation`` beats the best so far (``_better``)."""
    if _better(evaluation, counters.get("best")):
        counters["best"] = {
            **{k: v for k, v in evaluation.items() if k.startswith("select/")},
            "eval/SR": evaluation["eval/SR"],
            "eval/TT": evaluation["eval/TT"],
            "frames": frames,
            "es_iterations": counters.get("es_iterations", 0),
        }
        save_actor(path, learner.actor, learner.architecture, cfg, env_cfg)


def _better(evaluation: dict, best: dict | None) -> bool:
    """Model selection on the held-out evaluation trials: higher SR, then lower TT (their means
    over the training cells, ``select/…``, when there are several)."""
    if best is None:
        return True
    key = "select/" if "select/SR" in evaluation else "eval/"
    tt, best_tt = evaluation[key + "TT"], best[key + "TT"]
    tt = math.inf if math.isnan(tt) else tt
    best_tt = math.inf if math.isnan(best_tt) else best_tt
    return (evaluation[key + "SR"], -tt) > (best[key + "SR"], -best_tt)


# --------------------------------------------------------------------------------------------
# Checkpoints: tensors and plain data only, loaded with weights_only=True
# --------------------------------------------------------------------------------------------


def actor_payload(actor, architecture: dict, cfg: TrainConfig, env_cfg) -> dict:
    """What rebuilds the actor anywhere (mtorch.modules.actor.load_actor): its weights, the
    observation layout it reads, its architecture, the method and algorithm that trained it,
    and the run's resolved config."""
    return {
        "actor": actor.state_dict(),
        "signature": observation_signature(env_cfg),
        "architecture": dict(architecture),
        "method": cfg.method.name,
        "algo": cfg.algo.name,
        "config": plain_config(cfg),
    }


def plain_config(cfg: TrainConfig) -> dict:
    return OmegaConf.to_container(OmegaConf.structured(cfg))


def save_actor(path: Path, actor, architecture: dict, cfg: TrainConfig, env_cfg) -> None:
    """The actor alone (``actor.pt``, ``best.pt``), for mtorch-eval."""
    payload = actor_payload(actor, architecture, cfg, env_cfg)
    atomic_write(path, lambda tmp: torch.save(payload, tmp))


def save_checkpoint(ckpt_dir: Path, cfg: TrainConfig, envs, learner, counters: dict) -> None:
    """Everything a resumed run needs to continue exactly. A learner with a replay buffer
    writes it into a new folder ``buffer-<frames>`` first; ``last.pt``, written atomically
    after it, names that folder and the sizes of its files; only then are older buffer folders
    deleted. Whenever the run dies, ``last.pt`` names a complete buffer."""
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    buffer = None
    if hasattr(learner, "dump"):
        buffer = f"buffer-{learner.frames}"
        shutil.rmtree(ckpt_dir / buffer, ignore_errors=True)
        learner.dump(ckpt_dir / buffer)
        crash_point("checkpoint.buffer")  # the new buffer is written, last.pt does not name it
    payload = {
        **actor_payload(learner.actor, learner.architecture, cfg, envs[0].cfg),
        "algorithm": learner.state_dict(),
        "env": _snapshot_to_plain(envs[0].snapshot()),
        "extra_envs": [_snapshot_to_plain(env.snapshot()) for env in envs[1:]],
        "counters": dict(counters),
        "rng": torch.get_rng_state(),
        "buffer": buffer,
        "buffer_files": _file_sizes(ckpt_dir / buffer) if buffer else {},
    }
    atomic_write(ckpt_dir / "last.pt", lambda tmp: torch.save(payload, tmp))
    for old in ckpt_dir.glob("buffer*"):
        if old.name != buffer:
            shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(path: Path, cfg: TrainConfig) -> dict:
    """``last.pt`` of a run to resume, checked: loadable without running code, written with the
    same resolved config (but for ``RESUMABLE_CHANGES``, and every ``algo.es_*`` setting while
    the ES phase has not begun: a finished run may gain one), and its buffer complete."""
    saved = _load(path, cfg.device)
    differ = _config_changes(saved.get("config", {}), plain_config(cfg))
    if not (path.parent / ES_STATE).is_file():
        differ = {k: v for k, v in differ.items() if not k.startswith("algo.es_")}
    if differ:
        detail = ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in differ.items())
        raise ValueError(
            f"cannot resume {path}: it was written with another config ({detail}); "
            "use another run dir, or resume with the same config"
        )
    if saved.get("buffer"):
        folder = path.parent / saved["buffer"]
        found = _file_sizes(folder) if folder.is_dir() else {}
        if found != saved["buffer_files"]:
            broken = sorted(set(found.items()) ^ set(saved["buffer_files"].items()))
            raise ValueError(
                f"replay buffer {folder} of checkpoint {path} is incomplete or damaged "
                f"(file sizes differ: {broken[:3]})"
            )
    return saved


def _load(path: Path, device: str) -> dict:
    """A checkpoint of tensors and plain data; anything that would run code is refused."""
    try:
        return torch.load(path, map_location=device, weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as error:
        # truncated, empty, or holding objects that a weights-only load refuses
        raise ValueError(f"cannot read checkpoint {path}: {error}") from None


def _config_changes(saved: dict, current: dict, prefix: str = "") -> dict:
    """``{dotted key: (saved, current)}`` for every leaf that differs, but RESUMABLE_CHANGES.
    A key the saved config lacks is a field added since (and its default keeps the behaviour)."""
    changes = {}
    for key in sorted(saved):
        name = prefix + str(key)
        a, b = saved.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            changes.update(_config_changes(a, b, name + "."))
        elif a != b and name not in RESUMABLE_CHANGES:
            changes[name] = (a, b)
    return changes


def _file_sizes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_size for p in folder.rglob("*") if p.is_file()}


def _snapshot_to_plain(snapshot: dict) -> dict:
    """The env's snapshot as tensors and dicts only."""
    return {"state": snapshot["state"].to_dict(), "rng": snapshot["rng"]}


def _snapshot_from_plain(plain: dict, env: TransportEnv) -> dict:
    state = TensorDict(plain["state"], batch_size=[env.num_envs], device=env.device)
    return {"state": state, "rng": plain["rng"]}


def _truncate_logs(output_dir: Path, counters: dict) -> None:
    """Drop the metric rows logged after the checkpoint (torchrl's CSV logger appends), so a
    resumed run's logs hold each frame once. ES rows (``es/``) are indexed by iteration."""
    limits = {"es": counters.get("es_iterations", 0)}
    default = counters.get("last_checkpoint", 0) + counters.get("es_frames", 0)
    for path in (output_dir / "train" / "scalars").rglob("*.csv"):
        limit = limits.get(path.parent.name, default)
        rows = list(csv.reader(path.read_text().splitlines()))
        kept = [row for row in rows if row and float(row[0]) <= limit]
        if len(kept) != len(rows):
            atomic_write_text(path, "".join(",".join(row) + "\n" for row in kept))


def write_config(path: Path, cfg: TrainConfig) -> None:
    """The run's resolved config, next to its checkpoints."""
    atomic_write_text(path, yaml.safe_dump(plain_config(cfg), sort_keys=False))


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float:
    """Train; return the held-out cost with failures counted, which a sweeper minimises."""
    from mtorch.search import objective  # the cost's formula: mtorch/search.py

    output_dir = Path(HydraConfig.get().runtime.output_dir)
    with removed_if_left_empty(output_dir):
        with usage_errors("mtorch-train"):
            typed = to_typed(cfg, TrainConfig)
        print(f"mtorch-train: writing to {output_dir}")
        metrics = train(typed, output_dir)
    cost = objective(metrics)
    print(" ".join(f"{k}={v:.4g}" for k, v in {**metrics, "eval/cost": cost}.items()))
    return cost


if __name__ == "__main__":
    main()
