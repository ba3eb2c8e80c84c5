"""The study's result tables (SPEC §4) from a tidy results frame, as CSV, Markdown and LaTeX.

The tidy frame of :func:`mtorch.eval.evaluate.evaluate` has one row per cell x method x training
seed. :func:`aggregate` reduces it to mean ± 95% confidence interval over training seeds,
:func:`study_tables` lays that out as the study's tables (grid A by (N, M), grid B by P, and t_a),
and :func:`write_report` writes every table and every figure its inputs allow.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from mtorch.eval import figures, stats
from mtorch.eval.tables import write_results
from mtorch.eval.training import final_returns
from mtorch.io import atomic_write, atomic_write_text

CELL = ["grid", "N", "M", "P"]
METRICS = ("SR", "TT", "t_a")
T_975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)
"""Two-sided 95% Student t quantiles (the 97.5% point) for 1..30 degrees of freedom."""
ROWS = {"A": ["N", "M"], "B": ["P"]}
"""Row axes of each grid's table: grid A (scalability) by (N, M), grid B (versatility) by P."""
T_A_CELL = (6, 10, 0.5)
"""(N, M, P) at which the study reports t_a."""
DECIMALS = {"SR": 2, "TT": 1, "t_a": 1}
LABELS = {"SR": "SR", "TT": "TT (s)", "t_a": "t_a (s)"}


def t_quantile(df: int) -> float:
    """97.5% quantile of Student's t with ``df`` degrees of freedom (1.96 beyond 30)."""
    return T_975[df - 1] if df <= len(T_975) else 1.96


def ci_halfwidth(values: pd.Series) -> float:
    """Half-width of the 95% Student t confidence interval of the mean of the non-NaN
    ``values``; NaN with fewer than two."""
    values = values.dropna().astype(float)
    n = len(values)
    if n < 2:
        return math.nan
    return t_quantile(n - 1) * values.std(ddof=1) / math.sqrt(n)


def aggregate(results: pd.DataFrame) -> pd.DataFrame:
    """Mean ± 95% confidence interval over training seeds, one row per grid, N, M, P, method.

    Columns: the cell and method, ``seeds`` (training seeds aggregated; 0 for scripted methods,
    whose single row passes through), ``trials`` (per seed), and for each of SR (fraction),
    TT (s) and t_a (s) the mean over seeds and ``<metric>_ci``, the Student t half-width of the
    95% interval (NaN for fewer than two seeds). TT and t_a of a seed with no successful trial are
    NaN and left out of their mean. Rows keep the order of first appearance in ``results``.
    """
    groups = results.groupby([*CELL, "method"], sort=False, dropna=False)
    rows = []
    for key, group in groups:
        row = dict(zip([*CELL, "method"], key, strict=True))
        row["seeds"] = int(group["seed"].notna().sum())
        row["trials"] = int(group["trials"].iloc[0])
        for metric in METRICS:
            row[metric] = group[metric].astype(float).mean()
            row[f"{metric}_ci"] = ci_halfwidth(group[metric])
        rows.append(row)
    columns = [*CELL, "method", "seeds", "trials"]
    columns += [name for metric in METRICS for name in (metric, f"{metric}_ci")]
    return pd.DataFrame(rows, columns=columns)


# --------------------------------------------------------------------------------------------
# The study's tables. Each is a frame of means; attrs hold the same-shaped CI half-widths
# ("ci"), the best cells ("bold") and a caption, which the writers below read.
# --------------------------------------------------------------------------------------------


def study_tables(agg: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The study's tables from :func:`aggregate`'s output.

    ``"grid_a"``: rows (N, M) of grid A; ``"grid_b"``: rows P of grid B; both with columns
    (method, SR|TT), methods in the order they appear. ``"t_a"``: one row per method, t_a (s) at
    (N, M, P) = (6, 10, 0.5), or at every cell there is when that one is absent. A grid with no
    rows gives no table. ``table.attrs``: ``"ci"`` (half-widths, same shape), ``"bold"`` (best
    cells: highest SR per row; lowest TT among the row's methods with SR = 1, or lowest TT overall
    when none has it) and ``"caption"``.
    """
    tables = {}
    for grid in agg["grid"].unique():
        rows = agg[agg["grid"] == grid]
        tables[f"grid_{str(grid).lower()}"] = _grid_table(rows, ROWS.get(grid, ["N", "M", "P"]))
    tables["t_a"] = _t_a_table(agg)
    return tables


def _grid_table(rows: pd.DataFrame, index: list[str]) -> pd.DataFrame:
    # any other axis that varies inside the grid joins the rows, so cells never collide
    index = index + [a for a in ("N", "M", "P") if a not in index and rows[a].nunique() > 1]
    methods = list(dict.fromkeys(rows["method"]))
    columns = pd.MultiIndex.from_product([methods, ["SR", "TT"]], names=["method", "metric"])

    def wide(names: dict[str, str]) -> pd.DataFrame:
        table = rows.set_index([*index, "method"])[list(names)].rename(columns=names)
        table = table.unstack("method").swaplevel(axis=1)
        return table.set_axis(table.columns.set_names(["method", "metric"]), axis=1).reindex(
            columns=columns
        )

    mean = wide({"SR": "SR", "TT": "TT"})
    ci = wide({"SR_ci": "SR", "TT_ci": "TT"})
    grid = rows["grid"].iloc[0]
    cell = ", ".join(f"{a}={rows[a].iloc[0]:g}" for a in ("N", "M", "P") if a not in index)
    caption = (
        f"Grid {grid}: SR (fraction of trials) and TT (s, over successful trials), "
        f"mean ± 95% CI over training seeds{'; ' + cell if cell else ''}. "
        "Bold: highest SR; lowest TT among methods with SR = 1."
    )
    return _table(mean, ci, best_cells(mean), caption)


def best_cells(mean: pd.DataFrame) -> pd.DataFrame:
    """Boolean frame like ``mean`` (columns (method, SR|TT)): per row the highest SR, and the
    lowest TT among the methods with SR = 1 (the study's "fastest among fully successful"),
    falling back to the lowest TT of all methods when none has SR = 1. Ties are all bold; a
    reference (:data:`~mtorch.eval.stats.REFERENCES`, the oracle) never is."""
    sr, tt = mean.xs("SR", axis=1, level="metric"), mean.xs("TT", axis=1, level="metric")
    references = [m for m in sr.columns if m in stats.REFERENCES]  # shown, never best
    sr, tt = sr.drop(columns=references), tt.drop(columns=references)
    best_sr = sr.eq(sr.max(axis=1), axis=0) & sr.notna()
    candidates = tt.where(np.isclose(sr.to_numpy(dtype=float), 1.0))
    nobody = candidates.isna().all(axis=1)  # no method fully successful: fastest of all
    candidates[nobody] = tt[nobody]
    best_tt = candidates.eq(candidates.min(axis=1), axis=0) & candidates.notna()
    bold = pd.concat({"SR": best_sr, "TT": best_tt}, axis=1).swaplevel(axis=1)
    return bold.reindex(columns=mean.columns).fillna(False).astype(bool)


def _t_a_table(agg: pd.DataFrame) -> pd.DataFrame:
    n, m, p = T_A_CELL
    at = (agg["N"] == n) & (agg["M"] == m) & np.isclose(agg["P"], p)
    rows = agg[at] if at.any() else agg
    cells = list(dict.fromkeys(zip(rows["N"], rows["M"], rows["P"], strict=True)))
    labels = {c: f"N={c[0]}, M={c[1]}, P={c[2]:g}" for c in cells}
    keyed = rows.assign(cell=[labels[c] for c in zip(rows["N"], rows["M"], rows["P"], strict=True)])
    # one grid may repeat a cell of another (B's P=0.5 is A's (6, 10)): keep its first row
    keyed = keyed.drop_duplicates(["cell", "method"])
    methods = list(dict.fromkeys(keyed["method"]))
    order = list(labels.values())

    def pivot(value: str) -> pd.DataFrame:
        wide = keyed.pivot(index="method", columns="cell", values=value)
        return wide.reindex(index=methods, columns=order).rename_axis(columns=None)

    mean = pivot("t_a")
    caption = (
        "t_a: time (s) during which two or more objects move at once, over successful "
        "trials, mean ± 95% CI over training seeds."
    )
    return _table(mean, pivot("t_a_ci"), pd.DataFrame(False, mean.index, mean.columns), caption)


def _table(mean: pd.DataFrame, ci: pd.DataFrame, bold: pd.DataFrame, caption: str):
    mean.attrs = {"ci": ci, "bold": bold, "caption": caption}
    return mean


# --------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------


def write_tables(tables: dict[str, pd.DataFrame], out_dir: Path) -> list[Path]:
    """Write each table as ``<name>.csv`` (means and ``<column> ci`` half-widths, plain numbers),
    ``<name>.md`` and ``<name>.tex`` (a booktabs tabular; best cells in bold, "mean ± CI" where the
    CI is finite), and all of them in one standalone ``tables.tex`` document (pdflatex-ready)."""
    out_dir = Path(out_dir)
    paths, floats = [], []
    for name, table in tables.items():
        paths.append(
            atomic_write(
                out_dir / f"{name}.csv",
                lambda tmp, t=table: _plain(t).to_csv(tmp, float_format="%.6g"),
            )
        )
        paths.append(atomic_write_text(out_dir / f"{name}.md", markdown(table)))
        tabular = latex(table)
        paths.append(atomic_write_text(out_dir / f"{name}.tex", tabular))
        floats.append(_latex_float(tabular, table.attrs.get("caption", name)))
    document = (
        "\\documentclass{article}\n\\usepackage[utf8]{inputenc}\n\\usepackage{booktabs}\n"
        "\\usepackage{graphicx}\n\\usepackage[landscape,margin=1.5cm]{geometry}\n\\begin{document}\n"
        + "\n".join(floats)
        + "\\end{document}\n"
    )
    paths.append(atomic_write_text(out_dir / "tables.tex", document))
    return paths


def _plain(table: pd.DataFrame) -> pd.DataFrame:
    """Means and half-widths side by side under one flat header row ("ours SR", "ours SR ci")."""
    ci = table.attrs.get("ci", table * np.nan)
    columns = {}
    for j, column in enumerate(table.columns):
        label = " ".join(map(str, column)) if isinstance(column, tuple) else str(column)
        columns[label] = table.iloc[:, j].to_numpy(dtype=float)
        columns[f"{label} ci"] = ci.iloc[:, j].to_numpy(dtype=float)
    return pd.DataFrame(columns, index=table.index)


def _cells(table: pd.DataFrame, bold: str, pm: str) -> pd.DataFrame:
    """Every cell of ``table`` as text: "mean<pm>ci" (or "mean" where the CI is not finite, "--"
    where there is no value), wrapped in the ``bold`` format where the table's attrs say."""
    ci = table.attrs.get("ci", table * np.nan)
    best = table.attrs.get("bold", pd.DataFrame(False, table.index, table.columns))
    text = pd.DataFrame("", index=table.index, columns=table.columns, dtype=object)
    for j, column in enumerate(table.columns):
        digits = _decimals(column)
        for i in range(len(table)):
            mean, half = table.iat[i, j], ci.iat[i, j]
            cell = "--" if pd.isna(mean) else f"{mean:.{digits}f}"
            if not pd.isna(mean) and np.isfinite(half):
                cell += f"{pm}{half:.{digits}f}"
            text.iat[i, j] = bold.format(cell) if best.iat[i, j] else cell
    return text


def _decimals(column) -> int:
    """Decimals of a column: SR in 2, times (TT, t_a) in 1 (s)."""
    metric = column[-1] if isinstance(column, tuple) else "t_a"
    return DECIMALS.get(metric, 2)


def markdown(table: pd.DataFrame) -> str:
    """The table in Markdown: index as leading columns, headers "method metric", best in bold."""
    keys = table.index.to_frame(index=False).map(_index_text)
    keys.columns = [str(c) for c in keys.columns]
    text = _cells(table, "**{}**", " ± ")
    text.columns = [_header(c) for c in table.columns]
    text = pd.concat([keys, text.reset_index(drop=True)], axis=1)
    caption = table.attrs.get("caption")
    body = text.to_markdown(index=False, disable_numparse=True)
    return (f"{caption}\n\n" if caption else "") + body + "\n"


def _header(column) -> str:
    if isinstance(column, tuple):
        return " ".join([str(column[0]), LABELS.get(column[1], str(column[1]))])
    return str(column)


def latex(table: pd.DataFrame) -> str:
    """The table as a booktabs ``tabular``: index as leading columns, a two-row header for
    (method, metric) columns, best cells in ``\\textbf``, LaTeX specials escaped."""
    text = _cells(table, "\\textbf{{{}}}", " $\\pm$ ")
    index = list(table.index.names) if table.index.names[0] is not None else [""]
    n_index, n_data = len(index), len(table.columns)
    lines = [f"\\begin{{tabular}}{{{'l' * n_index}{'c' * n_data}}}", "\\toprule"]
    if isinstance(table.columns, pd.MultiIndex):
        groups = list(dict.fromkeys(table.columns.get_level_values(0)))
        widths = [sum(1 for c in table.columns if c[0] == g) for g in groups]
        top = [
            f"\\multicolumn{{{w}}}{{c}}{{{escape(g)}}}" for g, w in zip(groups, widths, strict=True)
        ]
        lines.append(" & ".join([""] * n_index + top) + " \\\\")
        start, rules = n_index + 1, []
        for w in widths:
            rules.append(f"\\cmidrule(lr){{{start}-{start + w - 1}}}")
            start += w
        lines.append(" ".join(rules))
        second = [escape(LABELS.get(c[1], str(c[1]))) for c in table.columns]
    else:
        second = [escape(LABELS.get(str(c), str(c))) for c in table.columns]
    lines += [" & ".join([escape(str(n)) for n in index] + second) + " \\\\", "\\midrule"]
    for i, key in enumerate(table.index):
        keys = key if isinstance(key, tuple) else (key,)
        values = [escape(_index_text(k)) for k in keys] + list(text.iloc[i])
        lines.append(" & ".join(values) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def _index_text(key) -> str:
    return f"{key:g}" if isinstance(key, float) else str(key)


def _latex_float(tabular: str, caption: str) -> str:
    caption = escape(caption).replace("±", "$\\pm$")
    # shrink a table wider than the page to fit; leave narrower ones at their natural size
    fit = "\\resizebox{\\ifdim\\width>\\textwidth\\textwidth\\else\\width\\fi}{!}{%\n"
    return (
        "\\begin{table}[ht]\n\\centering\n"
        + fit
        + tabular
        + "}\n\\caption{"
        + caption
        + "}\n\\end{table}\n"
    )


_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (``nearest_one`` -> ``nearest\\_one``)."""
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in text)


# --------------------------------------------------------------------------------------------
# Everything at once
# --------------------------------------------------------------------------------------------


def write_report(
    results: pd.DataFrame,
    out_dir: Path,
    curves: pd.DataFrame | None = None,
    episode: dict | None = None,
    trials: pd.DataFrame | None = None,
) -> dict[str, Path]:
    """Write the whole report into ``out_dir`` and return every file by its path relative to it.

    Tables: ``results.csv|md|tex`` (tidy, :func:`~mtorch.eval.tables.write_results`),
    ``aggregate.csv|md`` (:func:`aggregate`), the study tables (:func:`write_tables`), and what
    :func:`~mtorch.eval.stats.write_stats` can make: the oracle gap, grid C's table, and with
    ``trials`` (``trials.csv`` of ``per_trial=true``) the paired table. Figures under
    ``figures/`` as PNG and PDF: SR and TT against M (grid A) and against P (grid B) when those
    grids are in ``results``; training curves, with ``training_curves.csv`` and the final returns
    ``training_returns.csv|md``, when ``curves`` (tidy, from
    :func:`~mtorch.eval.training.read_curves`) is given; trajectories and priorities when
    ``episode`` (from :func:`~mtorch.eval.figures.record_episode`) is given.
    """
    out_dir = Path(out_dir)
    paths = list(write_results(results, out_dir).values())
    agg = aggregate(results)
    paths.append(
        atomic_write(
            out_dir / "aggregate.csv", lambda tmp: agg.to_csv(tmp, index=False, float_format="%.6g")
        )
    )
    paths.append(atomic_write_text(out_dir / "aggregate.md", _aggregate_markdown(agg)))
    paths += write_tables(study_tables(agg), out_dir)
    # the oracle gap, the paired table against Nearest-one (``trials``: trials.csv) and grid C
    paths += stats.write_stats(results, out_dir, trials)
    fig_dir = out_dir / "figures"
    grids = set(agg["grid"])
    if "A" in grids:
        paths += figures.sr_tt_vs_m(agg, fig_dir)
    if "B" in grids:
        paths += figures.sr_tt_vs_p(agg, fig_dir)
    if curves is not None and len(curves):
        paths.append(
            atomic_write(
                out_dir / "training_curves.csv", lambda tmp: curves.to_csv(tmp, index=False)
            )
        )
        paths += figures.training_curves(curves, fig_dir)
    if curves is not None and {"train/R1", "train/R2"} <= set(curves["metric"]):
        returns = final_returns(curves)
        paths.append(
            atomic_write(
                out_dir / "training_returns.csv",
                lambda tmp: returns.to_csv(tmp, index=False, float_format="%.4g"),
            )
        )
        paths.append(
            atomic_write_text(
                out_dir / "training_returns.md",
                returns.to_markdown(index=False, floatfmt=".2f") + "\n",
            )
        )
    if episode is not None:
        paths += figures.trajectories(episode, fig_dir)
        paths += figures.priorities(episode, fig_dir)
        paths += figures.animate(episode, fig_dir)  # a GIF of the episode, when pillow is there
    return {str(path.relative_to(out_dir)): path for path in paths}


def _aggregate_markdown(agg: pd.DataFrame) -> str:
    note = "Mean and 95% CI half-width (`_ci`, Student t) over training seeds; TT, t_a in s.\n\n"
    return note + agg.to_markdown(index=False, floatfmt=".3g") + "\n"
