"""Paired statistics of methods evaluated on the same trials, the share of the Nearest-one ->
oracle gap each method closes, and the large-team (grid C) table.

Every method of a cell runs on the same trial seeds (mtorch/eval/evaluate.py), so trial ``t`` of
one method and trial ``t`` of Nearest-one start from the same state: their differences are
paired. The input is ``trials.csv`` (``mtorch-eval per_trial=true``), one row per cell x method x
training seed x trial. Each actor (learned method x training seed) is compared on its own, so
every pair is one trial and the tests are exact about what they pair.

- TT: the mean difference TT_method − TT_reference over the trials both solved, its standard
  error, and the two-sided p-value of the paired t-test.
- SR: the difference SR_method − SR_reference with Newcombe's (1998) interval for paired
  proportions (his method 10: Wilson score intervals of the two marginals, combined with the
  pairs' φ correlation), and the exact McNemar p-value on the discordant trials.

Nothing here needs scipy: Student's t comes from the regularised incomplete beta function
(Numerical Recipes' continued fraction).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from mtorch.io import atomic_write, atomic_write_text

CELL = ["grid", "N", "M", "P"]
REFERENCE = "nearest_one"
"""The method every other is compared with (SPEC §3's strongest scripted baseline)."""
BOUND = "oracle"
"""The reference bound (it knows the masses)."""
REFERENCES = (BOUND,)
"""Methods that tables and figures show as references and never mark best."""
Z_95 = 1.959963984540054
"""Two-sided 95% normal quantile."""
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


# --------------------------------------------------------------------------------------------
# Distributions and tests, on plain numbers
# --------------------------------------------------------------------------------------------


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b), for a, b > 0 and x in [0, 1]."""
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"x={x!r} must be in [0, 1]")
    if x in (0.0, 1.0):
        return x
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    # the continued fraction converges fast for x < (a + 1) / (a + b + 2); use symmetry beyond
    if x > (a + 1.0) / (a + b + 2.0):
        return 1.0 - betainc(b, a, 1.0 - x)
    return math.exp(log_front) * _beta_fraction(a, b, x) / a


def _beta_fraction(a: float, b: float, x: float, iterations: int = 300) -> float:
    """The continued fraction of I_x(a, b), by the modified Lentz method."""
    tiny, eps = 1e-300, 1e-15
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    result = d
    for m in range(1, iterations + 1):
        for numerator in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + numerator * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + numerator / c
            c = c if abs(c) > tiny else tiny
            result *= c * d
        if abs(c * d - 1.0) < eps:
            break
    return result


def t_two_sided_p(t: float, df: float) -> float:
    """P(|T| >= |t|) for Student's t with ``df`` degrees of freedom."""
    if math.isnan(t):
        return math.nan
    if math.isinf(t):
        return 0.0
    return betainc(df / 2.0, 0.5, df / (df + t * t))


def paired_t_test(differences) -> dict[str, float]:
    """Two-sided paired t-test of the mean of ``differences`` against 0.

    Returns ``n``, ``mean``, ``se`` (standard error of the mean), ``t`` and ``p``; with fewer than
    two differences se, t and p are NaN. Identical differences give se = 0 and p = 0 (or p = 1
    when they are all 0).
    """
    d = np.asarray(differences, dtype=float)
    d = d[~np.isnan(d)]
    n = len(d)
    mean = float(d.mean()) if n else math.nan
    if n < 2:
        return {"n": n, "mean": mean, "se": math.nan, "t": math.nan, "p": math.nan}
    se = float(d.std(ddof=1)) / math.sqrt(n)
    if se == 0.0:
        t = 0.0 if mean == 0.0 else math.copysign(math.inf, mean)
    else:
        t = mean / se
    return {"n": n, "mean": mean, "se": se, "t": t, "p": 1.0 if t == 0 else t_two_sided_p(t, n - 1)}


def binomial_two_sided_p(k: int, n: int) -> float:
    """Exact two-sided p-value of ``k`` successes in ``n`` fair coin flips (McNemar's exact
    test on ``n`` discordant pairs, ``k`` of them one way); 1 when ``n`` is 0."""
    if n == 0:
        return 1.0
    k = min(k, n - k)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def wilson(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson's score interval (lower, upper) of a binomial proportion, inside [0, 1]."""
    if trials == 0:
        return math.nan, math.nan
    p, n = successes / trials, trials
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def newcombe_paired(a: int, b: int, c: int, d: int, z: float = Z_95) -> tuple[float, float, float]:
    """Difference p1 − p2 of two paired proportions and Newcombe's (1998) method-10 interval.

    The 2x2 table of pairs: ``a`` both succeed, ``b`` only the first, ``c`` only the second,
    ``d`` neither. Square-and-add of the two Wilson intervals, with the pairs' φ correlation
    (continuity-corrected, as Newcombe's method 10). Returns (difference, lower, upper).
    """
    n = a + b + c + d
    if n == 0:
        return math.nan, math.nan, math.nan
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson(a + b, n, z)
    l2, u2 = wilson(a + c, n, z)
    # φ, the correlation of the pairs, continuity-corrected towards 0 when it is positive
    denominator = (a + b) * (c + d) * (a + c) * (b + d)
    cross = a * d - b * c
    if denominator == 0 or 0 <= cross <= n / 2:
        phi = 0.0
    else:
        phi = (cross - n / 2 if cross > 0 else cross) / math.sqrt(denominator)
    lower = math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    upper = math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return p1 - p2, p1 - p2 - lower, p1 - p2 + upper


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------

PAIRED_COLUMNS = [
    *CELL,
    "method",
    "seed",
    "trials",
    "both_solved",
    "dTT",
    "dTT_se",
    "dTT_p",
    "SR",
    "SR_ref",
    "dSR",
    "dSR_lo",
    "dSR_hi",
    "dSR_p",
]


def paired_table(trials: pd.DataFrame, reference: str = REFERENCE) -> pd.DataFrame:
    """Each method x training seed against ``reference`` on the same trials, per cell.

    ``trials``: the per-trial rows of ``trials.csv`` (cell, method, seed, trial, success,
    completion_time). One row per cell x method x seed (``reference`` itself left out; a learned
    ``reference`` is paired seed by seed, a learned method with the reference run of its own
    training seed): ``trials``
    paired, ``both_solved``; ``dTT`` = mean of TT_method − TT_reference (s) over the trials both
    solved, ``dTT_se`` its standard error, ``dTT_p`` the paired t-test's p-value; ``SR`` and
    ``SR_ref``; ``dSR`` = SR − SR_ref with Newcombe's paired 95% interval ``dSR_lo``..``dSR_hi``
    and McNemar's exact ``dSR_p``. Cells without the reference give no rows.
    """
    rows = []
    for cell, group in trials.groupby(CELL, sort=False):
        refs = group[group["method"] == reference]
        if refs.empty:
            continue
        others = group[group["method"] != reference]
        # how a learned actor acted ("mean" or "sample"), where the trials say
        keys = ["method", "seed", *(["action"] if "action" in group else [])]
        for key, run in others.groupby(keys, sort=False, dropna=False):
            ref = refs
            seed = run["seed"].iloc[0]
            if refs["seed"].notna().any() and pd.notna(seed):  # a learned reference: its seed
                ref = refs[refs["seed"] == seed]
            paired = run.merge(ref.drop_duplicates("trial"), on="trial", suffixes=("", "_ref"))
            mine = paired["success"].astype(bool).to_numpy()
            theirs = paired["success_ref"].astype(bool).to_numpy()
            both = mine & theirs
            diff = paired["completion_time"].to_numpy(float) - paired[
                "completion_time_ref"
            ].to_numpy(float)
            test = paired_t_test(diff[both])
            a, b = int(both.sum()), int((mine & ~theirs).sum())
            c, d = int((~mine & theirs).sum()), int((~mine & ~theirs).sum())
            dsr, lo, hi = newcombe_paired(a, b, c, d)
            rows.append(
                {
                    **dict(zip(CELL, cell, strict=True)),
                    **dict(zip(keys, key, strict=True)),
                    "trials": len(paired),
                    "both_solved": a,
                    "dTT": test["mean"],
                    "dTT_se": test["se"],
                    "dTT_p": test["p"],
                    "SR": mine.mean() if len(mine) else math.nan,
                    "SR_ref": theirs.mean() if len(theirs) else math.nan,
                    "dSR": dsr,
                    "dSR_lo": lo,
                    "dSR_hi": hi,
                    "dSR_p": binomial_two_sided_p(b, b + c),
                }
            )
    columns = PAIRED_COLUMNS[:6] + (["action"] if "action" in trials else []) + PAIRED_COLUMNS[6:]
    return pd.DataFrame(rows, columns=columns).astype({"seed": "Int64"})


def gap_table(results: pd.DataFrame, reference: str = REFERENCE, bound: str = BOUND):
    """Share of the ``reference`` -> ``bound`` gap in TT that each method closes, per cell:
    (TT_reference − TT_method) / (TT_reference − TT_bound), TT the mean over training seeds.

    ``results``: the tidy results (one row per cell x method x seed). Rows: the cells (grid, N,
    M, P) that have both ``reference`` and ``bound``; columns: the other methods, in order of
    appearance. 1 is the bound's TT, 0 Nearest-one's, below 0 slower than Nearest-one; NaN where
    a method solved no trial or the gap is not positive. ``attrs["sr"]``: the same frame of mean
    SR, since TT counts only the solved trials (a method that fails the hard trials looks fast).
    """
    mean = results.groupby([*CELL, "method"], sort=False)[["SR", "TT"]].mean()
    cells = pd.MultiIndex.from_frame(results[CELL].drop_duplicates())  # in order of appearance
    tt = mean["TT"].unstack("method").reindex(cells)
    sr = mean["SR"].unstack("method").reindex(cells)
    methods = [m for m in dict.fromkeys(results["method"]) if m not in (reference, bound)]
    if reference not in tt or bound not in tt or not methods:
        empty = pd.DataFrame(columns=methods, dtype=float)
        empty.attrs["sr"] = empty.copy()
        return empty
    cells = tt[reference].notna() & tt[bound].notna()
    gap = (tt[reference] - tt[bound])[cells]
    gap = gap.where(gap > 0)  # no gap to close: NaN shares
    share = tt.loc[cells, methods].rsub(tt.loc[cells, reference], axis=0).div(gap, axis=0)
    share = share.rename_axis(columns=None)
    share.attrs["sr"] = sr.loc[cells, methods].rename_axis(columns=None)
    return share


def against_reference(
    results: pd.DataFrame, method: str = "ours", reference: str = REFERENCE
) -> pd.DataFrame:
    """``method`` against ``reference`` in every cell of grids A and B (a cell both hold counts
    once), with the measured quantities behind a difference in TT: means over training seeds of
    SR, the trials left unsolved (all seeds), TT and its difference in %, t_a, and the per-robot
    ``wait`` (s at an object that does not move) and ``switches`` (away from undelivered
    objects). ``results`` are mtorch-eval's rows, or the report's means over seeds (with a
    ``seeds`` column). Empty without both methods or without the diagnostics."""
    columns = ["SR", "TT", "t_a", "wait", "switches"]
    rows = results[results["grid"].isin(["A", "B"]) & results["method"].isin([method, reference])]
    if not {method, reference} <= set(rows["method"]) or not set(columns) <= set(rows.columns):
        return pd.DataFrame()
    keys = ["N", "M", "P"]
    rows = rows.drop_duplicates([*keys, "method", *(["seed"] if "seed" in rows else [])])
    seeds = rows["seeds"].clip(lower=1) if "seeds" in rows else 1  # means over seeds: x seeds
    lost = ((1 - rows["SR"]) * rows["trials"] * seeds).round()
    by = [rows[k] for k in (*keys, "method")]
    unsolved = lost.groupby(by, sort=False).sum().unstack("method")
    mean = rows.groupby([*keys, "method"], sort=False)[columns].mean().unstack("method")
    table = pd.DataFrame(
        {
            f"SR {method}": mean[("SR", method)],
            f"SR {reference}": mean[("SR", reference)],
            f"unsolved {method}": unsolved[method].astype(int),
            f"TT {method}": mean[("TT", method)],
            f"TT {reference}": mean[("TT", reference)],
            "dTT (%)": 100 * (mean[("TT", method)] / mean[("TT", reference)] - 1),
            **{
                f"{c} {m}": mean[(c, m)]
                for c in ("t_a", "wait", "switches")
                for m in (method, reference)
            },
        }
    )
    return table.reset_index()


def scale_table(results: pd.DataFrame, grid: str = "C") -> pd.DataFrame:
    """SR, TT (s) and wall time (s) of each method in each cell of ``grid``: means over training
    seeds (``wall_s``: mtorch-eval's time for the whole cell, every method and seed batched
    together; benchmarks/grid_c.py's time for one actor's trials of it; NaN when the results
    predate the column). Rows (N, M, P, method) in order of appearance."""
    rows = results[results["grid"] == grid]
    if "wall_s" not in rows:
        rows = rows.assign(wall_s=math.nan)
    keys = ["N", "M", "P", "method"]
    table = rows.groupby(keys, sort=False)[["SR", "TT", "t_a", "wall_s"]].mean()
    table.insert(0, "seeds", rows.groupby(keys, sort=False)["seed"].count())
    return table


# --------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------


def write_stats(
    results: pd.DataFrame, out_dir: Path, trials: pd.DataFrame | None = None
) -> list[Path]:
    """Write what the inputs allow into ``out_dir``, each as CSV, Markdown and LaTeX:
    ``oracle_gap.*`` (:func:`gap_table`) when ``results`` has the oracle and Nearest-one,
    ``paired.*`` (:func:`paired_table`) when ``trials`` is given and has Nearest-one, and
    ``grid_c_scale.*`` (:func:`scale_table`) when ``results`` has grid C."""
    out_dir = Path(out_dir)
    paths = []
    gap = gap_table(results)
    if len(gap):
        paths += _write(out_dir, "oracle_gap", gap, _gap_text(gap), GAP_CAPTION, index=True)
    if trials is not None and (trials["method"] == REFERENCE).any():
        paired = paired_table(trials)
        if len(paired):
            paths += _write(out_dir, "paired", paired, _paired_text(paired), PAIRED_CAPTION)
    versus = against_reference(results)
    if len(versus):
        paths += _write(out_dir, "ours_vs_nearest_one", versus, versus_text(versus), VERSUS_CAPTION)
    if (results["grid"] == "C").any():
        scale = scale_table(results, "C")
        text = scale.reset_index().astype({"P": float})
        text = text.assign(
            P=text["P"].map("{:g}".format),
            SR=text["SR"].map(_fmt(2)),
            TT=text["TT"].map(_fmt(1)),
            t_a=text["t_a"].map(_fmt(1)),
            wall_s=text["wall_s"].map(_fmt(1)),
        ).rename(columns={"TT": "TT (s)", "t_a": "t_a (s)", "wall_s": "wall (s)"})
        paths += _write(out_dir, "grid_c_scale", scale, text, SCALE_CAPTION, index=True)
    return paths


GAP_CAPTION = (
    "Share of the Nearest-one -> oracle gap in TT that each method closes, "
    "(TT_nearest_one - TT_method) / (TT_nearest_one - TT_oracle): 1 = the oracle's TT, "
    "0 = Nearest-one's, < 0 slower. TT over successful trials, mean over training seeds; "
    "† marks SR < 1 (the unsolved trials are not in its TT)."
)
PAIRED_CAPTION = (
    "Each method against Nearest-one on the same trials. dTT: mean ± standard error of "
    "TT - TT_nearest_one (s) over the trials both solved, p from the paired t-test. "
    "dSR: SR - SR_nearest_one with Newcombe's 95% interval for paired proportions, p from "
    "McNemar's exact test. Learned methods: one row per training seed."
)
VERSUS_CAPTION = (
    "Ours / Nearest-one in each cell of grids A and B, and what is measured behind the "
    "difference: SR and TT (mean over training seeds), lost: the trials Ours left unsolved (all seeds "
    "together), dTT = TT_ours / TT_nearest_one - 1; over the successful trials, t_a (s during "
    "which two or more objects move at once), wait (s a robot spends at its selected object "
    "while that object does not move: waiting for help) and switches (changes of a robot's "
    "selection away from an object still undelivered), per robot."
)


def versus_text(versus: pd.DataFrame) -> pd.DataFrame:
    """:func:`against_reference` compactly: the cell in one column, each measure as one
    "ours/nearest_one" column (SR and switches with 2 decimals, TT and t_a with 1, wait with 0)."""
    method, reference = (c.split(" ", 1)[1] for c in versus.columns[3:5])

    def pair(name: str, digits: int) -> list[str]:
        return [
            "--" if pd.isna(a) and pd.isna(b) else f"{a:.{digits}f}/{b:.{digits}f}"
            for a, b in zip(versus[f"{name} {method}"], versus[f"{name} {reference}"], strict=True)
        ]

    return pd.DataFrame(
        {
            "N, M, P": [f"{n}, {m}, {p:g}" for n, m, p in zip(versus.N, versus.M, versus.P)],
            "SR": pair("SR", 2),
            "lost": versus[f"unsolved {method}"].astype(str),
            "TT (s)": pair("TT", 1),
            "dTT": versus["dTT (%)"].map(lambda v: "--" if pd.isna(v) else f"{v:+.1f}%"),
            "t_a (s)": pair("t_a", 1),
            "wait (s)": pair("wait", 0),
            "switches": pair("switches", 2),
        }
    )


SCALE_CAPTION = (
    "Grid C, large teams (actors trained at N=3, M=6): SR, TT (s, successful trials) and t_a, "
    "mean over training seeds, and the wall time (s) of the cell: all its methods and seeds "
    "evaluated together in one batched mtorch-eval run (the same for every row of a cell)."
)


def _fmt(digits: int):
    return lambda v: "--" if pd.isna(v) else f"{v:.{digits}f}"


def _p(value: float) -> str:
    if pd.isna(value):
        return "--"
    return "<1e-4" if value < 1e-4 else f"{value:.2g}"


def _gap_text(gap: pd.DataFrame) -> pd.DataFrame:
    sr = gap.attrs["sr"]
    text = gap.map(_fmt(2)).astype(object)
    short = sr.lt(1.0 - 1e-9) & sr.notna()
    text = text.where(~short, text + "†")
    keys = gap.index.to_frame(index=False)
    keys["P"] = keys["P"].map("{:g}".format)
    return pd.concat([keys, text.reset_index(drop=True)], axis=1)


def _paired_text(paired: pd.DataFrame) -> pd.DataFrame:
    def plus_minus(mean, se):
        if pd.isna(mean):
            return "--"
        return f"{mean:+.1f}" + ("" if pd.isna(se) else f" ± {se:.1f}")

    def interval(d, lo, hi):
        return "--" if pd.isna(d) else f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}]"

    return pd.DataFrame(
        {
            **{k: paired[k] for k in ("grid", "N", "M")},
            "P": paired["P"].map("{:g}".format),
            "method": paired["method"],
            "seed": paired["seed"].astype("string").fillna(""),
            "both solved": paired["both_solved"].astype(str) + "/" + paired["trials"].astype(str),
            "dTT (s)": [plus_minus(m, s) for m, s in zip(paired.dTT, paired.dTT_se, strict=True)],
            "p (TT)": paired["dTT_p"].map(_p),
            "dSR [95% CI]": [
                interval(*v) for v in zip(paired.dSR, paired.dSR_lo, paired.dSR_hi, strict=True)
            ],
            "p (SR)": paired["dSR_p"].map(_p),
        }
    )


def write_table(out_dir: Path, name: str, table: pd.DataFrame, caption: str) -> list[Path]:
    """A plain table as ``<name>.csv|md|tex`` with ``caption``: floats with 3 significant
    decimals at most, frames as integers."""
    text = table.copy()
    for column in text.columns:
        if pd.api.types.is_float_dtype(text[column]):
            digits = 0 if "frames" in column else 1 if column.startswith("TT") else 3
            text[column] = text[column].map(
                lambda v, d=digits: "--" if pd.isna(v) else f"{v:.{d}f}"
            )
    return _write(out_dir, name, table, text.astype(str), caption)


def _write(
    out_dir: Path,
    name: str,
    numbers: pd.DataFrame,
    text: pd.DataFrame,
    caption: str,
    index: bool = False,
) -> list[Path]:
    """``<name>.csv`` (plain numbers), ``<name>.md`` (caption, then ``text``) and ``<name>.tex``
    (``text`` as a booktabs tabular, LaTeX specials escaped)."""
    body = text.to_markdown(index=False, disable_numparse=True)
    tex = text.rename(columns=_escape).map(lambda v: _escape(str(v)))
    tabular = tex.to_latex(index=False, escape=False, column_format="l" * text.shape[1])
    return [
        atomic_write(
            out_dir / f"{name}.csv",
            lambda tmp: numbers.to_csv(tmp, index=index, float_format="%.6g"),
        ),
        atomic_write_text(out_dir / f"{name}.md", f"{caption}\n\n{body}\n"),
        atomic_write_text(out_dir / f"{name}.tex", tabular.replace("±", "$\\pm$")),
    ]


_LATEX_SPECIALS = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#"}
_LATEX_SPECIALS |= {"_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}"}
_LATEX_SPECIALS |= {"†": r"$^\dagger$", "<": r"$<$"}


def _escape(text: str) -> str:
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in str(text))
