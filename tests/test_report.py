"""Report layer: aggregation over seeds, the study's tables and their bold cells, the written
CSV/Markdown/LaTeX, and the figures from synthetic results, curves and real recorded episodes."""

from __future__ import annotations

import math
import re
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest

from mtorch.config import MethodConfig
from mtorch.envs.transport import TransportConfig
from mtorch.eval import figures, report
from mtorch.modules.scripted import HandsetPolicy, NearestOnePolicy

T1 = 12.706  # two-sided 95% Student t quantile, 1 degree of freedom (two seeds)
CI_OF_1_AND_09 = T1 * math.sqrt(0.005) / math.sqrt(2)  # std(ddof=1) of (1.0, 0.9) is √0.005
EPISODE_CFG = TransportConfig(n_robots=3, n_objects=3, horizon=40)


def _rows(grid, n, m, p, cell):
    """Tidy rows of one cell; ``cell`` maps method -> list of (SR, TT, t_a), one per seed (a
    single tuple with seed NA for a scripted method)."""
    rows = []
    for method, runs in cell.items():
        seeds = [None] if method in ("nearest", "nearest_one") else range(len(runs))
        for seed, (sr, tt, t_a) in zip(seeds, runs, strict=True):
            rows.append(
                {
                    "grid": grid,
                    "N": n,
                    "M": m,
                    "P": p,
                    "method": method,
                    "seed": seed,
                    "trials": 10,
                    "SR": sr,
                    "TT": tt,
                    "t_a": t_a,
                }
            )
    return rows


@pytest.fixture(scope="module")
def results() -> pd.DataFrame:
    """2 grids, 2 learned methods x 2 seeds, 2 scripted methods."""
    rows = []
    # (3, 4): ours and nearest_one both SR 1, nearest_one faster; nearest faster still, SR < 1
    rows += _rows(
        "A",
        3,
        4,
        0.5,
        {
            "ours": [(1.0, 80.0, 30.0), (1.0, 90.0, 40.0)],
            "local": [(1.0, 60.0, 20.0), (0.9, 62.0, 22.0)],
            "nearest": [(0.7, 50.0, 10.0)],
            "nearest_one": [(1.0, 70.0, 25.0)],
        },
    )
    # (3, 6): only ours has SR 1 and it is the slowest; nobody else's TT may be bold
    rows += _rows(
        "A",
        3,
        6,
        0.5,
        {
            "ours": [(1.0, 100.0, 30.0), (1.0, 110.0, 30.0)],
            "local": [(0.5, 60.0, 20.0), (0.6, math.nan, 22.0)],
            "nearest": [(0.4, 50.0, 10.0)],
            "nearest_one": [(0.98, 70.0, 25.0)],
        },
    )
    # grid B, P = 0: nobody has SR 1, so the fastest of all gets the bold TT
    rows += _rows(
        "B",
        6,
        10,
        0.0,
        {
            "ours": [(0.9, 90.0, 60.0), (0.8, 95.0, 61.0)],
            "local": [(0.8, 85.0, 50.0), (0.8, 86.0, 51.0)],
            "nearest": [(0.2, 40.0, 5.0)],
            "nearest_one": [(0.95, 75.0, 49.0)],
        },
    )
    rows += _rows(
        "B",
        6,
        10,
        0.5,
        {
            "ours": [(1.0, 120.0, 60.0), (1.0, 130.0, 62.0)],
            "local": [(0.8, 85.0, 50.0), (0.8, 86.0, 51.0)],
            "nearest": [(0.2, 40.0, 5.0)],
            "nearest_one": [(1.0, 110.0, 49.0)],
        },
    )
    return pd.DataFrame(
        rows, columns=["grid", "N", "M", "P", "method", "seed", "trials", "SR", "TT", "t_a"]
    ).astype({"seed": "Int64"})


@pytest.fixture(scope="module")
def agg(results) -> pd.DataFrame:
    return report.aggregate(results)


def _row(agg, grid, m, p, method) -> pd.Series:
    hit = agg[(agg.grid == grid) & (agg.M == m) & (agg.P == p) & (agg.method == method)]
    assert len(hit) == 1
    return hit.iloc[0]


def test_t_quantiles():
    assert report.t_quantile(1) == T1 and report.t_quantile(2) == 4.303
    assert report.t_quantile(30) == 2.042 and report.t_quantile(31) == 1.96
    assert math.isnan(report.ci_halfwidth(pd.Series([3.0])))


def test_aggregate_mean_and_ci_by_hand(results, agg):
    assert len(agg) == 16  # 4 cells x 4 methods
    assert list(agg.method[:4]) == ["ours", "local", "nearest", "nearest_one"]  # results order
    local = _row(agg, "A", 4, 0.5, "local")
    assert local.seeds == 2 and local.trials == 10
    assert local.SR == pytest.approx(0.95) and local.SR_ci == pytest.approx(CI_OF_1_AND_09)
    assert local.TT == pytest.approx(61.0)
    assert local.TT_ci == pytest.approx(T1 * np.std([60.0, 62.0], ddof=1) / math.sqrt(2))
    ours = _row(agg, "A", 4, 0.5, "ours")
    assert ours.SR == 1.0 and ours.SR_ci == 0.0 and ours.t_a == pytest.approx(35.0)
    # a seed with no successful trial (TT NaN) is left out: one value, no interval
    lone = _row(agg, "A", 6, 0.5, "local")
    assert lone.TT == 60.0 and math.isnan(lone.TT_ci) and not math.isnan(lone.SR_ci)
    # scripted methods pass through with no interval
    nearest = _row(agg, "B", 10, 0.0, "nearest")
    assert nearest.seeds == 0 and (nearest.SR, nearest.TT, nearest.t_a) == (0.2, 40.0, 5.0)
    assert math.isnan(nearest.SR_ci) and math.isnan(nearest.TT_ci)


def test_study_tables_layout_and_bold(agg):
    tables = report.study_tables(agg)
    assert set(tables) == {"grid_a", "grid_b", "t_a"}
    a, b = tables["grid_a"], tables["grid_b"]
    assert list(a.index) == [(3, 4), (3, 6)] and list(b.index) == [0.0, 0.5]
    assert list(a.columns.get_level_values(0)[::2]) == ["ours", "local", "nearest", "nearest_one"]
    assert a.loc[(3, 4), ("local", "SR")] == pytest.approx(0.95)
    assert a.attrs["ci"].loc[(3, 4), ("local", "SR")] == pytest.approx(CI_OF_1_AND_09)

    def bold(table, row, metric):
        flags = table.attrs["bold"].loc[row].xs(metric, level="metric")
        return sorted(flags[flags].index)

    # highest SR (ties all bold); fastest among SR = 1, not nearest's faster TT at SR 0.7
    assert bold(a, (3, 4), "SR") == ["nearest_one", "ours"]
    assert bold(a, (3, 4), "TT") == ["nearest_one"]
    # the only fully successful method is the slowest: it still gets the bold TT
    assert bold(a, (3, 6), "SR") == ["ours"] and bold(a, (3, 6), "TT") == ["ours"]
    # nobody fully successful: fall back to the fastest of all
    assert bold(b, 0.0, "SR") == ["nearest_one"] and bold(b, 0.0, "TT") == ["nearest"]
    assert bold(b, 0.5, "TT") == ["nearest_one"]


def test_t_a_table_uses_the_study_cell_else_every_cell(agg):
    t_a = report.study_tables(agg)["t_a"]
    assert list(t_a.index) == ["ours", "local", "nearest", "nearest_one"]
    assert list(t_a.columns) == ["N=6, M=10, P=0.5"]
    assert t_a.loc["ours"].iloc[0] == pytest.approx(61.0)
    tiny = report.study_tables(agg[agg.grid == "A"])["t_a"]  # no (6, 10, 0.5): every cell
    assert list(tiny.columns) == ["N=3, M=4, P=0.5", "N=3, M=6, P=0.5"]
    assert tiny.loc["nearest", "N=3, M=6, P=0.5"] == 10.0


def _unescaped(text: str, char: str) -> int:
    return len(re.findall(rf"(?<!\\){re.escape(char)}", text))


def _check_tabular(tex: str, table: pd.DataFrame) -> None:
    """Balanced environments, booktabs rules, one data row per table row, escaped names."""
    stack = []
    for kind, env in re.findall(r"\\(begin|end)\{(\w+)\}", tex):
        if kind == "begin":
            stack.append(env)
        else:
            assert stack and stack.pop() == env, f"unbalanced \\end{{{env}}}"
    assert not stack, f"unclosed {stack}"
    for rule in ("\\toprule", "\\midrule", "\\bottomrule"):
        assert tex.count(rule) == 1
    body = tex.split("\\midrule")[1].split("\\bottomrule")[0].strip().splitlines()
    assert len(body) == len(table)
    columns = table.index.nlevels + table.shape[1]
    assert all(_unescaped(line, "&") == columns - 1 and line.endswith("\\\\") for line in body)
    assert "nearest\\_one" in tex and _unescaped(tex.replace("$\\pm$", ""), "_") == 0


def test_written_tables(agg, tmp_path):
    tables = report.study_tables(agg)
    paths = report.write_tables(tables, tmp_path)
    names = {p.name for p in paths}
    assert names == {f"{t}.{ext}" for t in tables for ext in ("csv", "md", "tex")} | {"tables.tex"}
    for name, table in tables.items():
        _check_tabular((tmp_path / f"{name}.tex").read_text(), table)
    tex_a = (tmp_path / "grid_a.tex").read_text()
    assert "\\textbf{70.0}" in tex_a and "\\textbf{50.0}" not in tex_a
    assert "0.95 $\\pm$ 0.64" in tex_a
    md_a = (tmp_path / "grid_a.md").read_text()
    assert "0.95 ± 0.64" in md_a and "**70.0**" in md_a and "**50.0**" not in md_a
    csv_a = pd.read_csv(tmp_path / "grid_a.csv", index_col=[0, 1])
    assert csv_a.loc[(3, 4), "local SR"] == pytest.approx(0.95)
    assert csv_a.loc[(3, 4), "local SR ci"] == pytest.approx(CI_OF_1_AND_09, rel=1e-5)
    document = (tmp_path / "tables.tex").read_text()
    assert document.startswith("\\documentclass{article}") and "\\usepackage{booktabs}" in document
    assert document.count("\\begin{tabular}") == len(tables)
    assert document.rstrip().endswith("\\end{document}")


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex is not installed")
def test_tables_tex_compiles(agg, tmp_path):
    report.write_tables(report.study_tables(agg), tmp_path)
    run = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, run.stdout[-2000:]
    assert (tmp_path / "tables.pdf").stat().st_size > 1000


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def handset_episode() -> dict:
    cfg = MethodConfig(policy="handset").env_config(EPISODE_CFG)
    return figures.record_episode(cfg, HandsetPolicy(cfg.n_neighbours), seed=0, steps=100)


@pytest.fixture(scope="module")
def nearest_one_episode() -> dict:
    cfg = MethodConfig(policy="nearest_one").env_config(EPISODE_CFG)
    return figures.record_episode(cfg, NearestOnePolicy(1.0), seed=1, steps=100)


def _curves() -> pd.DataFrame:
    """2 methods x 2 seeds, every seed logged on its own frames grid."""
    rows = []
    for k, method in enumerate(["ours", "local"]):
        for seed in range(2):
            for frames in range(0, 10_000 + 2_000 * seed, 700 + 300 * seed + 100 * k):
                for metric in ("train/R1", "train/R2", "eval/SR"):
                    rows.append(
                        {
                            "method": method,
                            "seed": seed,
                            "metric": metric,
                            "frames": frames,
                            "value": math.log1p(frames) + seed,
                        }
                    )
    return pd.DataFrame(rows)


@pytest.mark.parametrize("name", ["handset_episode", "nearest_one_episode"])
def test_record_episode_shapes(name, request):
    episode = request.getfixturevalue(name)
    steps = len(episode["robot_pos"]) - 1
    n, m = EPISODE_CFG.n_robots, EPISODE_CFG.n_objects
    assert 1 <= steps <= EPISODE_CFG.horizon  # stopped when done, at the latest at the horizon
    assert episode["robot_pos"].shape == (steps + 1, n, 2)
    assert episode["object_pos"].shape == (steps + 1, m, 2)
    assert episode["goals"].shape == (m, 2) and episode["mass"].shape == (m,)
    assert episode["delivered"].shape == (steps + 1, m) and episode["phi"].shape == (
        steps + 1,
        n,
        m,
    )
    for key in ("selection", "sends", "listens"):
        assert episode[key].shape == (steps + 1, n)
    assert episode["sends"].dtype == bool and episode["dt"] == EPISODE_CFG.period
    if name == "handset_episode":  # priority mode: robots talk; select mode: never
        assert episode["sends"].any() and episode["listens"].any() and episode["phi"].max() > 0
    else:
        assert not episode["sends"].any() and not episode["listens"].any()
        assert episode["delivered"][-1].any()


def _assert_figures(paths, names):
    for name in names:
        for ext, size in (("png", 10_000), ("pdf", 5_000)):
            path = next(p for p in paths if p.name == f"{name}.{ext}")
            assert path.stat().st_size > size, path


def test_write_report_writes_tables_and_figures(results, handset_episode, tmp_path):
    written = report.write_report(results, tmp_path, curves=_curves(), episode=handset_episode)
    for name in (
        "results.csv",
        "aggregate.csv",
        "aggregate.md",
        "grid_a.tex",
        "grid_b.md",
        "t_a.csv",
        "tables.tex",
    ):
        assert written[name].is_file(), name
    assert pd.read_csv(written["results.csv"]).shape == results.shape
    _assert_figures(
        list(written.values()),
        ["sr_tt_vs_m", "sr_tt_vs_p", "training_curves", "trajectories", "priorities"],
    )
    assert not list(tmp_path.rglob("*.tmp"))  # atomic writes leave no temporary behind


def test_figures_without_optional_inputs(results, nearest_one_episode, tmp_path):
    written = report.write_report(results[results.grid == "A"], tmp_path)
    assert "figures/sr_tt_vs_m.png" in written and "figures/sr_tt_vs_p.png" not in written
    assert "figures/training_curves.png" not in written
    paths = figures.trajectories(nearest_one_episode, tmp_path, name="nearest_one")
    paths += figures.priorities(nearest_one_episode, tmp_path, times=[0, 5])
    _assert_figures(paths, ["nearest_one", "priorities"])


def test_curves_aligned_on_a_common_grid(tmp_path):
    curves = _curves()
    runs = curves[(curves.method == "ours") & (curves.metric == "train/R1")]
    frames, values = figures.aligned_seeds(runs, points=50, smooth=1)
    assert frames[0] == 0 and frames[-1] == runs.frames.max() and values.shape == (2, 50)
    seed0 = runs[runs.seed == 0]
    inside = frames <= seed0.frames.max()
    assert np.allclose(values[0, inside], np.interp(frames[inside], seed0.frames, seed0.value))
    assert np.isnan(values[0, ~inside]).all() and not np.isnan(values[1]).any()
    single = curves[curves.seed == 0]  # one seed per method still draws
    _assert_figures(figures.training_curves(single, tmp_path), ["training_curves"])


def test_animation_gif(handset_episode, tmp_path):
    pytest.importorskip("PIL")
    (gif,) = figures.animate(handset_episode, tmp_path, max_frames=4)
    assert gif.name == "episode.gif" and gif.read_bytes()[:3] == b"GIF"
