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
        "md": atomic_write_text(
            output_dir / "results.md", results.to_markdown(index=False, floatfmt=".3g") + "\n"
        ),
        "tex": atomic_write_text(output_dir / "results.tex", _latex(results)),
    }
    return paths


def write_trials(trials: pd.DataFrame, output_dir: Path) -> Path:
    """Write the per-trial rows (``per_trial=true``) to ``trials.csv`` in ``output_dir``."""
    return atomic_write(
        output_dir / "trials.csv", lambda tmp: trials.to_csv(tmp, index=False, float_format="%.6g")
    )


def _latex(results: pd.DataFrame) -> str:
    table = results.copy()
    table["seed"] = table["seed"].astype("string").fillna("")
    return table.to_latex(index=False, float_format="%.3g", na_rep="", escape=True)
