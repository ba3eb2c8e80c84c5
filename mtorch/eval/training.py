"""Training curves, training phases and final returns of a tree of training runs.

A run is a folder ``<root>/.../<method>/seed<k>/`` holding the torchrl CSV logger's
``train/scalars/<metric>.csv`` (frames, value) and its resolved ``config.yaml``. The logged
frames count the frames of the MADDPG (or other RL) phase and then of the ES phase; the warm
start's cloning frames come before them and are not counted, so :func:`read_phases` puts each
phase on one axis of environment frames that starts at 0 with the warm start.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd
import yaml

CURVES = ("train/R1", "train/R2", "train/delivered", "eval/SR", "eval/TT")
RL_MARKER = "train/sigma"
"""Logged at every collected batch of the RL phase and in no other phase: its frames span it."""
PHASE_COLUMNS = ["method", "seed", "phase", "start", "end"]


def runs(root: str | Path) -> list[tuple[str, int, Path]]:
    """(method, seed, run folder) of every run under ``root`` that logged scalars, sorted. The
    run folder is ``seed<k>`` and its parent is named after the method, in every layout
    (``<method>/seed<k>``, ``<algo>/<method>/seed<k>``); when runs of several algorithms share a
    method and seed, the method is labelled ``<method> (<algo>)`` so that their curves stay
    apart."""
    found = []
    # os.walk, not Path.rglob: it follows symlinked folders (runs linked into a reproduction)
    walked = (Path(d) for d, _, _ in os.walk(root, followlinks=True))
    for scalars in sorted(d for d in walked if d.name == "scalars" and d.parent.name == "train"):
        run = scalars.parent.parent
        if run.name.startswith("seed") and run.name.removeprefix("seed").isdigit():
            found.append((run.parent.name, int(run.name.removeprefix("seed")), run))
    seen: dict[tuple[str, int], int] = {}
    for method, seed, _ in found:
        seen[(method, seed)] = seen.get((method, seed), 0) + 1
    shared = {method for (method, _), count in seen.items() if count > 1}
    return [
        (f"{method} ({run.parent.parent.name})" if method in shared else method, seed, run)
        for method, seed, run in found
    ]


def run_config(run: Path) -> dict | None:
    """A run's resolved config: ``config.yaml`` in the run folder, or Hydra's
    ``.hydra/config.yaml``; None without either."""
    for path in (run / "config.yaml", run / ".hydra" / "config.yaml"):
        if path.is_file():
            return yaml.safe_load(path.read_text())
    return None


def _read(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, header=None, names=["frames", "value"])


def read_curves(root: str | Path, phases: bool = True) -> pd.DataFrame:
    """Every logged curve of every run under ``root``, tidy: method, seed, metric, frames, value
    (frames as logged: the warm start's are not counted). With ``phases``, the runs' training
    phases (:func:`read_phases`) ride along as records in ``curves.attrs["phases"]``, where
    :func:`~mtorch.eval.report.write_report` finds them."""
    frames = []
    for method, seed, run in runs(root):
        scalars = run / "train" / "scalars"
        for metric in CURVES:
            path = scalars / f"{metric}.csv"
            if not path.is_file():
                continue
            curve = _read(path)
            curve["method"], curve["seed"], curve["metric"] = method, seed, metric
            frames.append(curve)
    if not frames:
        raise FileNotFoundError(f"no training runs with logged curves under {root}")
    curves = pd.concat(frames, ignore_index=True)[["method", "seed", "metric", "frames", "value"]]
    if phases:
        # as records: pandas compares attrs when it concatenates, which a frame cannot take
        curves.attrs["phases"] = read_phases(root, curves).to_dict("records")
    return curves


def run_phases(config: dict, curves: pd.DataFrame, rl_frames: float | None = None) -> list[dict]:
    """The phases of one run on the frames axis that starts at 0 with the warm start.

    ``config`` is the run's resolved config (``.hydra/config.yaml``), ``curves`` its logged curves
    (tidy, one run), ``rl_frames`` the last frame at which its RL phase logged
    :data:`RL_MARKER` (None: none logged; the config's ``algo.total_frames`` is used). Returns
    dicts ``phase`` (label), ``start``, ``end`` (frames): "warm start" (behaviour cloning of
    ``algo.warm_start``, ``algo.warm_start_frames`` long) when there is one, the RL phase when it
    ran ("MAPPO" or "IPPO" for a PPO ``algo.name``, else "MADDPG"), "ES" from there to the last
    logged frame when ``algo.es_iterations`` > 0.
    """
    algo = config.get("algo", {})
    warm = algo.get("warm_start", "none") not in (None, "none")
    offset = float(algo.get("warm_start_frames", 0)) if warm else 0.0
    rl = float(rl_frames if rl_frames is not None else algo.get("total_frames", 0))
    last = float(curves["frames"].max()) if len(curves) else rl
    phases = []
    if warm:
        phases.append(
            {"phase": f"warm start (clone of {algo['warm_start']})", "start": 0.0, "end": offset}
        )
    if rl > 0:
        name = str(algo.get("name") or "")
        label = name.upper() if "ppo" in name else "MADDPG"  # mappo, ippo; else MADDPG's loop
        phases.append({"phase": label, "start": offset, "end": offset + rl})
    if algo.get("es_iterations", 0) and last > rl:
        phases.append({"phase": "ES", "start": offset + rl, "end": offset + last})
    return phases


def read_phases(root: str | Path, curves: pd.DataFrame | None = None) -> pd.DataFrame:
    """:func:`run_phases` of every run under ``root`` (each run's :func:`run_config` and its
    logged :data:`RL_MARKER`), tidy: method, seed, phase, start, end (frames)."""
    curves = read_curves(root, phases=False) if curves is None else curves
    rows = []
    for method, seed, run in runs(root):
        config = run_config(run)
        if config is None:
            continue
        marker = run / "train" / "scalars" / f"{RL_MARKER}.csv"
        rl_frames = float(_read(marker)["frames"].max()) if marker.is_file() else None
        mine = curves[(curves["method"] == method) & (curves["seed"] == seed)]
        for phase in run_phases(config, mine, rl_frames):
            rows.append({"method": method, "seed": seed, **phase})
    return pd.DataFrame(rows, columns=PHASE_COLUMNS)


def published_phases(config_dir: str | Path, curves: pd.DataFrame) -> pd.DataFrame:
    """:func:`run_phases` of a published reproduction, from its resolved training configs
    ``<config_dir>/<method>/[...]/seed<k>.yaml`` and its ``training_curves.csv`` (``curves``).
    The RL phase's length comes from the config (the published curves keep no RL marker)."""
    rows = []
    for path in sorted(Path(config_dir).rglob("seed*.yaml")):
        method = path.relative_to(config_dir).parts[0]
        seed = int(path.stem.removeprefix("seed"))
        mine = curves[(curves["method"] == method) & (curves["seed"] == seed)]
        if mine.empty:  # a published actor without published curves (e.g. ours_es)
            continue
        for phase in run_phases(yaml.safe_load(path.read_text()), mine):
            rows.append({"method": method, "seed": seed, **phase})
    return pd.DataFrame(rows, columns=PHASE_COLUMNS)


def seed_returns(curves: pd.DataFrame, tail: float = 0.1) -> pd.DataFrame:
    """Per method and seed: R1 and R2 averaged over the last ``tail`` of the run's logged points
    (at least one), as columns ``R1`` and ``R2``."""
    train = curves[curves.metric.isin(["train/R1", "train/R2"])]

    def last(group: pd.DataFrame) -> float:
        n = max(1, int(len(group) * tail))
        return group.sort_values("frames").value.tail(n).mean()

    per_seed = train.groupby(["method", "metric", "seed"]).apply(last, include_groups=False)
    table = per_seed.unstack("metric").rename(columns=lambda m: m.split("/")[1])
    return table[["R1", "R2"]].reset_index().rename_axis(columns=None)


def final_returns(curves: pd.DataFrame, tail: float = 0.1) -> pd.DataFrame:
    """Per method: :func:`seed_returns`, then the mean, standard deviation and 95% Student t
    half-width over seeds. Rows in the order of the study's claim (Ours, Local, No-com,
    No-dynamics), other methods after."""
    from mtorch.eval.stats import ci_halfwidth

    per_seed = seed_returns(curves, tail)
    stats = ["mean", "std", ("ci", ci_halfwidth), "count"]
    summary = per_seed.groupby("method")[["R1", "R2"]].agg(stats)
    summary.columns = [f"{metric}_{stat}" for metric, stat in summary.columns]
    summary = summary.rename(columns={"R1_count": "seeds"}).drop(columns="R2_count")
    summary = summary.loc[sorted(summary.index, key=claim_rank)]
    columns = ["R1_mean", "R1_std", "R1_ci", "R2_mean", "R2_std", "R2_ci", "seeds"]
    return summary[columns].reset_index()


CLAIM_ORDER = ("ours", "local", "nocom", "nodynamics")
"""The learned methods in the order of the study's training claim (R1, R2 decreasing)."""


def claim_rank(method: str) -> tuple[int, str]:
    """Sort key: a method's place in :data:`CLAIM_ORDER` by the name before any ``_`` suffix
    (``local_mix`` is Local trained on the curriculum), other methods after, by name."""
    base = method.split("_")[0]
    return (CLAIM_ORDER.index(base) if base in CLAIM_ORDER else len(CLAIM_ORDER), method)


def convergence(
    curves: pd.DataFrame, tail: float = 0.3, sr_gain: float = 0.02, tt_gain: float = 0.01
) -> pd.DataFrame:
    """Whether each method's held-out curve is flat over the last ``tail`` of its frames: the
    held-out SR and TT of each seed at its last evaluation before that tail and at its end, then
    means over seeds (seeds evaluated on different schedules, as a run continued from one
    evaluated more often, are each read at their own points). "still improving" when SR rose by
    more than ``sr_gain``, or SR held within it and TT fell by more than ``tt_gain`` (a
    fraction); "falling" in the mirror case (SR fell, or held while TT rose); else "flat"
    (converged at this budget, by this rule)."""
    held_out = curves[curves["metric"].isin(["eval/SR", "eval/TT"])]
    rows = []
    for method, group in held_out.groupby("method", sort=False):
        ends = []
        for _, run in group.groupby("seed"):
            values = run.pivot_table(index="frames", columns="metric", values="value")
            if "eval/TT" not in values:
                continue
            end = values.index.max()
            before = values.index[values.index <= (1 - tail) * end]
            if before.empty:
                continue
            start = before.max()
            ends.append(
                {
                    "from_frames": start,
                    "to_frames": end,
                    "SR_from": values.at[start, "eval/SR"],
                    "SR_to": values.at[end, "eval/SR"],
                    "TT_from": values.at[start, "eval/TT"],
                    "TT_to": values.at[end, "eval/TT"],
                }
            )
        if not ends:
            continue
        mean = pd.DataFrame(ends).mean()
        d_sr, d_tt = mean["SR_to"] - mean["SR_from"], mean["TT_to"] / mean["TT_from"] - 1
        held = abs(d_sr) <= sr_gain
        verdict = (
            "still improving"
            if d_sr > sr_gain or (held and d_tt < -tt_gain)
            else "falling"
            if d_sr < -sr_gain or (held and d_tt > tt_gain)
            else "flat"
        )
        rows.append(
            {
                "method": method,
                "seeds": len(ends),
                **{k: int(mean[k]) if k.endswith("frames") else mean[k] for k in mean.index},
                "verdict": verdict,
            }
        )
    return pd.DataFrame(sorted(rows, key=lambda row: claim_rank(row["method"])))


def gather_curves(sources: list[Path]) -> pd.DataFrame:
    """The curves of every source, tidy as :func:`read_curves`: a folder of runs, or a published
    folder (``publish=``) whose ``training_curves.csv`` keeps the curves of runs whose folders
    are gone. A method and seed found in two sources is taken once where its curves are the same
    in both (a run repeated bit for bit) and refused, naming both, where they differ."""
    parts: dict[Path, pd.DataFrame] = {}
    for source in sources:
        published = source / "training_curves.csv"
        if published.is_file():
            parts[source] = pd.read_csv(published)
        elif source.is_dir():
            parts[source] = read_curves(source, phases=False)
        else:
            raise FileNotFoundError(f"no such folder: {source}")
    seen: dict[tuple[str, int], Path] = {}
    for source, curves in parts.items():
        for method, seed in curves[["method", "seed"]].drop_duplicates().itertuples(index=False):
            first = seen.setdefault((method, seed), source)
            if first == source:
                continue
            if not _run_curves(curves, method, seed).equals(
                _run_curves(parts[first], method, seed)
            ):
                raise ValueError(
                    f"{method} seed {seed} is in both {first} and {source} "
                    "with different curves: give each run once"
                )
            kept = parts[source]
            parts[source] = kept[(kept.method != method) | (kept.seed != seed)]
    curves = pd.concat(parts.values(), ignore_index=True)
    # runs in the order one folder of them gives (read_curves: by method, then seed)
    return curves.sort_values(["method", "seed"], kind="stable", ignore_index=True)


def _run_curves(curves: pd.DataFrame, method: str, seed: int) -> pd.DataFrame:
    """One run's curves in a fixed order, to compare two sources of it."""
    run = curves[(curves.method == method) & (curves.seed == seed)]
    run = run[["metric", "frames", "value"]].sort_values(["metric", "frames"], kind="stable")
    return run.astype({"frames": "int64", "value": "float64"}).reset_index(drop=True)


def parser():
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m mtorch.eval.training",
        description="Claim 4 and convergence of training runs (folders of <method>/seed<k>, "
        "for example continued runs, and published folders): each seed's final R1 and R2, "
        "their mean and 95% CI over seeds, and whether each method's held-out SR/TT is flat "
        "over the last 30% of frames.",
    )
    parser.add_argument(
        "runs",
        type=Path,
        nargs="+",
        help="folders holding <method>/seed<k> run folders, or published folders (their "
        "training_curves.csv): the runs of all of them together, each method and seed once",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="also write training_curves.csv, training_returns.csv|md, convergence.csv|md|tex "
        "and figures/training_curves.png|pdf there",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="K",
        help="only the runs of these seeds (for example the finished ones, while others still run)",
    )
    return parser


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    try:
        curves = gather_curves(args.runs)
    except (FileNotFoundError, ValueError) as error:
        raise SystemExit(f"python -m mtorch.eval.training: {error}") from None
    if args.seeds is not None:
        missing = sorted(set(args.seeds) - set(curves["seed"]))
        if missing:
            raise SystemExit(
                f"python -m mtorch.eval.training: --seeds {missing} not among the runs under "
                f"{args.runs} (seeds {sorted(set(curves['seed']))})"
            )
        curves = curves[curves["seed"].isin(args.seeds)]
    from mtorch.eval.report import returns_markdown

    print(seed_returns(curves).to_markdown(index=False, floatfmt=".2f"), end="\n\n")
    print(returns_markdown(final_returns(curves)), end="\n\n")
    print(convergence(curves).to_markdown(index=False, floatfmt=".3g"))
    if args.out is not None:
        from mtorch.eval.report import write_training

        for path in write_training(curves, args.out):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
