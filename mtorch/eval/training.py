"""Training curves and final returns of a tree of training runs (``<root>/<method>/seed<k>/``)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

CURVES = ("train/R1", "train/R2", "train/delivered", "eval/SR", "eval/TT")


def read_curves(root: str | Path) -> pd.DataFrame:
    """Every logged curve of every run under ``root``, tidy: method, seed, metric, frames, value."""
    frames = []
    for run in sorted(Path(root).glob("*/seed*")):
        scalars = run / "train" / "scalars"
        for metric in CURVES:
            path = scalars / f"{metric}.csv"
            if not path.is_file():
                continue
            curve = pd.read_csv(path, header=None, names=["frames", "value"])
            curve["method"], curve["seed"] = run.parent.name, int(run.name.removeprefix("seed"))
            curve["metric"] = metric
            frames.append(curve)
    if not frames:
        raise FileNotFoundError(f"no training runs with logged curves under {root}")
    return pd.concat(frames, ignore_index=True)[["method", "seed", "metric", "frames", "value"]]


def final_returns(curves: pd.DataFrame, tail: float = 0.1) -> pd.DataFrame:
    """Per method: R1 and R2 averaged over the last ``tail`` of each run's logged points, then
    mean and standard deviation over seeds."""
    train = curves[curves.metric.isin(["train/R1", "train/R2"])]

    def last(group: pd.DataFrame) -> float:
        n = max(1, int(len(group) * tail))
        return group.sort_values("frames").value.tail(n).mean()

    per_seed = train.groupby(["method", "metric", "seed"]).apply(last, include_groups=False)
    summary = per_seed.groupby(["method", "metric"]).agg(["mean", "std", "count"]).unstack("metric")
    summary.columns = [f"{metric.split('/')[1]}_{stat}" for stat, metric in summary.columns]
    summary = summary.rename(columns={"R1_count": "seeds"}).drop(columns="R2_count")
    return summary[["R1_mean", "R1_std", "R2_mean", "R2_std", "seeds"]].reset_index()
