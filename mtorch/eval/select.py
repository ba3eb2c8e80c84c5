"""Choose a training run's actor on held-out trials of the study's grids.

    python -m mtorch.eval.select outputs/train/mappo/ours_mix/seed0 [RUN ...] [OVERRIDE ...]

mtorch-train chooses ``best.pt`` on held-out trials of its training cells alone. A run trained
with ``keep_evaluated=true`` keeps the actor of every evaluation (``checkpoints/actor-<frames>.pt``);
this scores each of them, beside Nearest-one, on held-out trials of every cell of the grids
(trial seed 1000003 unless ``seed=`` says otherwise; never 0, the test trials) and chooses by
the study's claim 3: most cells in which the actor solves every trial and is no slower than
Nearest-one (grids A and B: 13 cells, B's P = 0.5 being A's (6, 10) counted in each), then fewest
trials lost, then the lowest mean TT difference. Per run it writes ``checkpoints/selected.pt`` (a
copy of the chosen actor) and ``selection/``: the evaluation's tables and resolved config, and
``selection.csv|md``, one row per kept actor, best first. A run chosen before from the same
kept actors with the same config keeps its choice (the trials are seeded).

``scales=[3,5,10,20,30]`` then chooses, the same way on the same trials, the Beta concentration
factor the chosen actor samples with (``action=sample``): ``selected.pt`` keeps it as its own,
which mtorch-eval acts with when no ``concentration_scale`` is given (its rows say ``sample
x<factor>``), and ``selection/scales.csv|md`` holds the scores, one row per factor. Then

    mtorch-eval methods=[<method>] checkpoint_dir=outputs/train/mappo run_checkpoint=selected

scores the chosen actors on the test trials (with ``action=sample`` and no
``concentration_scale``: each at its chosen factor). Every other OVERRIDE (``key=value``) is one of
mtorch-eval's: trials, seed, action, concentration_scale, env.*, grids.*, jobs, threads.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mtorch.config import EvalConfig, compose_config, error_line, to_typed, without_keys
from mtorch.eval.__main__ import reject_grid_overrides
from mtorch.eval.evaluate import evaluate
from mtorch.eval.stats import REFERENCE
from mtorch.eval.tables import write_results
from mtorch.io import atomic_write, atomic_write_text
from mtorch.modules import read_checkpoint

HELD_OUT_SEED = 1_000_003
"""The trial seed of mtorch-train's held-out evaluations, and of the selection by default."""
SET_HERE = ("methods", "checkpoint_dir", "train_seeds", "run_checkpoint")
"""mtorch-eval keys the selection sets itself, from the run."""
KEY = ["grid", "N", "M", "P"]


def claim_cells(results: pd.DataFrame, method: str, reference: str = REFERENCE) -> pd.DataFrame:
    """Per training seed of ``method`` in mtorch-eval's ``results``: the rows of grids A and B
    (``of``), those in which it solves every trial with TT at most ``reference``'s (``cells``),
    the trials it loses there and its mean TT difference to ``reference`` in %; sorted best
    first (most cells, then fewest lost, then lowest mean difference). Given the report's
    means over seeds (``aggregate.csv``: no ``seed``, a ``seeds`` column), one row, seed None."""
    rows = results[results["grid"].isin(["A", "B"])]
    if "seed" not in rows:
        rows = rows.assign(seed=None)
    theirs = rows[rows["method"] == reference].set_index(KEY)["TT"]
    if theirs.empty:
        raise ValueError(f"no {reference} rows in grids A and B to compare {method} with")
    table = []
    for seed, mine in rows[rows["method"] == method].groupby("seed", dropna=False):
        mine = mine.set_index(KEY)
        dtt = 100 * (mine["TT"] / theirs.reindex(mine.index) - 1)
        solved = np.isclose(mine["SR"], 1.0) & (dtt <= 0)  # no TT (nothing solved): not a cell
        per_seed = mine["seeds"].clip(lower=1) if "seeds" in mine else 1
        lost = ((1 - mine["SR"]) * mine["trials"] * per_seed).round().sum()
        table.append(
            {
                "seed": None if pd.isna(seed) else int(seed),
                "cells": int(solved.sum()),
                "of": len(mine),
                "lost": int(lost),
                "mean dTT (%)": float(dtt.mean()),
            }
        )
    return best_first(pd.DataFrame(table, columns=["seed", "cells", "of", "lost", "mean dTT (%)"]))


def best_first(table: pd.DataFrame) -> pd.DataFrame:
    """Rows of :func:`claim_cells`' columns, most cells first, then fewest lost, then lowest
    mean TT difference."""
    order = table.assign(minus=-table["cells"]).sort_values(["minus", "lost", "mean dTT (%)"])
    return table.loc[order.index].reset_index(drop=True)


def kept_actors(run: Path) -> dict[int, Path]:
    """A run's ``checkpoints/actor-<frames>.pt`` by frames (ascending)."""
    found = {}
    for path in (run / "checkpoints").glob("actor-*.pt"):
        match = re.fullmatch(r"actor-(\d+)\.pt", path.name)
        if match:
            found[int(match.group(1))] = path
    if not found:
        raise FileNotFoundError(
            f"{run}: no checkpoints/actor-<frames>.pt to choose from; train the run with "
            "keep_evaluated=true (mtorch-train), which keeps the actor of every evaluation"
        )
    return dict(sorted(found.items()))


def run_method(run: Path) -> str:
    """The method a run trained (its ``config.yaml``'s ``method.name``)."""
    config = run / "config.yaml"
    if not config.is_file():
        raise FileNotFoundError(f"{run}: no config.yaml; give mtorch-train run dirs")
    return str(OmegaConf.load(config).method.name)


def eval_config(overrides: list[str], method: str, checkpoint_dir: Path, frames: list[int]):
    """mtorch-eval's config for ``overrides`` (held-out trial seed by default), ``method`` and
    ``reference``, the kept actors of ``checkpoint_dir`` as "training seeds" ``frames``."""
    for override in OverridesParser.create().parse_overrides(overrides):
        key = override.get_key_element().lstrip("+~")
        if key in SET_HERE:
            raise ValueError(f"{override.input_line}: the selection sets {key} from the run")
    reject_grid_overrides(overrides)
    mine = [
        f"methods=[{method},{REFERENCE}]",
        f"checkpoint_dir={checkpoint_dir}",
        f"train_seeds=[{','.join(map(str, frames))}]",
    ]
    cfg = to_typed(compose_config("eval", [f"seed={HELD_OUT_SEED}", *overrides, *mine]), EvalConfig)
    if cfg.seed == EvalConfig.seed:
        raise ValueError(
            f"seed={cfg.seed} draws the test trials; choose on held-out ones (default "
            f"seed={HELD_OUT_SEED})"
        )
    return cfg


def select(run: Path, overrides: list[str]) -> pd.DataFrame:
    """Score ``run``'s kept actors on the grids' held-out trials, write ``selection/`` and
    ``checkpoints/selected.pt``; the scores (:func:`claim_cells`, ``frames`` for ``seed``)."""
    method, actors = run_method(run), kept_actors(run)
    # the config as written names the kept actors' folder, not the temporary one evaluated from
    cfg = eval_config(overrides, method, run / "checkpoints", list(actors))
    config = OmegaConf.to_yaml(OmegaConf.structured(cfg))
    previous = _previous_choice(run, config, actors)
    if previous is not None:  # copied again: a factor chosen since (scales) is not kept
        chosen = actors[int(previous["frames"].iloc[0])]
        atomic_write(run / "checkpoints" / "selected.pt", lambda tmp: shutil.copyfile(chosen, tmp))
        return previous
    with tempfile.TemporaryDirectory() as tmp:  # the kept actors in mtorch-eval's layout
        (Path(tmp) / method).mkdir()
        for frames, path in actors.items():
            (Path(tmp) / method / f"seed{frames}.pt").symlink_to(path.resolve())
        results = evaluate(dataclasses.replace(cfg, checkpoint_dir=tmp), run / "selection")
    atomic_write_text(run / "selection" / "config.yaml", config)
    table = claim_cells(results, method).rename(columns={"seed": "frames"})
    chosen = actors[int(table["frames"].iloc[0])]
    atomic_write(run / "checkpoints" / "selected.pt", lambda tmp: shutil.copyfile(chosen, tmp))
    caption = (
        f"{run}: {method}'s kept actors on held-out trials (seed {cfg.seed}, {cfg.trials} per "
        f"cell, {cfg.action_label}) against {REFERENCE}; selected.pt = {chosen.name}"
    )
    write_table(run / "selection" / "selection", table, caption)
    return table


def choose_scale(run: Path, overrides: list[str], scales: list[float]) -> pd.DataFrame:
    """Score the actor chosen for ``run`` sampling at each Beta concentration factor of
    ``scales``, on the selection's held-out trials and with its stream of samples (a factor in
    the selection repeats its row), keep the best (:func:`claim_cells`' order) as the actor's
    own factor in ``selected.pt``, write ``selection/scales.csv|md`` and the evaluation's tables
    into ``selection/scales/``; the scores (``concentration_scale`` for ``seed``)."""
    method, selected = run_method(run), run / "checkpoints" / "selected.pt"
    frames = int(pd.read_csv(run / "selection" / "selection.csv")["frames"].iloc[0])
    unscaled = without_keys(overrides, "concentration_scale")
    scores, tables = [], []
    with tempfile.TemporaryDirectory() as tmp:  # the chosen actor in mtorch-eval's layout
        (Path(tmp) / method).mkdir()
        (Path(tmp) / method / f"seed{frames}.pt").symlink_to(selected.resolve())
        for scale in scales:
            cfg = eval_config([*unscaled, f"concentration_scale={scale:g}"], method, tmp, [frames])
            results = evaluate(cfg)
            scores.append(claim_cells(results, method).assign(seed=float(scale)))
            tables.append(results if not tables else results[results["method"] == method])
    table = best_first(pd.concat(scores, ignore_index=True))
    table = table.rename(columns={"seed": "concentration_scale"})
    write_results(pd.concat(tables, ignore_index=True), run / "selection" / "scales")
    chosen = float(table["concentration_scale"].iloc[0])
    saved = read_checkpoint(selected)
    saved["architecture"] = {**saved.get("architecture", {}), "concentration_scale": chosen}
    atomic_write(selected, lambda tmp: torch.save(saved, tmp))
    caption = (
        f"{run}: the chosen actor ({frames} frames) sampling at each concentration factor on "
        f"held-out trials (seed {cfg.seed}, {cfg.trials} per cell) against {REFERENCE}; "
        f"selected.pt samples at x{chosen:g}"
    )
    write_table(run / "selection" / "scales", table, caption)
    return table


def keep_best_runs(root: Path, method: str, seeds: list[int], keep: int) -> pd.DataFrame:
    """Of ``method``'s chosen runs ``root/<method>/seed<k>``, the ``keep`` whose chosen actors
    score best on the held-out trials (each run's first row of ``selection/scales.csv``, or of
    ``selection.csv`` where no factor was chosen; :func:`claim_cells`' order) get
    ``checkpoints/kept.pt``, a copy of ``selected.pt``; the others lose theirs. Returns the
    scores, one row per seed, best first, with ``kept``."""
    rows = []
    for seed in seeds:
        folder = root / method / f"seed{seed}" / "selection"
        scores = folder / "scales.csv"
        first = pd.read_csv(scores if scores.is_file() else folder / "selection.csv").iloc[0]
        rows.append(
            {"seed": seed, **{k: first[k] for k in ("cells", "of", "lost", "mean dTT (%)")}}
        )
    table = best_first(pd.DataFrame(rows).astype({"cells": int, "of": int, "lost": int}))
    table = table.assign(kept=table.index < keep)
    for seed, kept in zip(table["seed"], table["kept"]):
        checkpoints = root / method / f"seed{seed}" / "checkpoints"
        if kept:
            chosen = checkpoints / "selected.pt"
            atomic_write(checkpoints / "kept.pt", lambda tmp, c=chosen: shutil.copyfile(c, tmp))
        else:
            (checkpoints / "kept.pt").unlink(missing_ok=True)
    return table


def write_table(stem: Path, table: pd.DataFrame, caption: str) -> None:
    """``table`` (:func:`claim_cells`' columns) as ``<stem>.csv`` and, under ``caption``, as
    ``<stem>.md``, which is also printed."""
    atomic_write(stem.with_suffix(".csv"), lambda tmp: table.to_csv(tmp, index=False))
    shown = table.assign(**{"mean dTT (%)": table["mean dTT (%)"].map("{:+.1f}".format)})
    text = f"{caption}\n\n{shown.to_markdown(index=False, disable_numparse=True)}\n"
    atomic_write_text(stem.with_suffix(".md"), text)
    print(text, end="", flush=True)


def parse_scales(overrides: list[str]) -> tuple[list[float], list[str]]:
    """The factors of a ``scales=[...]`` override (empty without one) and the other overrides;
    a ValueError naming a bad list before any work."""
    scales, rest = [], []
    for override in OverridesParser.create().parse_overrides(overrides):
        if override.get_key_element() != "scales":
            rest.append(override.input_line)
            continue
        value = override.value()
        values = value if isinstance(value, list) else [value]
        try:
            scales = [float(v) for v in values]
        except (TypeError, ValueError):
            scales = []
        if not scales or not all(np.isfinite(v) and v > 0 for v in scales):
            raise ValueError(f"{override.input_line}: give a list of factors > 0, e.g. [3,10,30]")
    return scales, rest


def _previous_choice(run: Path, config: str, actors: dict[int, Path]) -> pd.DataFrame | None:
    """The table of an earlier selection of the same kept actors with the same config (the
    evaluation is seeded, so it would choose the same again), or None."""
    folder = run / "selection"
    paths = [folder / "config.yaml", folder / "selection.csv", run / "checkpoints" / "selected.pt"]
    if not all(path.is_file() for path in paths) or paths[0].read_text() != config:
        return None
    table = pd.read_csv(paths[1])
    if sorted(table["frames"]) != list(actors):
        return None
    print(
        f"{run}: chosen before from these actors with this config, selected.pt kept "
        f"(remove {folder} to choose again)",
        flush=True,
    )
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mtorch.eval.select",
        description=__doc__.replace("``", "'"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("args", nargs="+", metavar="RUN|OVERRIDE", help="run dirs, then overrides")
    args = sys.argv[1:] if argv is None else argv
    parsed = parser.parse_args(args).args
    overrides = [a for a in parsed if "=" in a or a[0] in "+~"]
    runs = [Path(a) for a in parsed if a not in overrides]
    if not runs:
        parser.error("give at least one mtorch-train run dir")
    try:
        scales, overrides = parse_scales(overrides)
        for run in runs:
            if not run.is_dir():
                raise FileNotFoundError(f"{run}: no such run dir")
            kept_actors(run), run_method(run)  # every run checked before any work
        cfg = eval_config(overrides, run_method(runs[0]), Path("."), [0])
        if scales and cfg.action != "sample":
            raise ValueError(
                f"scales={scales} chooses how sampled actions sample: add action=sample"
            )
    except (FileNotFoundError, ValueError, HydraException, OmegaConfBaseException) as error:
        parser.error(error_line(error))
    for run in runs:
        select(run, overrides)
        if scales:
            choose_scale(run, overrides, scales)


if __name__ == "__main__":
    main()
