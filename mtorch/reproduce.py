"""``mtorch-reproduce``: the whole study in one command — train sweep, evaluation, report.

    mtorch-reproduce                 # preset=quick: the pipeline end to end in minutes
    mtorch-reproduce preset=paper    # the study's budget
    mtorch-reproduce jobs=4 'train_overrides=[algo.num_envs=512]'

Every training run is its own ``mtorch-train`` process with its own run dir and log, ``jobs`` at a
time. A run whose final actor exists is skipped, so re-running continues an interrupted
reproduction; a run that fails does not stop the others and is listed at the end with its log.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from mtorch.config import CONF_DIR, check_seeds, to_typed, usage_errors, without_keys
from mtorch.io import atomic_write, atomic_write_text, removed_if_left_empty

LEARNED = ["ours", "local", "nocom", "nodynamics"]
RECIPES = {
    "ours_es": ("es", None),
    "ours_mappo_es": ("mappo", "algo.es_iterations="),
    "ours_mix": ("mappo", "algo.extra_cells="),
    "ours_mixp": ("mappo", "algo.extra_cells="),
    "ours_clock": ("mappo", "algo.stuck_clock="),
    "local_mix": ("mappo", "algo.extra_cells="),
    "nocom_mix": ("mappo", "algo.extra_cells="),
    "nodynamics_mix": ("mappo", "algo.extra_cells="),
}
"""Learned methods named for a recipe, not the algorithm: the ``algo`` each trains with and the
train override it needs."""
ALL_METHODS = [
    *LEARNED,
    *RECIPES,
    "nearest",
    "one",
    "nearest_one",
    "handset",
    "eager_handset",
    "oracle",
]


@dataclass
class ReproduceConfig:
    """What to train and evaluate; presets in conf/preset/ set the budget."""

    methods: list[str] = field(default_factory=lambda: list(LEARNED))
    """Learned methods to train."""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Training seeds of each learned method."""
    algo: str = "mappo"
    """The conf/algo/ choice every training run uses (mappo: the published RL recipe; es: the
    imitation + ES recipe of ours_es)."""
    train_overrides: list[str] = field(default_factory=list)
    """Further overrides of every training run (the preset's budget, e.g. algo.total_frames)."""
    eval_methods: list[str] = field(default_factory=lambda: list(ALL_METHODS))
    """Methods evaluated over both grids (learned ones from this reproduction's checkpoints)."""
    eval_overrides: list[str] = field(default_factory=list)
    """Further overrides of the evaluation (e.g. trials=20)."""
    jobs: int = 2
    """Training runs at a time; each uses one thread, so at most the number of cores."""
    select: bool = False
    """Choose each run's actor on held-out trials of every cell of the grids instead of the
    training cells (``python -m mtorch.eval.select``, with ``eval_overrides`` but their ``seed``
    and ``per_trial``): the runs keep every evaluated actor (``keep_evaluated=true``), and the
    chosen ``selected.pt`` is evaluated and published in place of ``best.pt``."""
    select_scales: list[float] = field(default_factory=list)
    """With ``select``: Beta concentration factors each chosen actor is then scored at, on the
    same held-out trials (the selection's ``scales=``); the best is kept with the actor, and the
    evaluation, which then takes no ``concentration_scale`` from ``eval_overrides``, samples
    each run's actor at its own factor (rows ``sample x<factor>``)."""
    keep_seeds: int = 0
    """With ``select``: of each method's ``seeds``, keep the ``keep_seeds`` whose chosen actors
    score best on the held-out trials (most cells of claim 3, then fewest trials lost, then the
    lowest mean TT difference to Nearest-one; ``seeds.csv|md``), and evaluate and publish only
    those, so that every method is a population of ``len(seeds)`` runs chosen the same way [ours].
    The training curves and returns stay every run's. 0 keeps every seed."""
    publish: str | None = None
    """A folder to copy the results into once the report is written (one under
    ``outputs/reference`` for the published ones): the report, each run's selected actor as
    ``checkpoints/<method>/seed<k>.pt``, the resolved configs and timing.json. Publishing into
    the headline folder (``mtorch.eval.report.HEADLINE``) also rewrites docs/results.md and the
    README's table."""

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in [*LEARNED, *RECIPES]]
        if unknown:
            raise ValueError(
                f"methods={unknown}: only learned methods train ({[*LEARNED, *RECIPES]})"
            )
        unknown = [m for m in self.eval_methods if m not in ALL_METHODS]
        if unknown:
            raise ValueError(f"eval_methods={unknown} unknown; known: {ALL_METHODS}")
        if self.jobs < 1:
            raise ValueError(f"jobs={self.jobs!r} must be >= 1")
        if not self.seeds:
            raise ValueError("seeds=[] is empty: give at least one training seed")
        if self.select_scales and not self.select:
            raise ValueError(f"select_scales={self.select_scales} needs select=true")
        if not all(math.isfinite(k) and k > 0 for k in self.select_scales):
            raise ValueError(f"select_scales={self.select_scales}: every factor must be > 0")
        if self.keep_seeds and not self.select:
            raise ValueError(f"keep_seeds={self.keep_seeds} needs select=true")
        if not 0 <= self.keep_seeds <= len(self.seeds):
            raise ValueError(
                f"keep_seeds={self.keep_seeds} must be in [0, {len(self.seeds)}] (the seeds given)"
            )
        check_seeds(seeds=self.seeds)


def reproduce(cfg: ReproduceConfig, output_dir: str | Path) -> dict:
    """Train every method x seed, evaluate every method on both grids, write the report.

    Returns the wall time of each stage (s) and the failed runs with their logs. Training time
    adds up over the invocations that share ``output_dir`` (a re-run trains only what is left);
    evaluation and report are redone each time and timed anew.
    """
    output_dir = Path(output_dir)
    timing: dict[str, float] = {}
    previous = output_dir / "timing.json"
    trained_before = (
        json.loads(previous.read_text())["timing"]["train_s"] if previous.is_file() else 0.0
    )

    start = time.perf_counter()
    check(cfg, output_dir)
    runs = [(m, s) for m in cfg.methods for s in cfg.seeds]
    _say(
        f"[1/3] training {len(runs)} runs (algo={cfg.algo}), {cfg.jobs} at a time, logs in "
        f"{output_dir / 'train'}/<method>/seed<k>/stdout.log"
    )
    outcomes: dict[tuple[str, int], tuple[bool, Path]] = {}
    with ThreadPoolExecutor(max_workers=cfg.jobs) as pool:
        futures = {pool.submit(_train, cfg, output_dir / "train", *run): run for run in runs}
        for future in as_completed(futures):
            (method, seed), outcome = futures[future], future.result()
            outcomes[(method, seed)] = outcome
            elapsed = time.perf_counter() - start
            left = elapsed / len(outcomes) * (len(runs) - len(outcomes))
            _say(
                f"      {len(outcomes)}/{len(runs)} runs done ({method} seed {seed}: "
                f"{'ok' if outcome[0] else 'FAILED'}), elapsed {_minutes(elapsed)}, "
                f"about {_minutes(left)} left"
            )
    failed = [log for ok, log in outcomes.values() if not ok]
    incomplete = {method for (method, _), (ok, _) in outcomes.items() if not ok}
    timing["train_s"] = trained_before + time.perf_counter() - start
    if cfg.select:
        start = time.perf_counter()
        done = [run for run in runs if outcomes[run][0]]
        _say(f"      choosing the actors of {len(done)} runs on the grids' held-out trials")
        for method, seed in done:
            run_dir = output_dir / "train" / method / f"seed{seed}"
            scales = [f"scales=[{','.join(f'{k:g}' for k in cfg.select_scales)}]"]
            ok, log = _run(
                [
                    "mtorch.eval.select",
                    str(run_dir),
                    *_select_overrides(cfg.eval_overrides),
                    *(scales if cfg.select_scales else []),
                ],
                run_dir / "select.log",
            )
            if not ok:
                failed.append(log)
                incomplete.add(method)
        if cfg.keep_seeds:
            _keep_seeds(cfg, output_dir, incomplete)
        timing["select_s"] = time.perf_counter() - start
    _say(f"[2/3] evaluating on the grids, into {output_dir / 'eval'}")

    start = time.perf_counter()
    # learned methods are evaluated when every seed trained; the others are listed as failed
    trained = [
        m
        for m in cfg.eval_methods
        if m not in [*LEARNED, *RECIPES] or (m in cfg.methods and m not in incomplete)
    ]
    eval_ok, eval_log = _run(
        [
            "mtorch.eval",
            f"methods=[{','.join(trained)}]",
            f"train_seeds=[{','.join(map(str, cfg.seeds))}]",
            f"checkpoint_dir={output_dir / 'train'}",
            f"hydra.run.dir={output_dir / 'eval'}",
            *([f"run_checkpoint={_run_checkpoint(cfg)}"] if cfg.select else []),
            *_eval_overrides(cfg),
        ],
        output_dir / "eval" / "stdout.log",
    )
    timing["eval_s"] = time.perf_counter() - start
    if not eval_ok:
        failed.append(eval_log)

    start = time.perf_counter()
    if eval_ok:
        _say(f"[3/3] writing the report ({_minutes(timing['eval_s'])} of evaluation)")
        _report(cfg, output_dir)
        _say(f"report: {output_dir / 'report'}")
    timing["report_s"] = time.perf_counter() - start

    summary = {"timing": timing, "failed": [str(p) for p in failed]}
    atomic_write_text(output_dir / "timing.json", json.dumps(summary, indent=2) + "\n")
    if cfg.publish and eval_ok and not failed:
        publish(output_dir, Path(cfg.publish), runs, _run_checkpoint(cfg))
    return summary


def _say(line: str) -> None:
    print(line, flush=True)


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"


def _run_checkpoint(cfg: ReproduceConfig) -> str:
    """The actor of each run that is evaluated and published."""
    return "kept" if cfg.keep_seeds else "selected" if cfg.select else "best"


def _keep_seeds(cfg: ReproduceConfig, output_dir: Path, incomplete: set[str]) -> None:
    """``keep_seeds`` of every method whose runs all trained and were chosen; the scores of
    every seed in ``seeds.csv|md``."""
    import pandas as pd

    from mtorch.eval.select import keep_best_runs, write_table

    root = output_dir / "train"
    tables = [
        keep_best_runs(root, method, cfg.seeds, cfg.keep_seeds).assign(method=method)
        for method in cfg.methods
        if method not in incomplete
    ]
    if not tables:
        return
    table = pd.concat(tables, ignore_index=True).set_index("method").reset_index()
    caption = (
        f"Each method's runs on the held-out trials (their chosen actors); the {cfg.keep_seeds} "
        f"best of {len(cfg.seeds)} are kept, evaluated and published."
    )
    write_table(output_dir / "seeds", table, caption)


def _eval_overrides(cfg: ReproduceConfig) -> list[str]:
    """``eval_overrides``, less ``concentration_scale`` where each run chose its own."""
    if not cfg.select_scales:
        return list(cfg.eval_overrides)
    return without_keys(cfg.eval_overrides, "concentration_scale")


def _select_overrides(eval_overrides: list[str]) -> list[str]:
    """The evaluation's overrides that the selection shares: not its trials' seed (the test
    trials) nor ``per_trial``."""
    return without_keys(eval_overrides, "seed", "per_trial")


def publish(
    output_dir: Path, dest: Path, runs: list[tuple[str, int]], run_checkpoint: str = "best"
) -> None:
    """Copy a finished reproduction in ``output_dir`` into ``dest`` (see ``publish``): each
    run's ``checkpoints/<run_checkpoint>.pt`` as its published actor (where it has one: with
    ``kept``, the kept runs), and with ``selected`` or ``kept`` the selection's tables as
    ``selection/<method>/seed<k>.csv`` (the actors), ``seed<k>_scales.csv`` (the sampling
    factors, where they were chosen too) and ``seeds.csv|md`` (the runs, where seeds were kept)."""
    copies = {
        output_dir / "timing.json": dest / "timing.json",
        output_dir / "seeds.csv": dest / "selection" / "seeds.csv",  # with keep_seeds
        output_dir / "seeds.md": dest / "selection" / "seeds.md",
        output_dir / "eval" / "trials.csv": dest / "trials.csv",
    }
    for path in (output_dir / "report").rglob("*"):
        if path.is_file():
            copies[path] = dest / path.relative_to(output_dir / "report")
    copies[output_dir / "eval" / "config.yaml"] = dest / "configs" / "eval.yaml"
    copies[output_dir / "config.yaml"] = dest / "configs" / "reproduce.yaml"
    for method, seed in runs:
        run = output_dir / "train" / method / f"seed{seed}"
        actor = run / "checkpoints" / f"{run_checkpoint}.pt"
        copies[actor] = dest / "checkpoints" / method / f"seed{seed}.pt"
        copies[run / "selection" / "selection.csv"] = (
            dest / "selection" / method / f"seed{seed}.csv"
        )
        copies[run / "selection" / "scales.csv"] = (  # with select_scales: the factors' scores
            dest / "selection" / method / f"seed{seed}_scales.csv"
        )
        copies[run / "config.yaml"] = dest / "configs" / "train" / method / f"seed{seed}.yaml"
    for source, target in copies.items():
        if source.is_file():
            atomic_write(target, lambda tmp, source=source: shutil.copyfile(source, tmp))
    from mtorch.eval.report import is_headline, regenerate

    repo = Path(CONF_DIR).parent
    # the copied pages name the run's report/ folder: rewrite them to name this one, and in the
    # headline folder docs/results.md and the README's results block too
    regenerate(dest, repo, docs=is_headline(dest, repo))
    _say(f"published into {dest}")


def _trained(root: Path, method: str, seed: int) -> bool:
    return (root / method / f"seed{seed}" / "checkpoints" / "actor.pt").is_file()


def check(cfg: ReproduceConfig, output_dir: Path) -> None:
    """Before any work: refuse to train a recipe method (``RECIPES``) with another recipe than
    its name says, and compose the training config of every method still to train and the
    evaluation's with their overrides, so that a bad value fails here, not in each run's log."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from mtorch.config import EvalConfig, TrainConfig, compose_config, error_line

    runs = [(m, s) for m in cfg.methods for s in cfg.seeds]
    to_train = [run for run in runs if not _trained(output_dir / "train", *run)]
    _check_recipes(cfg, to_train)
    composed = [
        (
            "train_overrides",
            "train",
            TrainConfig,
            [f"method={m}", f"algo={cfg.algo}", *cfg.train_overrides],
        )
        for m in sorted({m for m, _ in to_train})
    ]
    composed.append(("eval_overrides", "eval", EvalConfig, cfg.eval_overrides))
    for field_name, config, schema, overrides in composed:
        try:
            to_typed(compose_config(config, overrides), schema)
        except (HydraException, OmegaConfBaseException, ValueError) as error:
            raise ValueError(
                f"{field_name}={getattr(cfg, field_name)}: {error_line(error)}"
            ) from None


def _check_recipes(cfg: ReproduceConfig, to_train: list[tuple[str, int]]) -> None:
    """Refuse to train a recipe method (``RECIPES``) with another recipe than its name says."""
    for method in sorted({m for m, _ in to_train} & set(RECIPES)):
        algo, override = RECIPES[method]
        given = override is None or any(o.startswith(override) for o in cfg.train_overrides)
        if cfg.algo != algo or not given:
            need = f"algo={algo}" + (f" and a {override}... train override" if override else "")
            raise ValueError(
                f"methods=[{method}] is a recipe of its own and trains with {need}, not "
                f"algo={cfg.algo} with train_overrides={cfg.train_overrides} "
                "(preset=reference_es reproduces ours_es)"
            )


def _train(cfg: ReproduceConfig, root: Path, method: str, seed: int) -> tuple[bool, Path]:
    run_dir = root / method / f"seed{seed}"
    log = run_dir / "stdout.log"
    if _trained(root, method, seed):
        return True, log
    return _run(
        [
            "mtorch.train",
            f"method={method}",
            f"seed={seed}",
            f"algo={cfg.algo}",
            "threads=1",
            "progress=false",
            "resume=true",
            *(["keep_evaluated=true"] if cfg.select else []),
            f"hydra.run.dir={run_dir}",
            *cfg.train_overrides,
        ],
        log,
    )


def _run(module_and_args: list[str], log: Path) -> tuple[bool, Path]:
    """Run ``python -m <module> <args>`` with its output in ``log``; True if it succeeded."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as out:
        result = subprocess.run(
            [sys.executable, "-m", *module_and_args],
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "HYDRA_FULL_ERROR": "1"},
            check=False,
        )
    return result.returncode == 0, log


def _report(cfg: ReproduceConfig, output_dir: Path) -> None:
    import pandas as pd

    from mtorch.eval.report import example_episode, write_report
    from mtorch.eval.training import read_curves

    results = pd.read_csv(output_dir / "eval" / "results.csv").astype({"seed": "Int64"})
    try:
        curves = read_curves(output_dir / "train")
    except FileNotFoundError:  # no run logged a curve (every one failed): a report without them
        curves = None
    trials_csv = output_dir / "eval" / "trials.csv"  # per_trial=true: the paired statistics
    trials = pd.read_csv(trials_csv).astype({"seed": "Int64"}) if trials_csv.is_file() else None
    write_report(
        results,
        output_dir / "report",
        curves=curves,
        episode=example_episode(
            output_dir / "train", cfg.methods[:1], cfg.seeds[0], output_dir / "eval" / "config.yaml"
        ),
        trials=trials,
    )


def _register() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="reproduce_schema", node=ReproduceConfig)


_register()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="reproduce")
def main(cfg: DictConfig) -> None:
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    with removed_if_left_empty(output_dir), usage_errors("mtorch-reproduce"):
        typed = to_typed(cfg, ReproduceConfig)
        check(typed, output_dir)  # reproduce() checks again, for callers from Python
    atomic_write_text(output_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    summary = reproduce(typed, output_dir)
    print(json.dumps(summary["timing"], indent=2))
    for log in summary["failed"]:
        print(f"FAILED: see {log}")
    if summary["failed"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
