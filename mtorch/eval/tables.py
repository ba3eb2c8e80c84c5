"""Result tables: tidy CSV, Markdown and LaTeX, each written atomically."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from mtorch.io import atomic_write, atomic_write_text


def write_results(results: pd.DataFrame, output_dir: Path) -> dict[str, Path]:
    """Write ``results.csv``, ``results.md`` and ``results.tex`` into ``output_dir``."""
    paths = {
        "csv": atomic_write(
            output_dir / "results.csv",
            lambda tmp: results.to_csv(tmp, index=False, float_format="%.4g"),
        ),
        "md": atomic_write_text(output_dir / "results.md", results_markdown(results)),
        "tex": atomic_write_text(output_dir / "results.tex", _latex(results)),
    }
    return paths


def write_trials(trials: pd.DataFrame, output_dir: Path) -> Path:
    """Write the per-trial rows (``per_trial=true``) to ``trials.csv`` in ``output_dir``."""
    return atomic_write(
        output_dir / "trials.csv", lambda tmp: trials.to_csv(tmp, index=False, float_format="%.6g")
    )


DECIMALS = {"SR": 2, "TT": 1, "t_a": 1, "wait": 1, "switches": 2, "wall_s": 1}
"""Printed decimals: SR (a fraction) and switches (a mean count) in 2, times in s in 1."""


def formatted(results: pd.DataFrame) -> pd.DataFrame:
    """``results`` as text for printing: each metric with its :data:`DECIMALS`, P as given, the
    seed blank for scripted methods (which have none) and a blank metric where no trial
    succeeded."""
    table = results.copy()
    for column, digits in DECIMALS.items():
        if column in table:
            table[column] = ["" if pd.isna(v) else f"{float(v):.{digits}f}" for v in table[column]]
    if "P" in table:
        table["P"] = [f"{float(v):g}" for v in table["P"]]
    if "seed" in table:
        table["seed"] = ["" if pd.isna(v) else str(int(v)) for v in table["seed"]]
    return table.astype(str)


def results_markdown(results: pd.DataFrame) -> str:
    """The tidy results as a Markdown table (:func:`formatted`), numbers right-aligned."""
    table = formatted(results)
    numeric = {"N", "M", "P", "seed", "trials", *DECIMALS}
    align = ["right" if c in numeric else "left" for c in table.columns]
    return table.to_markdown(index=False, disable_numparse=True, colalign=align) + "\n"


def _latex(results: pd.DataFrame) -> str:
    table = formatted(results)
    numeric = {"N", "M", "P", "seed", "trials", *DECIMALS}
    align = "".join("r" if c in numeric else "l" for c in table.columns)
    return table.to_latex(index=False, escape=True, column_format=align)
