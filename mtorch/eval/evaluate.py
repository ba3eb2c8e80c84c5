"""Evaluation protocol of SPEC §4: trials of a method in a cell, and the grids of cells.

A cell's trials run as one batched environment (``num_envs = trials``) seeded with the same seed for
every method, so every method faces the same initial states.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd
import torch
from tensordict.nn import TensorDictModuleBase
from tqdm import tqdm

from mtorch.config import EvalConfig, MethodConfig
from mtorch.envs import TransportConfig, TransportEnv, advance
from mtorch.modules import checkpoint_path, make_policy
from mtorch.modules.actor import require_checkpoint

COLUMNS = ["grid", "N", "M", "P", "method", "seed", "trials", "SR", "TT", "t_a"]


@torch.no_grad()
def run_trials(env: TransportEnv, policy: TensorDictModuleBase) -> dict[str, torch.Tensor]:
    """Roll ``policy`` from a fresh reset until every trial is done or the horizon is reached.

    Returns per trial ([num_envs] each): ``success`` (bool), ``completion_time`` (s, NaN where
    not every object was delivered), ``parallel_time`` (s during which two or more objects
    moved at once, up to completion) and the episode's returns ``r1`` and ``r2`` (SPEC §2).
    """
    period = env.cfg.period
    td = env.reset()
    finished = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
    success = torch.zeros_like(finished)
    completion = torch.full((env.num_envs,), math.nan, device=env.device)
    parallel = torch.zeros(env.num_envs, device=env.device)
    returns = torch.zeros(2, env.num_envs, device=env.device)
    for step in range(env.cfg.horizon):
        td = env.step(policy(td))
        after = td.get("next")
        parallel += ((after.get(("info", "n_moving")).squeeze(-1) >= 2) & ~finished) * period
        rewards = torch.stack([after.get(("info", "r1")), after.get(("info", "r2"))])[..., 0]
        returns += rewards * ~finished
        delivered_now = after.get("terminated").squeeze(-1) & ~finished
        completion = torch.where(delivered_now, (step + 1) * period, completion)
        success |= delivered_now
        finished |= after.get("done").squeeze(-1)
        if finished.all():
            break
        td = advance(env, td)
    return {
        "success": success,
        "completion_time": completion,
        "parallel_time": parallel,
        "r1": returns[0],
        "r2": returns[1],
    }


def summarize(trials: dict[str, torch.Tensor]) -> dict[str, float]:
    """SR, and TT and t_a over the successful trials (NaN where none succeeded)."""
    success = trials["success"]
    if not success.any():
        return {"SR": success.float().mean().item(), "TT": math.nan, "t_a": math.nan}
    return {
        "SR": success.float().mean().item(),
        "TT": trials["completion_time"][success].mean().item(),
        "t_a": trials["parallel_time"][success].mean().item(),
    }


def evaluate_cell(
    env_cfg: TransportConfig,
    method: MethodConfig,
    trials: int,
    seed: int,
    policy: TensorDictModuleBase,
    device: str = "cpu",
) -> dict[str, float]:
    """SR, TT and t_a of ``policy`` (acting as ``method``) over ``trials`` trials of one cell."""
    return summarize(cell_trials(env_cfg, method, trials, seed, policy, device))


def cell_trials(
    env_cfg: TransportConfig,
    method: MethodConfig,
    trials: int,
    seed: int,
    policy: TensorDictModuleBase,
    device: str = "cpu",
) -> dict[str, torch.Tensor]:
    """``run_trials`` of ``policy`` (acting as ``method``) over ``trials`` trials of one cell."""
    env = TransportEnv(method.env_config(env_cfg), num_envs=trials, device=device, seed=seed)
    return run_trials(env, policy)


def evaluate(cfg: EvalConfig, output_dir: str | Path | None = None) -> pd.DataFrame:
    """Every method of ``cfg.methods`` in every cell of every grid; one row per cell x method x
    training seed (scripted methods have no seed), computed by ``cfg.jobs`` processes. Writes the
    tables into ``output_dir``."""
    jobs = [
        (grid, cell, name, seed)
        for grid, spec in cfg.grids.items()
        for cell in spec.cells()
        for name in cfg.methods
        for seed in (cfg.train_seeds if cfg.method_defs[name].policy == "learned" else [None])
    ]
    for name in cfg.methods:  # a missing checkpoint fails before any work
        if cfg.method_defs[name].policy == "learned":
            for seed in cfg.train_seeds:
                require_checkpoint(checkpoint_path(cfg.checkpoint_dir, name, seed))
    run = functools.partial(_evaluate_job, cfg)
    progress = functools.partial(tqdm, total=len(jobs), desc="eval", unit="cell", leave=False)
    if cfg.jobs > 1 and len(jobs) > 1:
        context = multiprocessing.get_context("spawn")  # fork is unsafe once torch has threads
        with ProcessPoolExecutor(
            cfg.jobs, mp_context=context, initializer=torch.set_num_threads, initargs=(cfg.threads,)
        ) as pool:
            rows = list(progress(pool.map(run, jobs)))
    else:
        torch.set_num_threads(cfg.threads)
        rows = [run(job) for job in progress(jobs)]
    per_trial = [row.pop("per_trial") for row in rows]
    results = pd.DataFrame(rows, columns=COLUMNS).astype({"seed": "Int64"})
    if output_dir is not None:
        from mtorch.eval.tables import write_results, write_trials

        write_results(results, Path(output_dir))
        if cfg.per_trial:
            write_trials(pd.concat(per_trial, ignore_index=True), Path(output_dir))
    return results


def _evaluate_job(cfg: EvalConfig, job: tuple) -> dict:
    """One row of the results: a method (and training seed) in one cell."""
    grid, (n, m, p), name, train_seed = job
    method = cfg.method_defs[name]
    env_cfg = dataclasses.replace(cfg.env, n_robots=n, n_objects=m, heavy_prob=p)
    generator = torch.Generator(device=cfg.device).manual_seed(cfg.seed)
    policy = make_policy(
        name,
        method,
        method.env_config(env_cfg),
        generator=generator,
        checkpoint_dir=cfg.checkpoint_dir,
        train_seed=train_seed,
        device=cfg.device,
    )
    trials = cell_trials(env_cfg, method, cfg.trials, cfg.seed, policy, cfg.device)
    key = {"grid": grid, "N": n, "M": m, "P": p, "method": name, "seed": train_seed}
    per_trial = None
    if cfg.per_trial:
        per_trial = pd.DataFrame({k: v.cpu().numpy() for k, v in trials.items()})
        per_trial.insert(0, "trial", range(cfg.trials))
        per_trial = per_trial.assign(**key)[[*key, *per_trial.columns]]
    return {**key, "trials": cfg.trials, **summarize(trials), "per_trial": per_trial}
