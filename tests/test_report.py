"""Report layer: aggregation over seeds, the study's tables and their bold cells, the written
CSV/Markdown/LaTeX, and the figures from synthetic results, curves and real recorded episodes."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mtorch.config import MethodConfig
from mtorch.envs.transport import TransportConfig
from mtorch.eval import figures, report
from mtorch.eval.training import final_returns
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
    methods = ["ours", "local", "nearest", "nearest_one"]
    # methods as rows (under N for grid A), one (value, SR|TT) column pair per cell
    assert list(a.index) == [(3, m) for m in methods] and list(b.index) == methods
    assert list(a.columns) == [(4, "SR"), (4, "TT"), (6, "SR"), (6, "TT")]
    assert list(b.columns.get_level_values(0)[::2]) == [0.0, 0.5]
    assert a.loc[(3, "local"), (4, "SR")] == pytest.approx(0.95)
    assert a.attrs["ci"].loc[(3, "local"), (4, "SR")] == pytest.approx(CI_OF_1_AND_09)

    def bold(table, column, metric):
        flags = table.attrs["bold"][(column, metric)]
        return sorted(key[-1] if isinstance(key, tuple) else key for key in flags[flags].index)

    # highest SR (ties all bold); fastest among SR = 1, not nearest's faster TT at SR 0.7
    assert bold(a, 4, "SR") == ["nearest_one", "ours"]
    assert bold(a, 4, "TT") == ["nearest_one"]
    # the only fully successful method is the slowest: it still gets the bold TT
    assert bold(a, 6, "SR") == ["ours"] and bold(a, 6, "TT") == ["ours"]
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
    pairs = "metric" in (table.columns.names or [])  # (value, SR|TT) pairs print as one cell
    columns = table.index.nlevels + table.shape[1] // (2 if pairs else 1)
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
    assert "\\textbf{1.00} / \\textbf{70.0}" in tex_a and "\\textbf{50.0}" not in tex_a
    assert "0.95 $\\pm$ 0.64 / 61.0 $\\pm$ 12.7" in tex_a and "M = 4 & M = 6" in tex_a
    md_a = (tmp_path / "grid_a.md").read_text()
    assert "0.95 ± 0.64 / 61.0 ± 12.7" in md_a and "**70.0**" in md_a and "**50.0**" not in md_a
    assert "0.70 / 50.0" in md_a  # a scripted method: no interval
    assert max(len(line) for line in md_a.splitlines()[2:]) < 130  # 2 cells: not 20 columns
    csv_a = pd.read_csv(tmp_path / "grid_a.csv", index_col=[0, 1])
    assert csv_a.loc[(3, "local"), "M=4 SR"] == pytest.approx(0.95)
    assert csv_a.loc[(3, "local"), "M=4 SR ci"] == pytest.approx(CI_OF_1_AND_09, rel=1e-5)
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
    for page in ("summary.md", "report.md"):  # the folder's pages link within the folder
        for target in re.findall(r"\]\(([^)#]+)", written[page].read_text()):
            assert (tmp_path / target).exists(), (page, target)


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


# --------------------------------------------------------------------------------------------
# Intervals, phases, titles, printed results
# --------------------------------------------------------------------------------------------


def test_wilson_interval_by_hand_and_inside_unit_interval():
    low, high = figures.wilson(np.array([7, 10, 0]), np.array([10, 10, 10]))
    # 7 of 10: the textbook Wilson 95% interval (0.3968, 0.8922)
    assert low[0] == pytest.approx(0.3968, abs=1e-4) and high[0] == pytest.approx(0.8922, abs=1e-4)
    assert high[1] == 1.0 and 0.6 < low[1] < 1.0  # 10 of 10: not empty, not above 1
    assert low[2] == 0.0 and 0.0 < high[2] < 0.4


def test_sr_error_bars_stay_in_unit_interval(agg):
    error = figures.sr_error(agg)  # [2, rows]: below and above the mean
    low, high = agg["SR"] - error[0], agg["SR"] + error[1]
    assert (error >= 0).all() and (low >= 0).all() and (high <= 1 + 1e-12).all()
    local = agg.index[(agg.grid == "A") & (agg.M == 4) & (agg.method == "local")][0]
    assert high[local] == 1.0  # 0.95 ± 0.64 clipped at 1
    nearest = agg.index[(agg.grid == "A") & (agg.M == 4) & (agg.method == "nearest")][0]
    wl, wh = figures.wilson(np.array([7]), np.array([10]))
    assert (low[nearest], high[nearest]) == pytest.approx((wl[0], wh[0]))


def _run_tree(root, warm_frames=500, rl_frames=0, es=True):
    """A fake run folder of method ours, seed 0: config, logged R1 and, with an RL phase, the
    RL marker train/sigma."""
    from omegaconf import OmegaConf

    run = root / "ours" / "seed0"
    (run / "train" / "scalars" / "train").mkdir(parents=True)
    (run / ".hydra").mkdir()
    algo = {
        "warm_start": "eager_handset" if warm_frames else "none",
        "warm_start_frames": warm_frames,
        "total_frames": rl_frames,
        "es_iterations": 3 if es else 0,
    }
    OmegaConf.save({"algo": algo, "seed": 0}, run / ".hydra" / "config.yaml")
    last = rl_frames + (3000 if es else 0)
    frames = np.linspace(max(rl_frames, 1) / 2 if rl_frames else 1000, last, 4).astype(int)
    (run / "train" / "scalars" / "train" / "R1.csv").write_text(
        "".join(f"{f},{i}\n" for i, f in enumerate(frames))
    )
    if rl_frames:
        (run / "train" / "scalars" / "train" / "sigma.csv").write_text(
            f"100,0.3\n{rl_frames},0.1\n"
        )
    return run


def test_phases_from_a_run_tree(tmp_path):
    from mtorch.eval.training import read_curves, read_phases

    _run_tree(tmp_path / "a", warm_frames=500, rl_frames=2000)
    phases = read_phases(tmp_path / "a").set_index("phase")
    warm = "warm start (clone of eager_handset)"
    assert list(phases.index) == [warm, "MADDPG", "ES"]
    assert (phases.loc[warm, "start"], phases.loc[warm, "end"]) == (0, 500)
    assert (phases.loc["MADDPG", "start"], phases.loc["MADDPG", "end"]) == (500, 2500)
    assert (phases.loc["ES", "start"], phases.loc["ES", "end"]) == (2500, 500 + 5000)
    _run_tree(tmp_path / "b", warm_frames=0, rl_frames=2000, es=False)
    assert list(read_phases(tmp_path / "b").phase) == ["MADDPG"]
    # train.py's layout: <algo>/<method>/seed<k>/config.yaml; two algorithms' runs stay apart
    for algo in ("es", "maddpg"):
        run = _run_tree(tmp_path / "c" / algo)
        (run / ".hydra" / "config.yaml").rename(run / "config.yaml")
    curves = read_curves(tmp_path / "c")
    assert set(curves.method) == {"ours (es)", "ours (maddpg)"}
    assert set(read_phases(tmp_path / "c").method) == {"ours (es)", "ours (maddpg)"}
    # the curves, shifted by the warm start, start at frame 0 with the phases shaded
    curves = read_curves(tmp_path / "a")
    _assert_figures(
        figures.training_curves(curves, tmp_path, phases=read_phases(tmp_path / "a")),
        ["training_curves"],
    )
    # read_curves hands the phases to write_report, which writes them
    assert pd.DataFrame(curves.attrs["phases"]).equals(read_phases(tmp_path / "a"))


def test_published_phases_read_the_configs():
    from mtorch.eval.training import published_phases

    curves = pd.read_csv(REFERENCE / "training_curves.csv")
    phases = published_phases(REFERENCE / "configs" / "train", curves)
    assert set(phases.method) == set(curves.method)
    ours = phases[(phases.method == "ours") & (phases.seed == 0)].set_index("phase")
    last = curves[(curves.method == "ours") & (curves.seed == 0)].frames.max()
    assert list(ours.index) == ["MAPPO"]  # from scratch: no warm start, no ES
    assert ours.loc["MAPPO", "start"] == 0 and ours.loc["MAPPO", "end"] == last


def test_episode_titles_name_method_cell_and_seed(handset_episode):
    assert figures.episode_title(handset_episode) == "policy, N=3, M=3, P=0.5, trial seed 0"
    titled = {**handset_episode, "method": "ours", "train_seed": 2}
    assert figures.episode_title(titled) == "ours (training seed 2), N=3, M=3, P=0.5, trial seed 0"


def test_printed_results_blank_seed_and_one_decimal(results, tmp_path):
    from mtorch.eval.tables import write_results

    paths = write_results(results, tmp_path)
    md, tex = paths["md"].read_text(), paths["tex"].read_text()
    assert "<NA>" not in md and "nan" not in md.lower() and "<NA>" not in tex
    lines = [line for line in md.splitlines() if "| nearest " in line]
    assert lines and all(line.split("|")[6].strip() == "" for line in lines)  # seed column
    assert " 80.0 |" in md and " 62.0 |" in md  # TT with one decimal
    row = next(line for line in md.splitlines() if "| local " in line and "0.60" in line)
    assert row.split("|")[9].strip() == ""  # no successful trial: no TT


def test_claims_survive_a_method_that_solved_nothing(results):
    failed = results.copy()
    ours = failed["method"] == "ours"
    failed.loc[ours, "SR"], failed.loc[ours, "TT"] = 0.0, math.nan
    third = " ".join(" ".join(report.claims(report.aggregate(failed))).split()).split("3. ")[1]
    assert "in 0 of 4 cells" in third and "faster than Nearest-one in 0 of 4" in third


def test_claims_follow_the_numbers(agg):
    # words joined again across the 100-column wrap
    items = " ".join("\n".join(report.claims(agg)).replace("\n   ", " ").split(" ")).split("\n2. ")
    assert items[0].startswith("1. ") and all(
        len(line) <= 100 for line in "\n".join(report.claims(agg)).splitlines()
    )
    # (6, 10, 0.5): ours' t_a (61.0) is above nearest_one's (49.0): claim 5 holds
    fifth = items[1].split("\n5. ")[1]
    assert "**Confirmed**" in fifth and "61.0" in fifth and "49.0" in fifth
    # neither One nor Local's training returns are in these results: not measured
    assert "Not measured here" in items[1].split("\n3. ")[0]
    assert "Not measured here" in items[1].split("\n4. ")[1].split("\n5. ")[0]
    # claim 3: ours is fully successful and fastest among those in none of the 4 cells
    assert "**Not reproduced**" in items[1].split("\n3. ")[1] and "in 1 of 4 cells" in items[1]


# --------------------------------------------------------------------------------------------
# The published numbers in README and docs are the ones the headline folder gives
# --------------------------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "outputs" / "reference"  # the study's single-cell protocol
HEADLINE = REPO / report.HEADLINE  # what README and docs/results.md are made of


def test_readme_and_docs_match_the_published_results():
    """README's summary (between the markers) and docs/results.md are what the report code makes
    of the headline folder (report.HEADLINE); after publishing, `report.REGENERATE` rewrites
    them."""
    for path, text in report.render_docs(HEADLINE, REPO).items():
        assert path.read_text() == text, (
            f"{path.relative_to(REPO)} is not what {report.HEADLINE} gives: run "
            f"`{report.REGENERATE}`"
        )


@pytest.mark.parametrize("folder", [REFERENCE, HEADLINE], ids=["reference", "headline"])
def test_summary_is_readable_at_100_columns(folder):
    results, _ = report.read_published(folder)
    summary = report.summary_markdown(report.aggregate(results))
    assert max(len(line) for line in summary.splitlines()) <= 100
    assert "**Grid A" in summary and "**Grid B" in summary
    assert "| ours" in summary and " / " in summary


def test_only_the_headline_folder_rewrites_the_docs(tmp_path, capsys):
    """Any other folder's report leaves README and docs/results.md alone unless asked for
    --folder-only, which it then must be: one line naming both folders, nothing written."""
    with pytest.raises(SystemExit):
        report.main([str(REFERENCE), "--repo", str(tmp_path)])
    error = capsys.readouterr().err
    assert f"{REFERENCE} is not the folder the docs are made of ({report.HEADLINE})" in error
    assert "--folder-only" in error and not list(tmp_path.iterdir())


def test_summary_says_how_the_learned_rows_acted():
    results, _ = report.read_published(REFERENCE)
    assert "learned methods (mean action)" in report.summary_markdown(report.aggregate(results))
    learned = results["seed"].notna()
    sampled = results.assign(action=results["action"].where(~learned, "sample x30"))
    agg = report.aggregate(sampled)
    assert set(agg.loc[agg["seeds"] > 0, "action"]) == {"sample x30"}
    summary = " ".join(report.summary_markdown(agg).split())
    assert "learned methods (sampled actions, Beta concentrations x30)" in summary
    # each seed at the factor its selection chose: every factor named, 1 included
    per_seed = results.assign(
        action=results["seed"].map({0: "sample x5", 1: "sample", 2: "sample x5"})
    )
    per_seed["action"] = per_seed["action"].where(learned, "scripted")
    summary = " ".join(report.summary_markdown(report.aggregate(per_seed)).split())
    assert "(sampled actions, Beta concentrations x1/x5)" in summary


def test_results_page_shows_the_stats_tables_a_report_has(results, tmp_path):
    oracle = results[results.method == "nearest_one"].assign(method="oracle")
    oracle["TT"] = oracle["TT"] - 10.0
    written = report.write_report(pd.concat([results, oracle], ignore_index=True), tmp_path)
    assert "oracle_gap.md" in written
    page = written["report.md"].read_text()
    assert "## Beyond the study" in page and (tmp_path / "oracle_gap.md").read_text() in page
    assert "## Beyond the study" not in report.results_page(report.aggregate(results), None, "f")


def test_a_folders_report_names_the_folder_and_how_the_learned_rows_acted(results, tmp_path):
    """report.md of a published sub-folder points at itself, not at outputs/reference, and says
    that its learned rows were sampled, as the README summary does."""
    learned = results["seed"].notna()
    sampled = results.assign(action=learned.map({True: "sample x30", False: "mean"}))
    folder = tmp_path / "sampled_selection"
    page = report.write_report(sampled, folder)["report.md"].read_text()
    intro = " ".join(page.split("\n\n")[2].split())
    assert f"[`{folder.resolve()}/`](./)" in intro
    assert "scored on their sampled actions, Beta concentrations x30" in intro
    assert f"python -m mtorch.eval.report {folder.resolve()} --folder-only" in page
    mean = report.write_report(results, tmp_path / "mean")["report.md"].read_text()
    assert "scored on their mean action" in mean and "sampled" not in mean.split("\n\n")[2]
    # methods at their own factors and with fewer seeds: every factor once, the seeds per method
    factor = sampled["method"].map({"local": "sample x3"}).fillna("sample x5")
    mixed = sampled.assign(action=factor.where(learned, "mean"))
    mixed = mixed[(mixed.method != "local") | (mixed.seed == 1)]
    page = report.write_report(mixed, tmp_path / "mixed")["report.md"].read_text()
    intro = " ".join(page.split("\n\n")[2].split())
    assert "trained with 2 seeds (local: 1), scored on their sampled actions, Beta " in intro
    assert "Beta concentrations x3/x5)" in intro


def test_claim_1_short_line_names_where_local_keeps_its_sr():
    """A short verdict of claim 1 that is not "Confirmed" names its cause, not only Ours' cells."""
    results, _ = report.read_published(REFERENCE)
    short = " ".join(" ".join(report.claims(report.aggregate(results), short=True)[:2]).split())
    assert "**Partly confirmed**" in short and "local SR" not in short
    steady = (results.method == "local") & (results.grid == "A") & (results.N == 6)
    kept = results.assign(SR=results["SR"].where(~steady, 1.0))
    short = " ".join(" ".join(report.claims(report.aggregate(kept), short=True)[:2]).split())
    assert "**Refuted**" in short and "local SR 1.00→1.00 at N=6, M 4→10" in short


def test_claims_take_ours_es_when_there_is_no_ours(agg):
    renamed = agg.assign(method=agg["method"].replace({"ours": "ours_es"}))
    assert report.claims(renamed) == ["Here `ours_es` stands for Ours.", "", *report.claims(agg)]


def test_claims_take_one_recipe_of_every_learned_method_and_say_so(agg):
    """With none of the study's learned methods, ``<method>_mix`` (all four trained by one other
    recipe) stands in for each, in the grids' claims and in claim 4, and both wordings say so; two
    recipes of Ours leave the claims on Ours unmeasured rather than mixing them."""
    learned = ("ours", "local", "nocom", "nodynamics")
    mixed = agg.assign(method=agg["method"].replace({m: f"{m}_mix" for m in learned}))
    returns = _returns(0.1)
    mixed_returns = returns.assign(method=returns["method"] + "_mix")
    full = report.claims(mixed, mixed_returns)
    assert full[0].startswith("Here `ours_mix` stands for Ours, `local_mix` for Local,")
    assert full[full.index("") + 1 :] == report.claims(agg, returns)
    short = report.claims(mixed, mixed_returns, short=True)
    assert short[short.index("") + 1 :] == report.claims(agg, returns, short=True)
    two = pd.concat([mixed, mixed[mixed.method == "ours_mix"].assign(method="ours_big")])
    assert "Ours keep SR = 1.* Not measured" in " ".join(report.claims(two))


def _returns(spread: float) -> pd.DataFrame:
    """Training curves of the four learned methods, 3 seeds each, R1 = 5, 4, 3, 2 (+ seed
    offsets of ``spread``), R2 = 4 R1."""
    rows = [
        {"method": m, "seed": seed, "metric": f"train/{k}", "frames": f, "value": v}
        for m, base in zip(("ours", "local", "nocom", "nodynamics"), (5, 4, 3, 2), strict=True)
        for seed in range(3)
        for f in range(10)
        for k, v in (("R1", base + spread * seed), ("R2", 4 * base + spread * seed))
    ]
    return final_returns(pd.DataFrame(rows))


@pytest.mark.parametrize("spread", [0.1, 1.0])
def test_claim_4_reports_95_percent_intervals_over_seeds(agg, spread):
    from mtorch.eval.stats import t_quantile

    returns = _returns(spread)
    assert list(returns.method) == ["ours", "local", "nocom", "nodynamics"]  # the claim's order
    assert returns.R1_ci.iloc[0] == pytest.approx(t_quantile(2) * spread / math.sqrt(3))
    text = "\n".join(report.claims(agg, returns))
    fourth = " ".join(text.split("\n4. ")[1].split("\n5. ")[0].split())
    assert "Order confirmed" in fourth and "95% CI" in fourth
    # 4.303 x 1 / sqrt(3) = 2.5 > 0.5: neighbours overlap; 4.303 x 0.1 / sqrt(3) = 0.25 does not
    assert ("95% intervals overlap for ours vs local" in fourth) == (spread == 1.0)
    assert ("every neighbouring pair separated at 95%" in fourth) == (spread == 0.1)


def test_convergence_says_which_curves_are_still_rising():
    from mtorch.eval.training import convergence

    frames = [1e6, 2e6, 3e6, 4e6, 5e6]
    shapes = {  # method: (SR at each evaluation, TT at each evaluation)
        "flat": ([0.99] * 5, [165.0, 164.0, 166.0, 165.5, 165.2]),
        "rising": ([0.3, 0.3, 0.3, 0.35, 0.5], [140.0] * 5),
        "faster": ([0.8] * 5, [170.0, 169.0, 168.0, 165.0, 160.0]),
        "worse": ([0.99, 0.99, 0.99, 0.97, 0.93], [165.0] * 5),
    }
    rows = [
        {"method": m, "seed": seed, "metric": metric, "frames": f, "value": v}
        for m, (sr, tt) in shapes.items()
        for seed in (0, 1)
        for metric, values in (("eval/SR", sr), ("eval/TT", tt))
        for f, v in zip(frames, values, strict=True)
    ]
    table = convergence(pd.DataFrame(rows)).set_index("method")
    assert (table["from_frames"] == 3e6).all() and (table["to_frames"] == 5e6).all()
    assert table["verdict"].to_dict() == {
        "flat": "flat",
        "rising": "still improving",
        "faster": "still improving",
        "worse": "falling",
    }


def test_convergence_reads_each_seed_at_its_own_evaluations():
    """Seeds evaluated on different schedules (one continued from a run evaluated more often):
    each seed's start and end are its own points, not the frames only one of them has."""
    from mtorch.eval.training import convergence

    schedules = {0: [1e6, 2e6, 3.1e6, 4e6, 5e6], 1: [1e6, 2.5e6, 3.3e6, 4.4e6, 5e6]}
    sr = [0.5, 0.6, 0.7, 0.7, 0.7]  # flat over the last 30% for both seeds
    rows = [
        {"method": "ours", "seed": seed, "metric": metric, "frames": f, "value": v}
        for seed, frames in schedules.items()
        for metric, values in (("eval/SR", sr), ("eval/TT", [160.0] * 5))
        for f, v in zip(frames, values, strict=True)
    ]
    row = convergence(pd.DataFrame(rows)).set_index("method").loc["ours"]
    assert row["seeds"] == 2 and row["SR_from"] == row["SR_to"] == 0.7
    assert row["from_frames"] == 3.2e6 and row["verdict"] == "flat"


def test_training_cli_reports_a_folder_of_runs(tmp_path, capsys):
    """``python -m mtorch.eval.training RUNS --out DIR``: each seed's final R1/R2 (the last 10%
    of its points), claim 4's table over seeds, convergence, and the files of the report."""
    from mtorch.eval import training

    for method, base in (("ours", 5.0), ("local", 4.0)):
        for seed in (0, 1):
            scalars = tmp_path / "runs" / method / f"seed{seed}" / "train" / "scalars"
            for metric, values in (
                ("train/R1", [base - 1] * 10 + [base + seed]),  # only the last point counts
                ("train/R2", [4 * base] * 11),
                ("eval/SR", [0.5] * 8 + [0.9] * 3),
                ("eval/TT", [150.0] * 11),
            ):
                (scalars / metric).parent.mkdir(parents=True, exist_ok=True)
                (scalars / f"{metric}.csv").write_text(
                    "".join(f"{1000 * (i + 1)},{v}\n" for i, v in enumerate(values))
                )
    training.main([str(tmp_path / "runs"), "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    per_seed = training.seed_returns(training.read_curves(tmp_path / "runs", phases=False))
    assert per_seed.set_index(["method", "seed"]).R1.to_dict() == {
        ("local", 0): 4.0,
        ("local", 1): 5.0,
        ("ours", 0): 5.0,
        ("ours", 1): 6.0,
    }
    assert "5.50 ±" in out and "still improving" in out  # ours' mean; SR 0.5 -> 0.9
    for name in ("training_returns.md", "convergence.md", "figures/training_curves.png"):
        assert (tmp_path / "out" / name).is_file()
    with pytest.raises(SystemExit, match="no training runs"):
        training.main([str(tmp_path / "out" / "figures")])
    linked = tmp_path / "linked"  # runs linked into another folder (a reproduction's train/)
    linked.mkdir()
    (linked / "ours").symlink_to(tmp_path / "runs" / "ours")
    assert {s for m, s, _ in training.runs(linked) if m == "ours"} == {0, 1}
    training.main([str(tmp_path / "runs"), "--seeds", "1"])  # seed 1 alone: ours R1 6.0
    out = capsys.readouterr().out
    assert "6.00 ±" in out and "5.50 ±" not in out
    with pytest.raises(SystemExit, match=r"--seeds \[2\] not among"):
        training.main([str(tmp_path / "runs"), "--seeds", "1", "2"])


def test_training_cli_pools_published_curves_with_new_runs(tmp_path, capsys):
    """Runs whose folders are gone count through a published folder's training_curves.csv,
    beside folders of new runs; one run in two sources is taken once where its curves agree and
    refused where they differ; rows follow claim 4's order by the name before a suffix
    (``ours_mix`` before ``local_mix`` before ``nocom_mix``)."""
    from mtorch.eval import training

    def run(root, method, seed, r1):
        scalars = root / method / f"seed{seed}" / "train" / "scalars" / "train"
        scalars.mkdir(parents=True)
        for metric, value in (("R1", r1), ("R2", 4 * r1)):
            (scalars / f"{metric}.csv").write_text(f"1000,{value}\n2000,{value}\n")

    for seed in (0, 1):
        run(tmp_path / "old", "ours_mix", seed, 5.0 + seed)
        run(tmp_path / "old", "local_mix", seed, 4.0)
    training.main([str(tmp_path / "old"), "--out", str(tmp_path / "published")])
    run(tmp_path / "new", "nocom_mix", 0, 3.0)
    capsys.readouterr()
    training.main([str(tmp_path / "new"), str(tmp_path / "published")])
    out = capsys.readouterr().out
    claim = out.split("\n\n")[1]
    assert claim.index("ours_mix") < claim.index("local_mix") < claim.index("nocom_mix")
    assert "5.50 ±" in claim and "3.00" in claim
    run(tmp_path / "new", "ours_mix", 0, 5.0)  # repeated bit for bit: taken once
    training.main([str(tmp_path / "new"), str(tmp_path / "published")])
    assert "5.50 ±" in capsys.readouterr().out.split("\n\n")[1]
    run(tmp_path / "new", "ours_mix", 1, 9.0)
    with pytest.raises(SystemExit, match="ours_mix seed 1 is in both .* with different curves"):
        training.main([str(tmp_path / "new"), str(tmp_path / "published")])
    with pytest.raises(SystemExit, match="no such folder: .*absent"):
        training.main([str(tmp_path / "absent")])


def test_report_of_any_results_folder_leaves_the_docs_alone(tmp_path, capsys):
    """``python -m mtorch.eval.report DIR --folder-only``: DIR's own tables and pages from its
    results.csv (and training_curves.csv), nothing written outside it."""
    folder = tmp_path / "runs"
    folder.mkdir()
    results = pd.read_csv(REFERENCE / "results.csv")
    results[results.grid == "A"].to_csv(folder / "results.csv", index=False)
    report.main([str(folder), "--folder-only", "--repo", str(tmp_path / "no-repo")])
    written = {line.removeprefix("wrote ") for line in capsys.readouterr().out.splitlines()}
    assert str(folder / "grid_a.md") in written and str(folder / "report.md") in written
    assert all(path.startswith(str(folder)) for path in written)
    assert not (tmp_path / "no-repo").exists()


def test_report_refuses_options_that_leave_nothing_to_write(tmp_path, capsys):
    with pytest.raises(SystemExit):
        report.main([str(tmp_path), "--folder-only", "--no-figures"])
    assert "--no-figures" in capsys.readouterr().err
