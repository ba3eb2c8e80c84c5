"""The study's result tables (docs/method.md) from a tidy results frame, as CSV, Markdown and
LaTeX, and the pages made of them: the README's summary and docs/results.md.

The tidy frame of :func:`mtorch.eval.evaluate.evaluate` has one row per cell x method x training
seed. :func:`aggregate` reduces it to mean ± 95% confidence interval over training seeds,
:func:`study_tables` lays that out as the study's tables (methods as rows; grid A's cells by N
and M, grid B's by P; and t_a), and :func:`write_report` writes every table and every figure its
inputs allow. :func:`summary_markdown`, :func:`claims` and :func:`results_page` make the pages,
and ``python -m mtorch.eval.report <folder>`` (:func:`regenerate`) rewrites a published folder's
report and, for :data:`HEADLINE`, docs/results.md and the README's results block from the
published files.
"""

from __future__ import annotations

import itertools
import os
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

from mtorch.eval import figures, stats
from mtorch.eval.stats import ci_halfwidth, t_quantile  # noqa: F401 (re-exported)
from mtorch.eval.tables import DECIMALS, write_results
from mtorch.eval.training import CLAIM_ORDER, PHASE_COLUMNS, convergence, final_returns
from mtorch.io import atomic_write, atomic_write_text

CELL = ["grid", "N", "M", "P"]
METRICS = ("SR", "TT", "t_a")
DIAGNOSTICS = ("wait", "switches")
"""Per-robot diagnostics that results from mtorch-eval carry (older published ones may not):
the seconds a robot waited at an object that did not move, and its changes of selection away
from an undelivered object (chattering); over the successful trials, like TT and t_a."""
ROWS = {"A": ["N"], "B": []}
"""Cell axes that head the rows of each grid's table besides the method: N for grid A
(scalability, columns M), none for grid B (versatility, columns P)."""
T_A_CELL = (6, 10, 0.5)
"""(N, M, P) at which the study reports t_a."""
LABELS = {"SR": "SR", "TT": "TT (s)", "t_a": "t_a (s)"}


def aggregate(results: pd.DataFrame) -> pd.DataFrame:
    """Mean ± 95% confidence interval over training seeds, one row per grid, N, M, P, method.

    Columns: the cell and method, ``seeds`` (training seeds aggregated; 0 for scripted methods,
    whose single row passes through), ``trials`` (per seed), and for each of SR (fraction),
    TT (s) and t_a (s) (and the :data:`DIAGNOSTICS` that ``results`` has) the mean over seeds and
    ``<metric>_ci``, the Student t half-width of the 95% interval (NaN for fewer than two seeds).
    TT and t_a of a seed with no successful trial are NaN and left out of their mean. Rows keep
    the order of first appearance in ``results``. Where ``results`` has the ``action`` column,
    each row keeps it (how the method acted; mtorch-eval writes one per method).
    """
    metrics = _metrics(results)
    actions = ["action"] if "action" in results.columns else []
    groups = results.groupby([*CELL, "method"], sort=False, dropna=False)
    rows = []
    for key, group in groups:
        row = dict(zip([*CELL, "method"], key, strict=True))
        if actions:
            row["action"] = "/".join(sorted(group["action"].astype(str).unique()))
        row["seeds"] = int(group["seed"].notna().sum())
        row["trials"] = int(group["trials"].iloc[0])
        for metric in metrics:
            row[metric] = group[metric].astype(float).mean()
            row[f"{metric}_ci"] = ci_halfwidth(group[metric])
        rows.append(row)
    columns = [*CELL, "method", *actions, "seeds", "trials"]
    columns += [name for metric in metrics for name in (metric, f"{metric}_ci")]
    return pd.DataFrame(rows, columns=columns)


def _metrics(frame: pd.DataFrame) -> tuple[str, ...]:
    return METRICS + tuple(d for d in DIAGNOSTICS if d in frame.columns)


# --------------------------------------------------------------------------------------------
# The study's tables. Each is a frame of means; attrs hold the same-shaped CI half-widths
# ("ci"), the best cells ("bold") and a caption, which the writers below read.
# --------------------------------------------------------------------------------------------


def study_tables(agg: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The study's tables from :func:`aggregate`'s output, methods as rows.

    ``"grid_a"``: rows (N, method), columns M; ``"grid_b"``: rows method, columns P; each column
    a pair (value, SR|TT) that the writers print as one "SR / TT" cell. Another grid takes as
    columns the last axis that varies in it (P, else M), the other varying axes joining the rows.
    Methods keep the order they appear in. ``"t_a"``: one row per method, t_a (s) at
    (N, M, P) = (6, 10, 0.5), or at every cell there is when that one is absent. A grid with no
    rows gives no table. ``table.attrs``: ``"ci"`` (half-widths, same shape), ``"bold"`` (best
    cells: per cell the highest SR; the lowest TT among the methods with SR = 1, or the lowest
    TT overall when none has it) and ``"caption"``.
    """
    tables = {}
    for grid in agg["grid"].unique():
        rows = agg[agg["grid"] == grid]
        tables[f"grid_{str(grid).lower()}"] = _grid_table(rows)
    tables["t_a"] = _t_a_table(agg)
    return tables


COLUMN_AXIS = {"A": "M", "B": "P"}
"""The cell axis each grid's table has as columns: M for grid A (rows N), P for grid B."""


def _grid_table(rows: pd.DataFrame) -> pd.DataFrame:
    grid = rows["grid"].iloc[0]
    varying = [a for a in ("N", "M", "P") if rows[a].nunique() > 1]
    column = COLUMN_AXIS.get(grid, "P")
    if column not in varying:
        column = varying[-1] if varying else "M"
    rows_by = ROWS.get(grid, [])
    index = [a for a in ("N", "M", "P") if a != column and (a in varying or a in rows_by)]
    index.append("method")
    methods = list(dict.fromkeys(rows["method"]))
    rows = best_cells(rows).assign(order=[methods.index(m) for m in rows["method"]])
    keys = rows.sort_values([*index[:-1], "order"]).drop_duplicates(index)
    row_index = (
        pd.MultiIndex.from_frame(keys[index]) if len(index) > 1 else pd.Index(keys["method"])
    )
    values = sorted(rows[column].unique())
    columns = pd.MultiIndex.from_product([values, ["SR", "TT"]], names=[column, "metric"])

    def wide(names: dict[str, str]) -> pd.DataFrame:
        table = rows.set_index([*index, column])[list(names)].rename(columns=names)
        table = table.unstack(column).swaplevel(axis=1)
        table.columns = table.columns.set_names([column, "metric"])
        return table.reindex(index=row_index, columns=columns)

    mean = wide({"SR": "SR", "TT": "TT"})
    ci = wide({"SR_ci": "SR", "TT_ci": "TT"})
    bold = wide({"SR_best": "SR", "TT_best": "TT"}).fillna(False).astype(bool)
    fixed = ", ".join(
        f"{a}={rows[a].iloc[0]:g}" for a in ("N", "M", "P") if a not in index and a != column
    )
    caption = (
        f"Grid {grid}: SR / TT (s) per cell{' (' + fixed + ')' if fixed else ''}, "
        f"columns {column}; SR the fraction of trials solved within the horizon, TT the mean "
        "completion time of the solved ones; learned methods mean ± 95% CI over training "
        "seeds. Bold: highest SR; lowest TT among methods with SR = 1."
    )
    return _table(mean, ci, bold, caption)


def best_cells(rows: pd.DataFrame) -> pd.DataFrame:
    """``rows`` (one per cell and method, as :func:`aggregate` gives) with two boolean columns:
    ``SR_best``, the highest SR of its cell, and ``TT_best``, the lowest TT of its cell among
    the methods with SR = 1 (the study's "fastest among fully successful"), falling back to the
    lowest TT of all methods when none has SR = 1. Ties are all best; a reference
    (:data:`~mtorch.eval.stats.REFERENCES`, the oracle) never is."""
    # a reference (the oracle, which sees the masses) is shown but never best
    shown = ~rows["method"].isin(stats.REFERENCES)
    sr, tt = rows["SR"].astype(float).where(shown), rows["TT"].astype(float).where(shown)
    best_sr = sr.eq(sr.groupby([rows[c] for c in CELL], dropna=False).transform("max")) & sr.notna()
    full = np.isclose(sr.to_numpy(dtype=float), 1.0)
    candidates = tt.where(full)
    nobody = candidates.groupby([rows[c] for c in CELL], dropna=False).transform("count") == 0
    candidates = candidates.where(~nobody, tt)  # no method fully successful: fastest of all
    lowest = candidates.groupby([rows[c] for c in CELL], dropna=False).transform("min")
    best_tt = candidates.eq(lowest) & candidates.notna()
    return rows.assign(SR_best=best_sr.to_numpy(), TT_best=best_tt.to_numpy())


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


def _label(column, names) -> str:
    """A column's flat label: "M=4 SR" for a (cell value, metric) pair, else its name."""
    if isinstance(column, tuple):
        return f"{names[0]}={_index_text(column[0])} {column[1]}"
    return str(column)


def _plain(table: pd.DataFrame) -> pd.DataFrame:
    """Means and half-widths side by side under one flat header row ("M=4 SR", "M=4 SR ci")."""
    ci = table.attrs.get("ci", table * np.nan)
    columns = {}
    for j, column in enumerate(table.columns):
        label = _label(column, table.columns.names)
        columns[label] = table.iloc[:, j].to_numpy(dtype=float)
        columns[f"{label} ci"] = ci.iloc[:, j].to_numpy(dtype=float)
    return pd.DataFrame(columns, index=table.index)


def _cells(table: pd.DataFrame, bold: str, pm: str, ci: bool = True) -> pd.DataFrame:
    """Every printed cell of ``table`` as text: "mean<pm>ci" (or "mean" where the CI is not
    finite or ``ci`` is false, "--" where there is no value), wrapped in the ``bold`` format
    where the table's attrs say. A (value, SR|TT) pair of columns becomes one "SR / TT" cell,
    headed "<axis>=<value>"."""
    half_widths = table.attrs.get("ci", table * np.nan)
    best = table.attrs.get("bold", pd.DataFrame(False, table.index, table.columns))
    text = pd.DataFrame("", index=table.index, columns=table.columns, dtype=object)
    for j, column in enumerate(table.columns):
        digits = _decimals(column)
        for i in range(len(table)):
            mean, half = table.iat[i, j], half_widths.iat[i, j]
            cell = "--" if pd.isna(mean) else f"{mean:.{digits}f}"
            if ci and not pd.isna(mean) and np.isfinite(half):
                cell += f"{pm}{half:.{digits}f}"
            text.iat[i, j] = bold.format(cell) if best.iat[i, j] else cell
    if "metric" not in (table.columns.names or []):
        return text
    axis = table.columns.names[0]
    values = list(dict.fromkeys(table.columns.get_level_values(0)))
    return pd.DataFrame(
        {
            f"{axis}={_index_text(v)}": [
                " / ".join(parts) for parts in zip(text[(v, "SR")], text[(v, "TT")], strict=True)
            ]
            for v in values
        },
        index=table.index,
    )


def _decimals(column) -> int:
    """Decimals of a column: SR in 2, times (TT, t_a) in 1 (s)."""
    metric = column[-1] if isinstance(column, tuple) else "t_a"
    return DECIMALS.get(metric, 2)


def markdown(table: pd.DataFrame, ci: bool = True, bold: bool = True, caption: bool = True) -> str:
    """The table in Markdown: index as leading columns, "SR / TT" cells under "<axis>=<value>"
    headers, best cells in bold; ``ci=False`` leaves out the CI half-widths, ``bold=False`` the
    bold marks and ``caption=False`` the caption line."""
    keys = table.index.to_frame(index=False).map(_index_text)
    keys.columns = [str(c) for c in keys.columns]
    text = _cells(table, "**{}**" if bold else "{}", " ± ", ci=ci)
    text = pd.concat([keys, text.reset_index(drop=True)], axis=1)
    align = ["left"] * keys.shape[1] + ["right"] * (text.shape[1] - keys.shape[1])
    body = text.to_markdown(index=False, disable_numparse=True, colalign=align)
    title = table.attrs.get("caption") if caption else None
    return (f"{title}\n\n" if title else "") + body + "\n"


def latex(table: pd.DataFrame) -> str:
    """The table as a booktabs ``tabular``: index as leading columns, "SR / TT" cells under
    "<axis> = <value>" headers, best cells in ``\\textbf``, LaTeX specials escaped."""
    text = _cells(table, "\\textbf{{{}}}", " $\\pm$ ")
    index = list(table.index.names) if table.index.names[0] is not None else [""]
    n_index, n_data = len(index), text.shape[1]
    lines = [f"\\begin{{tabular}}{{{'l' * n_index}{'r' * n_data}}}", "\\toprule"]
    headers = [escape(LABELS.get(str(c), str(c))).replace("=", " = ") for c in text.columns]
    lines += [" & ".join([escape(str(n)) for n in index] + headers) + " \\\\", "\\midrule"]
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
    phases: pd.DataFrame | None = None,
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
    ``episode`` (from :func:`~mtorch.eval.figures.record_episode`) is given. ``phases`` (from
    :func:`~mtorch.eval.training.read_phases`; by default ``curves.attrs["phases"]``) shades
    the training phases on the curves and is written as ``training_phases.csv``. Pages:
    ``summary.md`` (the compact summary and the study's claims, :func:`summary_markdown`, which
    the README embeds) and ``report.md`` (every table and figure, :func:`results_page`, which is
    docs/results.md for the published results).
    """
    out_dir = Path(out_dir)
    if phases is None and curves is not None and curves.attrs.get("phases"):
        # read_curves puts the runs' phases there
        phases = pd.DataFrame(curves.attrs["phases"], columns=PHASE_COLUMNS)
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
        paths += write_training(curves, out_dir, phases)
    if episode is not None:
        paths += figures.trajectories(episode, fig_dir)
        paths += figures.priorities(episode, fig_dir)
        paths += figures.animate(episode, fig_dir)  # a GIF of the episode, when pillow is there
    returns = final_returns(curves) if _has_returns(curves) else None
    paths.append(atomic_write_text(out_dir / "summary.md", summary_markdown(agg, returns)))
    figure_names = {p.name for p in paths if p.parent == fig_dir}
    written = {p.stem: p for p in paths if p.parent == out_dir and p.suffix == ".md"}
    extra = [written[name].read_text() for name in STATS_TABLES if name in written]
    shown = _shown_path(out_dir)
    page = results_page(
        agg,
        returns,
        "figures",
        figure_names,
        extra,
        source=shown,
        link="./",
        command=f"python -m mtorch.eval.report {shown} --folder-only",
    )
    paths.append(atomic_write_text(out_dir / "report.md", page))
    return {str(path.relative_to(out_dir)): path for path in paths}


def write_training(
    curves: pd.DataFrame, out_dir: Path, phases: pd.DataFrame | None = None
) -> list[Path]:
    """The training part of a report, from tidy ``curves`` (and their ``phases``): the curves as
    ``training_curves.csv`` (and ``training_phases.csv``), their figure under ``figures/``, the
    final returns ``training_returns.csv|md`` (claim 4) and ``convergence.csv|md|tex``."""
    out_dir = Path(out_dir)
    paths = [
        atomic_write(out_dir / "training_curves.csv", lambda tmp: curves.to_csv(tmp, index=False))
    ]
    if phases is not None and len(phases):
        paths.append(
            atomic_write(
                out_dir / "training_phases.csv", lambda tmp: phases.to_csv(tmp, index=False)
            )
        )
    paths += figures.training_curves(curves, out_dir / "figures", phases=phases)
    if _has_returns(curves):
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
    flat = convergence(curves)
    if len(flat):
        paths += stats.write_table(out_dir, "convergence", flat, CONVERGENCE_CAPTION)
    return paths


def _aggregate_markdown(agg: pd.DataFrame) -> str:
    """:func:`aggregate`'s frame as Markdown: SR (and its CI) with 3 decimals, times with 1, a
    blank where there is no value (no interval for a scripted method)."""
    note = (
        "Mean and 95% CI half-width (`_ci`, Student t) over training seeds; TT, t_a, wait in s "
        "(wait and switches per robot).\n\n"
    )
    text = agg.copy()
    for metric in _metrics(agg):
        digits = 3 if metric == "SR" else DECIMALS[metric]
        for column in (metric, f"{metric}_ci"):
            text[column] = ["" if pd.isna(v) else f"{v:.{digits}f}" for v in agg[column]]
    text["P"] = [f"{p:g}" for p in agg["P"]]
    text = text.astype(str)
    align = ["left" if c in ("grid", "method") else "right" for c in text.columns]
    return note + text.to_markdown(index=False, disable_numparse=True, colalign=align) + "\n"


def _has_returns(curves: pd.DataFrame | None) -> bool:
    return curves is not None and {"train/R1", "train/R2"} <= set(curves["metric"])


# --------------------------------------------------------------------------------------------
# Pages: the README's summary, the study's claims and docs/results.md, all from the results
# --------------------------------------------------------------------------------------------

STUDY_METHODS = ("ours", "local", "nocom", "nodynamics", "nearest", "one", "nearest_one")
"""The study's methods; handset and eager_handset are ours and stay out of its claims."""
SUMMARY_LEAVES_OUT = ("handset",)
"""Methods the README's summary leaves to docs/results.md (the hand-set action `handset`, which
eager_handset supersedes), to keep it short."""
STATS_TABLES = ("ours_vs_nearest_one", "convergence", "oracle_gap", "paired", "grid_c_scale")
"""The tables of :func:`~mtorch.eval.stats.write_stats` that the results page shows when a
report has them (``<name>.md``)."""
README_BEGIN = "<!-- results:begin -->"
README_END = "<!-- results:end -->"
HEADLINE = Path("outputs", "reference", "ours_mix_ablations")
"""The published folder (relative to the repository) that docs/results.md and the README's
summary are made of: the fair study, every learned method trained and chosen by one recipe."""
REGENERATE = f"python -m mtorch.eval.report {HEADLINE.as_posix()}"
"""The command that regenerates the published report, docs/results.md and the README's summary."""


def is_headline(folder: Path, repo: Path) -> bool:
    """Whether ``folder`` is the repository's :data:`HEADLINE` folder, the docs' source."""
    return Path(folder).resolve() == (Path(repo) / HEADLINE).resolve()


FIGURES = {
    "training_curves.png": "Training curves: R1, R2 and the held-out SR and TT against frames, "
    "each training phase shaded.",
    "sr_tt_vs_m.png": "SR and TT against M (grid A, P = 0.5).",
    "sr_tt_vs_p.png": "SR and TT against P (grid B, N = 6, M = 10).",
    "trajectories.png": "One episode at (N, M) = (6, 10): robot and object paths, and where "
    "each robot sent or listened to priorities.",
    "priorities.png": "Each robot's priorities over the objects at four moments of that episode.",
    "episode.gif": "That episode, animated.",
}


def _cells_of(agg: pd.DataFrame) -> pd.DataFrame:
    """One row per (N, M, P) and method: a cell both grids hold (B's P = 0.5 is A's (6, 10))
    counts once."""
    return agg.drop_duplicates(["N", "M", "P", "method"])


def returns_markdown(returns: pd.DataFrame) -> str:
    """The final training returns (:func:`~mtorch.eval.training.final_returns`) as Markdown:
    "mean ± 95% CI half-width" over seeds ("--" with one seed)."""
    table = pd.DataFrame(
        {
            "method": returns["method"],
            "R1 (95% CI)": [f"{m:.2f} ± {_ci(c)}" for m, c in zip(returns.R1_mean, returns.R1_ci)],
            "R2 (95% CI)": [f"{m:.2f} ± {_ci(c)}" for m, c in zip(returns.R2_mean, returns.R2_ci)],
            "seeds": returns["seeds"].astype(int).astype(str),
        }
    )
    return table.to_markdown(index=False, disable_numparse=True, colalign=["left"] + ["right"] * 3)


def _ci(halfwidth: float) -> str:
    return "--" if pd.isna(halfwidth) else f"{halfwidth:.2f}"


ACTION_WORDS = {"mean": "mean action", "sample": "sampled actions"}
"""How the summary names the ``action`` of the learned rows."""


def _action_words(agg: pd.DataFrame) -> str:
    """How the learned rows of ``agg`` acted, e.g. "sampled actions, Beta concentrations x30";
    seeds and methods at different factors name every factor once ("... x3/x5")."""
    acted = agg.loc[agg["seeds"] > 0, "action"] if "action" in agg else pd.Series(["mean"])
    # a label per row; "sample x10/sample x3" where the seeds of one method differ
    parts = [part.partition(" x") for label in acted.astype(str) for part in label.split("/")]
    kinds = dict.fromkeys(ACTION_WORDS.get(kind, kind) for kind, _, _ in parts)
    scales = sorted({float(scale or 1) for kind, _, scale in parts if kind == "sample"})
    word = " and ".join(kinds)
    if any(scale != 1 for scale in scales):
        word += ", Beta concentrations x" + "/x".join(f"{scale:g}" for scale in scales)
    return word


def _methods_by_seeds(agg: pd.DataFrame) -> dict[int, list[str]]:
    """The learned methods of ``agg`` grouped by their number of training seeds, in order."""
    learned = agg[agg["seeds"] > 0].groupby("method", sort=False)["seeds"].max()
    groups: dict[int, list[str]] = {}
    for method, seeds in learned.items():
        groups.setdefault(int(seeds), []).append(str(method))
    return groups


def _seed_words(agg: pd.DataFrame) -> str:
    """ "3 seeds" — or, where methods have fewer, "3 seeds (nocom_mix, nodynamics_mix: 1)"."""
    groups = _methods_by_seeds(agg)
    most = max(groups, default=0)
    fewer = ["{}: {}".format(", ".join(names), n) for n, names in groups.items() if n < most]
    words = f"{most} seed{'s' if most != 1 else ''}"
    return words + (f" ({'; '.join(fewer)})" if fewer else "")


def _seed_note(agg: pd.DataFrame) -> str:
    """ "; learned methods (mean action) averaged over ours, local: 1 training seed; ours_es:
    3." — how the learned rows acted and the seeds behind each, grouped by their number."""
    groups = _methods_by_seeds(agg)
    if not groups:
        return "."
    parts = [
        f"{', '.join(names)}: {n} training seed{'s' if n > 1 else ''}"
        for n, names in groups.items()
    ]
    return f"; learned methods ({_action_words(agg)}) averaged over " + "; ".join(parts) + "."


def summary_markdown(
    agg: pd.DataFrame, returns: pd.DataFrame | None = None, details: str = "report.md"
) -> str:
    """The compact summary the README embeds: both grids as "SR / TT" means (methods as rows,
    readable at 100 columns) and one line per study claim with its verdict (:func:`claims`).
    ``details`` is the link, relative to where the page lies, to the full page: the folder's
    ``report.md`` beside its ``summary.md``, ``docs/results.md`` from the README."""
    tables = study_tables(agg[~agg["method"].isin(SUMMARY_LEAVES_OUT)])
    trials = int(agg["trials"].max())
    left_out = sorted(set(SUMMARY_LEAVES_OUT) & set(agg["method"]))
    intro = (
        f"SR / TT (s) per cell: SR is the fraction of the {trials} trials solved within the "
        "horizon, TT the mean time to deliver every object over the solved ones"
        + _seed_note(agg)
        + " Confidence intervals, the best cells"
        + (f" and {', '.join(left_out)}" if left_out else "")
        + f": [{details}]({details})."
    )
    lines = [*textwrap.wrap(intro, width=100, break_on_hyphens=False), ""]
    names = {
        "grid_a": "Grid A, scalability (P = 0.5)",
        "grid_b": "Grid B, versatility (N = 6, M = 10)",
    }
    for name, title in names.items():
        if name in tables:
            lines += [
                f"**{title}**",
                "",
                markdown(tables[name], ci=False, bold=False, caption=False),
            ]
    lines += ["**The study's claims against these results**", ""]
    lines += claims(agg, returns, short=True)
    ours = {study: variant for variant, study in stand_ins(set(agg["method"])).items()}
    ours = ours.get("ours", "ours")
    versus = stats.against_reference(agg, ours)
    if len(versus):
        named = "Ours" if ours == "ours" else f"Ours (`{ours}`)"
        title = (
            f"**{named} / Nearest-one per cell** (lost: unsolved trials, all seeds; "
            f"[the measures]({details}))"
        )
        lines += ["", *textwrap.wrap(title, width=100, break_long_words=False), ""]
        text = stats.versus_text(versus)
        lines.append(text.to_markdown(index=False, disable_numparse=True))
    return "\n".join(lines).rstrip() + "\n"


CONVERGENCE_CAPTION = (
    "Convergence at this budget: each method's held-out SR and TT (means over training seeds) at "
    "the last evaluation before the final 30% of its frames and at the end. Still improving: SR "
    "rose by more than 0.02, or held and TT fell by more than 1%; falling: the mirror case; "
    "else flat (converged at this budget)."
)


def _wrap(number: int, text: str) -> list[str]:
    return textwrap.wrap(
        text,
        width=100,
        initial_indent=f"{number}. ",
        subsequent_indent="   ",
        break_on_hyphens=False,
    )


CLAIMS = {
    1: "Nearest and Local lose SR as M and P grow; One, Nearest-one and Ours keep SR = 1.",
    2: "One has the longest TT.",
    3: "Ours has SR = 1 and the lowest TT among the methods with SR = 1 in nearly every cell.",
    4: "In training Ours gets higher R1 and R2 than Local > No-com; No-dynamics is lowest.",
    5: "Ours carries objects in parallel more than Nearest-one (higher t_a).",
}
"""The study's claims (docs/method.md), as :func:`claims` words them."""
SHORT_CLAIMS = {
    1: "Nearest and Local lose SR with M and P; One, Nearest-one, Ours keep SR = 1",
    2: "One is the slowest",
    3: "Ours has SR = 1 and the lowest TT of such methods nearly everywhere",
    4: "Training returns: Ours > Local > No-com > No-dynamics",
    5: "Ours moves objects in parallel more than Nearest-one",
}
"""The same claims in the few words of the README's one-line verdicts."""


LEARNED_NAMES = dict(zip(CLAIM_ORDER, ("Ours", "Local", "No-com", "No-dynamics"), strict=True))
"""The study's learned methods, in claim 4's order, and the names its claims give them."""


def stand_ins(methods: set[str]) -> dict[str, str]:
    """``{variant: study method}`` for the claims where the study's learned methods are absent:
    ``ours_es`` for ``ours`` (the same policy by imitation + ES) where ``ours`` is absent;
    and where none of the four is present, the variants of one recipe suffix
    (``ours_mix``, ``local_mix``, ...: the same structures trained by another recipe)."""
    suffixes = {m.removeprefix("ours_") for m in methods if m.startswith("ours_")}
    if not any(m in methods for m in LEARNED_NAMES) and len(suffixes) == 1:
        (suffix,) = suffixes
        return {f"{m}_{suffix}": m for m in LEARNED_NAMES if f"{m}_{suffix}" in methods}
    return {"ours_es": "ours"} if "ours" not in methods and "ours_es" in methods else {}


def claims(
    agg: pd.DataFrame, returns: pd.DataFrame | None = None, short: bool = False
) -> list[str]:
    """One numbered Markdown item per claim of the study (:data:`CLAIMS`), with a verdict by a
    stated rule and the numbers it rests on, computed from ``agg`` (and ``returns`` for the
    training claim); wrapped at 100 columns, or with ``short`` one line each with the key
    numbers only. Only the study's methods count; a claim whose methods were not evaluated is
    "not measured".

    Rules: 1 holds when Nearest's and Local's SR is lower at M=10 than at M=4 (both N) and at
    P=1 than at P=0, and One, Nearest-one and Ours solve every trial of every cell ("partly"
    when one half holds); 2 counts the cells where One's TT is the longest; 3 counts the cells
    where Ours has SR = 1 and the lowest TT among the study's methods with SR = 1 (confirmed
    from 80% of the cells, partly from 50%); 4 compares the final R1 and R2 means; 5 compares
    t_a at (6, 10, 0.5). Where the study's learned methods are absent, variants of them stand
    in (:func:`stand_ins`), and the claims say which."""
    methods = set(agg["method"]) | (set(returns["method"]) if returns is not None else set())
    standing = stand_ins(methods)
    if standing:
        agg = agg.assign(method=agg["method"].replace(standing))
        if returns is not None:
            returns = returns.assign(method=returns["method"].replace(standing))
    # the study's grids only: grid C (large teams) is ours, beyond the study
    cells = _cells_of(agg[agg["method"].isin(STUDY_METHODS) & agg["grid"].isin(["A", "B"])])
    key = ["N", "M", "P"]
    n_cells = len(cells.drop_duplicates(key))
    present = set(cells["method"])
    found: dict[int, tuple[str, str, str]] = {}  # claim -> (verdict, details, key numbers)

    # 1. Nearest and Local lose SR as M and P grow; One, Nearest-one and Ours keep SR = 1
    if {"nearest", "local", "one", "nearest_one", "ours"} <= present:
        falls, steady = [], []  # steady: where Nearest's or Local's SR does not fall
        for method in ("nearest", "local"):
            mine = cells[cells["method"] == method]
            parts, lines = [], []
            for label, sel, axis in (
                ("N=3, M 4→10", (mine.grid == "A") & (mine.N == 3), "M"),
                ("N=6, M 4→10", (mine.grid == "A") & (mine.N == 6), "M"),
            ):
                lines.append((label, mine[sel].sort_values(axis)))
            lines.append(
                ("P 0→1", agg[(agg.grid == "B") & (agg.method == method)].sort_values("P"))
            )
            for label, line in lines:
                if len(line) > 1:
                    first, last = line.SR.iloc[0], line.SR.iloc[-1]
                    parts.append(f"{first:.2f}→{last:.2f} ({label})")
                    if not last < first:
                        steady.append(f"{method} SR {first:.2f}→{last:.2f} at {label}")
            if parts:
                falls.append(f"{method} SR {', '.join(parts)}")
        keep, full_cells = [], {}
        for method in ("one", "nearest_one", "ours"):
            sr = cells[cells["method"] == method]["SR"]
            full_cells[method] = int(np.isclose(sr, 1.0).sum())
            keep.append(f"{method} solves every trial in {full_cells[method]} of {len(sr)} cells")
            if full_cells[method] < len(sr):
                keep[-1] += f" (lowest {sr.min():.3f})"
        kept = all(np.isclose(cells[cells.method.isin(["one", "nearest_one", "ours"])].SR, 1.0))
        losing = not steady
        verdict = (
            "Confirmed" if losing and kept else "Partly confirmed" if losing or kept else "Refuted"
        )
        found[1] = (
            verdict,
            f"{'; '.join(falls)}; {'; '.join(keep)}",
            "; ".join(
                [f"Ours solves every trial in {full_cells['ours']} of {n_cells} cells"] + steady
            ),
        )

    # 2. One has the longest TT
    if {"one", "nearest_one"} <= present:
        timed = cells.dropna(subset=["TT"])  # a cell where nobody succeeded has no longest TT
        longest = timed.loc[timed.groupby(key)["TT"].idxmax()]
        one_longest = int((longest["method"] == "one").sum())
        verdict = (
            "Confirmed"
            if one_longest == n_cells
            else "Partly confirmed"
            if one_longest
            else "Refuted"
        )
        counted = f"longest in {one_longest} of {n_cells} cells"
        found[2] = (verdict, counted, counted)

    # 3. Ours has SR = 1 and the lowest TT among the methods with SR = 1 in nearly every cell
    if {"ours", "nearest_one"} <= present:
        best = best_cells(cells.assign(grid="all"))
        ours = best[best.method == "ours"]
        wins = int((ours["TT_best"] & np.isclose(ours.SR, 1.0)).sum())
        # a method that solved no trial anywhere has no TT column: put it back, empty
        wide = cells.pivot_table(index=key, columns="method", values="TT").reindex(
            columns=sorted(present)
        )
        faster = int((wide["ours"] < wide["nearest_one"]).sum())
        rate = wins / n_cells if n_cells else 0.0
        verdict = (
            "Confirmed" if rate >= 0.8 else "Partly confirmed" if rate >= 0.5 else "Not reproduced"
        )
        details = (
            f"Ours is the fastest fully successful study method in {wins} of {n_cells} cells, and "
            f"faster than Nearest-one in {faster} of {n_cells}"
        )
        if "eager_handset" in set(agg["method"]):
            wide_all = _cells_of(agg).pivot_table(index=key, columns="method", values="TT")
            wide_all = wide_all.reindex(columns=sorted(set(agg["method"])))
            expert = int((wide_all["ours"] < wide_all["eager_handset"]).sum())
            details += f" (faster than our hand-set rule eager_handset in {expert})"
        found[3] = (
            verdict,
            details,
            f"in {wins} of {n_cells} cells; faster than Nearest-one in {faster}",
        )

    # 4. Training: R1 and R2 of Ours > Local > No-com, No-dynamics lowest
    order = list(CLAIM_ORDER)
    if returns is not None and set(order) <= set(returns["method"]):
        r = returns.set_index("method").loc[order]
        r1 = ", ".join(f"{m} {r.R1_mean[m]:.2f} ± {_ci(r.R1_ci[m])}" for m in order)
        falls = {c: bool((r[f"{c}_mean"].diff().dropna() < 0).all()) for c in ("R1", "R2")}
        ordered = falls["R1"] and falls["R2"]
        overlap = [  # neighbours whose 95% intervals of R1 or R2 overlap
            f"{a} vs {b}"
            for a, b in itertools.pairwise(order)
            if any(
                not r[f"{c}_mean"][a] - r[f"{c}_ci"][a] > r[f"{c}_mean"][b] + r[f"{c}_ci"][b]
                for c in ("R1", "R2")
            )
        ]
        details = f"R1 {r1} (95% CI over seeds); R2 {'in the same order' if falls['R2'] else 'out of order'}"
        if overlap:
            details += f"; 95% intervals overlap for {', '.join(overlap)}"
        elif ordered:
            details += "; every neighbouring pair separated at 95%"
        if "switches" in cells:  # the claim's chattering: switches away from undelivered objects
            switches = cells.groupby("method")["switches"].mean()
            if set(order) <= set(switches.index):
                most = switches[order].idxmax()
                verdict = (
                    "No-dynamics chatters most"
                    if most == "nodynamics"
                    else (f"{most} chatters most, not No-dynamics")
                )
                listed = ", ".join(f"{m} {switches[m]:.2f}" for m in order)
                details += f"; switches per robot (mean over the cells): {listed}: {verdict}"
        else:
            details += "; chattering was not measured"
        found[4] = (
            "Order confirmed" if ordered else "Order not reproduced",
            details,
            "R1 "
            + " > ".join(f"{r.R1_mean[m]:.2f}" for m in order)
            + (f"; 95% CIs overlap: {', '.join(overlap)}" if overlap else ""),
        )

    # 5. Ours carries objects in parallel more than Nearest-one (higher t_a)
    n, m, p = T_A_CELL
    at = cells[(cells.N == n) & (cells.M == m) & np.isclose(cells.P, p)].set_index("method")
    if {"ours", "nearest_one"} <= set(at.index):
        ours, rule = at.loc["ours"], at.loc["nearest_one"]
        ci = f" ± {ours.t_a_ci:.1f}" if np.isfinite(ours.t_a_ci) else ""
        found[5] = (
            "Confirmed" if ours.t_a > rule.t_a else "Refuted",
            (
                f"t_a at (N, M, P) = ({n}, {m}, {p:g}) is {ours.t_a:.1f}{ci} s for Ours against "
                f"{rule.t_a:.1f} s for Nearest-one (the study: 60 s against 49 s)"
            ),
            f"t_a {ours.t_a:.1f} against {rule.t_a:.1f} s; the study: 60 against 49 s",
        )

    out: list[str] = []
    if standing:
        named = ", ".join(f"`{variant}` for {LEARNED_NAMES[m]}" for variant, m in standing.items())
        named = named.replace(" for ", " stands for ", 1)
        out += [*textwrap.wrap(f"Here {named}.", width=100, break_on_hyphens=False), ""]
    for number, claim in (SHORT_CLAIMS if short else CLAIMS).items():
        if number not in found:
            text = f"*{claim}.* Not measured here: the methods it compares are not evaluated."
        elif short:
            verdict, _, numbers = found[number]
            text = f"*{claim}*: **{verdict}** ({numbers})."
        else:
            verdict, details, _ = found[number]
            text = f"*{claim}* **{verdict}**: {details}."
        out += _wrap(number, text.replace("..", "."))
    return out


def results_page(
    agg: pd.DataFrame,
    returns: pd.DataFrame | None,
    figure_dir: str,
    figure_names: set[str] | None = None,
    extra: list[str] | None = None,
    source: str = "outputs/reference",
    link: str = "../outputs/reference/",
    command: str = REGENERATE,
) -> str:
    """The full results page (docs/results.md for the published results, ``report.md`` in a
    report's folder): every study table with its CIs and bold best cells, t_a, the final training
    returns, the ``extra`` Markdown tables (those of :data:`STATS_TABLES` there are), the claims
    and the figures, linked under ``figure_dir`` (those in ``figure_names``; all of
    :data:`FIGURES` if None). It names its results' folder ``source`` (linked as ``link``), the
    ``command`` that regenerates it and how the learned rows acted."""
    tables = study_tables(agg)
    trials = int(agg["trials"].max())
    acted = _action_words(agg)
    acted = f", scored on their {acted}" if acted else ""
    lines = [
        "# Results",
        "",
        f"<!-- generated by `{command}` (mtorch/eval/report.py: results_page); do not edit -->",
        "",
        (
            f"Every number on this page is computed from the results in [`{source}/`]({link}) "
            f"({trials} trials per cell, the same trials for every method; learned methods "
            f"trained with {_seed_words(agg)}{acted}). Learned "
            "methods: mean ± 95% Student t confidence interval over the training seeds. Scripted "
            "methods are deterministic given the trial seeds (One's random draws are seeded). "
            "The same tables as CSV and LaTeX (`tables.tex` compiles on its own) are in that "
            "folder."
        ),
        "",
    ]
    for name in ("grid_a", "grid_b", "t_a"):
        if name in tables:
            lines += [markdown(tables[name])]
    if returns is not None and len(returns):
        lines += [
            (
                "Final training returns: each run's last 10% of logged points, then mean ± 95% "
                "Student t confidence interval over seeds. In an ES phase these are the returns "
                "of the population's trials at the training cell, which run to completion or the "
                "horizon (R1 is the number of objects delivered); they compare across methods "
                "trained the same way."
            ),
            "",
            returns_markdown(returns),
            "",
        ]
    if extra:
        lines += ["## Beyond the study", ""] + [table.rstrip() + "\n" for table in extra]
    lines += ["## The study's claims", ""] + claims(agg, returns) + ["", "## Figures", ""]
    for name, caption in FIGURES.items():
        if figure_names is None or name in figure_names:
            lines += [f"{caption}", "", f"![{caption}]({figure_dir}/{name})", ""]
    return "\n".join(lines).rstrip() + "\n"


# --------------------------------------------------------------------------------------------
# Regenerating a published report, docs/results.md and the README's summary
# --------------------------------------------------------------------------------------------


def _shown_path(folder: Path, start: Path | None = None) -> str:
    """``folder`` as a page names it: relative to ``start`` (the working directory) when inside
    it, else absolute."""
    folder, start = Path(folder).resolve(), Path(start or Path.cwd()).resolve()
    return str(folder.relative_to(start)) if folder.is_relative_to(start) else str(folder)


def read_published(reference: Path) -> tuple[pd.DataFrame, pd.DataFrame | None]:
    """The tidy results and training curves of a published folder (``publish=<dir>``)."""
    reference = Path(reference)
    results = pd.read_csv(reference / "results.csv").astype({"seed": "Int64"})
    path = reference / "training_curves.csv"
    curves = pd.read_csv(path) if path.is_file() else None
    return results, curves


def render_docs(reference: Path, repo: Path) -> dict[Path, str]:
    """What :func:`update_docs` writes: ``docs/results.md`` and the README with its summary
    between :data:`README_BEGIN` and :data:`README_END` replaced, from ``reference``'s results."""
    reference, repo = Path(reference), Path(repo)
    results, curves = read_published(reference)
    agg = aggregate(results)
    returns = final_returns(curves) if _has_returns(curves) else None
    figure_dir = reference / "figures"
    names = {p.name for p in figure_dir.iterdir()} if figure_dir.is_dir() else set()
    relative = os.path.relpath(figure_dir, repo / "docs")
    readme = (repo / "README.md").read_text()
    begin, end = readme.index(README_BEGIN) + len(README_BEGIN), readme.index(README_END)
    summary = summary_markdown(agg, returns, details="docs/results.md")
    extra = [
        (reference / f"{name}.md").read_text()
        for name in STATS_TABLES
        if (reference / f"{name}.md").is_file()
    ]
    return {
        repo / "docs" / "results.md": results_page(
            agg,
            returns,
            relative,
            names,
            extra,
            source=_shown_path(reference, repo),
            link=os.path.relpath(reference, repo / "docs") + "/",
        ),
        repo / "README.md": readme[:begin] + "\n" + summary + readme[end:],
    }


def update_docs(reference: Path, repo: Path) -> list[Path]:
    """Rewrite docs/results.md and the README's summary from the published ``reference``."""
    return [atomic_write_text(path, text) for path, text in render_docs(reference, repo).items()]


def example_episode(
    checkpoint_dir: Path,
    methods: list[str],
    train_seed: int = 0,
    evaluated: Path | None = None,
) -> dict | None:
    """One episode at (N, M) = (6, 10), trial seed 0, of the first of ``methods`` whose actor of
    ``train_seed`` is in ``checkpoint_dir`` (None when none is), for the trajectory and priority
    figures. It acts as the evaluation whose resolved config is ``evaluated`` did: the same run
    checkpoint, the mean action or sampled actions at its concentration scale, drawn from a
    seeded generator."""
    import torch
    from omegaconf import OmegaConf
    from torchrl.envs.utils import set_exploration_type

    from mtorch.config import MethodConfig
    from mtorch.envs import TransportConfig
    from mtorch.eval.evaluate import EXPLORATION
    from mtorch.modules import checkpoint_path, make_policy

    acting = OmegaConf.load(evaluated) if evaluated and evaluated.is_file() else {}
    run_checkpoint = acting.get("run_checkpoint", "best")
    found = [
        m
        for m in methods
        if checkpoint_path(checkpoint_dir, m, train_seed, run_checkpoint).is_file()
    ]
    if not found:
        return None
    method, path = found[0], checkpoint_path(checkpoint_dir, found[0], train_seed, run_checkpoint)
    action, scale = acting.get("action", "mean"), acting.get("concentration_scale")
    config = MethodConfig(**torch.load(path, weights_only=True)["config"]["method"])
    env_cfg = config.env_config(TransportConfig(n_robots=6, n_objects=10, horizon=600))
    policy = make_policy(
        method,
        config,
        env_cfg,
        checkpoint_dir=str(checkpoint_dir),
        train_seed=train_seed,
        concentration_scale=scale,
        run_checkpoint=run_checkpoint,
    )
    acted = ACTION_WORDS[action] + (f" x{scale:g}" if action == "sample" and scale else "")
    with set_exploration_type(EXPLORATION[action]), torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)  # a sampled actor draws from the global generator
        return figures.record_episode(
            env_cfg,
            policy,
            seed=0,
            steps=env_cfg.horizon,
            method=method,
            train_seed=train_seed,
            action=acted,
        )


def regenerate(
    reference: Path, repo: Path, figures_too: bool = True, docs: bool = True
) -> list[Path]:
    """Rewrite a published folder's report (tables, pages and, with ``figures_too``, figures)
    from its own results.csv, training_curves.csv and configs, then, with ``docs``,
    docs/results.md and the README's summary. The published actors and configs are left as
    they are."""
    from mtorch.eval.training import published_phases

    reference = Path(reference)
    results, curves = read_published(reference)
    phases = (
        published_phases(reference / "configs" / "train", curves) if curves is not None else None
    )
    trials_csv = reference / "trials.csv"  # per trial, for the paired statistics
    trials = pd.read_csv(trials_csv).astype({"seed": "Int64"}) if trials_csv.is_file() else None
    written = []
    if figures_too:
        episode = example_episode(
            reference / "checkpoints", ["ours", "ours_es"], 0, reference / "configs" / "eval.yaml"
        )
        written += list(write_report(results, reference, curves, episode, phases, trials).values())
    return written + (update_docs(reference, repo) if docs else [])


def parser():
    """The command line of ``python -m mtorch.eval.report``."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m mtorch.eval.report",
        description="Regenerate a published folder's report from its own results, then "
        "docs/results.md and the README's results summary.",
    )
    parser.add_argument(
        "reference",
        type=Path,
        help=f"a published folder; the docs are made of {HEADLINE.as_posix()}",
    )
    parser.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[2])
    parser.add_argument("--no-figures", action="store_true", help="only the docs and README")
    parser.add_argument(
        "--folder-only",
        action="store_true",
        help="only the folder's own report (any folder with a results.csv), not the docs",
    )
    return parser


def main(argv: list[str] | None = None) -> None:
    """``python -m mtorch.eval.report <published dir> [--no-figures] [--folder-only]``:
    :func:`regenerate`."""
    cli = parser()
    args = cli.parse_args(argv)
    if args.no_figures and args.folder_only:
        cli.error("--no-figures skips the folder's report, --folder-only the docs: one of them")
    if not args.folder_only and not is_headline(args.reference, args.repo):
        cli.error(
            f"{args.reference} is not the folder the docs are made of ({HEADLINE.as_posix()}): "
            "add --folder-only to rewrite its own report"
        )
    written = regenerate(
        args.reference, args.repo, figures_too=not args.no_figures, docs=not args.folder_only
    )
    for path in written:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
