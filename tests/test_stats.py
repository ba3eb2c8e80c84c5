"""Paired statistics, the oracle-gap table and the grid C table, on constructed frames."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from mtorch.eval.stats import (
    against_reference,
    betainc,
    binomial_two_sided_p,
    gap_table,
    newcombe_paired,
    paired_t_test,
    paired_table,
    scale_table,
    t_two_sided_p,
    wilson,
    write_stats,
)

CELL = {"grid": "A", "N": 3, "M": 6, "P": 0.5}


def test_distributions_match_known_values():
    # I_x(a, b) for integers is a binomial tail: I_0.4(2, 3) = P(Bin(4, 0.4) >= 2) = 0.5248
    assert betainc(2, 3, 0.4) == pytest.approx(0.5248, abs=1e-12)
    assert betainc(50, 0.5, 0.99) == pytest.approx(0.3173043978742, rel=1e-9)  # the symmetric side
    assert t_two_sided_p(2.0, 10) == pytest.approx(0.0733880347707, rel=1e-9)
    assert t_two_sided_p(0.0, 5) == pytest.approx(1.0)
    assert binomial_two_sided_p(2, 10) == pytest.approx(0.109375)
    assert binomial_two_sided_p(0, 0) == 1.0
    low, high = wilson(81, 263)  # Newcombe (1998a)'s example: 0.2553 to 0.3662
    assert (round(low, 4), round(high, 4)) == (0.2553, 0.3662)


def test_paired_t_test_matches_the_textbook_case():
    test = paired_t_test([1.0, 2.0, 3.0, 4.0, 5.0])  # t = 3 / (sd / sqrt 5) = 4.2426, df = 4
    assert test["mean"] == 3.0
    assert test["se"] == pytest.approx(math.sqrt(2.5 / 5))
    assert test["t"] == pytest.approx(4.242640687)
    assert test["p"] == pytest.approx(0.0132355996, rel=1e-8)
    assert math.isnan(paired_t_test([1.0])["p"])
    assert paired_t_test([2.0, 2.0])["p"] == 0.0 and paired_t_test([0.0, 0.0])["p"] == 1.0


def test_paired_t_test_agrees_with_scipy_on_random_differences():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    for n in (3, 10, 100):
        d = rng.normal(0.3, 1.0, n)
        assert paired_t_test(d)["p"] == pytest.approx(stats.ttest_1samp(d, 0.0).pvalue, rel=1e-8)


def test_newcombe_paired_interval_matches_the_published_example():
    """Fagerland, Lydersen and Laake (2017), Table 8.x: Cavo et al. (2012), 59/6/16/80:
    estimate -0.0621, 95% CI -0.1186 to -0.0046 (their R package contingencytables)."""
    diff, low, high = newcombe_paired(59, 6, 16, 80)
    assert (round(diff, 4), round(low, 4), round(high, 4)) == (-0.0621, -0.1186, -0.0046)
    # no discordant pairs at SR = 1: a zero difference with an interval on both sides of it
    diff, low, high = newcombe_paired(100, 0, 0, 0)
    assert diff == 0.0 and low < 0.0 < high


def _trials(method, successes, times, seed=None):
    return pd.DataFrame(
        {
            **CELL,
            "method": method,
            "seed": seed,
            "trial": range(len(times)),
            "success": successes,
            "completion_time": [
                t if s else math.nan for s, t in zip(successes, times, strict=True)
            ],
        }
    )


def test_paired_table_pairs_trials_and_leaves_unsolved_ones_out_of_tt():
    ref_times = [100.0, 120.0, 140.0, 160.0, 180.0, 200.0]
    ref = _trials("nearest_one", [True] * 5 + [False], ref_times)
    # faster by 10, 12, 8, 10 s on trials 0-3; fails trial 4; solves trial 5, which the
    # reference does not
    fast = _trials("ours", [True] * 4 + [False, True], [90.0, 108.0, 132.0, 150.0, 0.0, 300.0], 0)
    same = _trials("nearest", [True] * 5 + [False], ref_times)
    frame = pd.concat([ref, fast, same], ignore_index=True).astype({"seed": "Int64"})
    table = paired_table(frame).set_index("method")
    assert list(table.index) == ["ours", "nearest"]
    ours = table.loc["ours"]
    assert ours["seed"] == 0 and ours["trials"] == 6 and ours["both_solved"] == 4
    expected = paired_t_test([-10.0, -12.0, -8.0, -10.0])
    assert ours["dTT"] == pytest.approx(-10.0) and ours["dTT_se"] == pytest.approx(expected["se"])
    assert ours["dTT_p"] == pytest.approx(expected["p"])
    # SR 5/6 each, one discordant pair each way
    assert ours["SR"] == ours["SR_ref"] == pytest.approx(5 / 6)
    assert ours["dSR"] == 0.0 and ours["dSR_lo"] < 0 < ours["dSR_hi"]
    assert ours["dSR_p"] == 1.0
    nearest = table.loc["nearest"]
    assert nearest["dTT"] == 0.0 and nearest["dTT_p"] == 1.0 and pd.isna(nearest["seed"])


def test_paired_table_keeps_each_training_seed_apart():
    ref = _trials("nearest_one", [True] * 4, [100.0, 110.0, 120.0, 130.0])
    seeds = [_trials("ours", [True] * 4, [90.0 + s, 100.0, 115.0, 120.0], s) for s in (0, 1)]
    frame = pd.concat([ref, *seeds], ignore_index=True)
    table = paired_table(frame)
    assert table["seed"].tolist() == [0, 1]
    assert "action" not in table
    assert table["dTT"].tolist() == pytest.approx([-8.75, -8.5])
    # trials that say how each actor acted keep that apart too
    acted = pd.concat([frame, seeds[0].assign(action="sample")], ignore_index=True)
    acted["action"] = acted["action"].fillna("mean")
    table = paired_table(acted)
    assert table[["seed", "action"]].values.tolist() == [[0, "mean"], [1, "mean"], [0, "sample"]]


def test_paired_table_pairs_a_learned_reference_seed_by_seed():
    ours = [_trials("ours", [True] * 3, [100.0 + 10 * s, 110.0, 120.0], s) for s in (0, 1)]
    off = [_trials("ours_off", [True] * 3, [95.0 + 20 * s, 110.0, 120.0], s) for s in (0, 1)]
    frame = pd.concat([*ours, *off], ignore_index=True).astype({"seed": "Int64"})
    table = paired_table(frame, reference="ours")
    assert table["method"].tolist() == ["ours_off", "ours_off"]
    # seed 0: 95 against 100; seed 1: 115 against 110 (not against seed 0's 100)
    assert table["dTT"].tolist() == pytest.approx([-5 / 3, 5 / 3])


def test_gap_table_measures_the_share_of_the_oracle_gap():
    rows = [
        ("nearest_one", None, 1.0, 200.0),
        ("oracle", None, 1.0, 100.0),
        ("ours", 0, 1.0, 150.0),
        ("ours", 1, 1.0, 170.0),  # mean over seeds 160: 40% of the gap
        ("nearest", None, 0.5, 220.0),  # slower, and failing half
    ]
    results = pd.DataFrame(
        [
            {**CELL, "method": m, "seed": s, "trials": 10, "SR": sr, "TT": tt}
            for m, s, sr, tt in rows
        ]
    )
    gap = gap_table(results)
    assert list(gap.columns) == ["ours", "nearest"]
    # cells in order of appearance, whatever their values
    other = results.assign(P=0.0)
    assert gap_table(pd.concat([results, other])).index.get_level_values("P").tolist() == [0.5, 0]
    assert gap.iloc[0].tolist() == pytest.approx([0.4, -0.2])
    assert gap.attrs["sr"].iloc[0].tolist() == [1.0, 0.5]
    assert gap_table(results[results["method"] != "oracle"]).empty
    assert gap_table(results[results["method"].isin(["oracle", "nearest_one"])]).empty
    # no gap to close (the oracle no faster than Nearest-one): no share
    slow_oracle = results.assign(TT=results["TT"].where(results["method"] != "oracle", 250.0))
    assert gap_table(slow_oracle).isna().all().all()


def test_write_stats_writes_the_tables_it_has_inputs_for(tmp_path):
    rows = [("nearest_one", None, 1.0, 200.0, 3.0), ("oracle", None, 1.0, 100.0, 2.0)]
    rows += [("ours", 0, 0.9, 150.0, 5.0)]
    results = pd.DataFrame(
        [
            {**CELL, "grid": g, "method": m, "seed": s, "trials": 2, "SR": sr, "TT": tt}
            | {"t_a": 1.0, "wall_s": w}
            for g in ("A", "C")
            for m, s, sr, tt, w in rows
        ]
    ).astype({"seed": "Int64"})
    trials = pd.concat(
        [
            _trials("nearest_one", [True, True], [200.0, 210.0]),
            _trials("oracle", [True, True], [100.0, 90.0]),
        ]
    )
    paths = write_stats(results, tmp_path, trials)
    names = sorted(p.name for p in paths)
    stems = ("grid_c_scale", "oracle_gap", "paired")
    assert names == sorted(f"{s}.{e}" for s in stems for e in ("csv", "md", "tex"))
    assert "0.50†" in (tmp_path / "oracle_gap.md").read_text()  # ours: SR 0.9 in both cells
    assert "\\textbf" not in "".join(p.read_text() for p in paths if p.suffix == ".tex")
    paired = pd.read_csv(tmp_path / "paired.csv")
    assert paired["method"].tolist() == ["oracle"] and paired["dTT"].item() == pytest.approx(-110)
    scale = pd.read_csv(tmp_path / "grid_c_scale.csv")
    assert scale["wall_s"].tolist() == [3.0, 2.0, 5.0]
    assert "nearest\\_one" in (tmp_path / "grid_c_scale.tex").read_text()
    # no trials, no grid C, no oracle: nothing to write
    ours_in_a = (results["method"] == "ours") & (results["grid"] == "A")
    assert write_stats(results[ours_in_a], tmp_path) == []


def test_against_reference_counts_each_cell_once_with_its_diagnostics():
    """Grid B's (6, 10, 0.5) is grid A's too: it counts once. Two seeds of Ours average; the
    unsolved trials add up over seeds."""
    rows = []
    for grid in ("A", "B"):
        for method, seed, sr, tt, wait in [
            ("ours", 0, 0.98, 220.0, 30.0),
            ("ours", 1, 1.00, 200.0, 20.0),
            ("nearest_one", None, 1.00, 200.0, 10.0),
            ("nearest", None, 0.50, 150.0, 5.0),
        ]:
            rows.append(
                {"grid": grid, "N": 6, "M": 10, "P": 0.5, "method": method, "seed": seed}
                | {"trials": 100, "SR": sr, "TT": tt, "t_a": 9.0, "wait": wait, "switches": 0.5}
            )
    results = pd.DataFrame(rows).astype({"seed": "Int64"})
    table = against_reference(results)
    assert len(table) == 1
    row = table.iloc[0]
    assert row["SR ours"] == pytest.approx(0.99) and row["unsolved ours"] == 2
    assert row["dTT (%)"] == pytest.approx(5.0) and row["wait ours"] == 25.0
    assert row["wait nearest_one"] == 10.0
    from mtorch.eval.report import aggregate  # the report's means over seeds give the same

    pd.testing.assert_frame_equal(against_reference(aggregate(results)), table, check_dtype=False)
    assert against_reference(results.drop(columns="wait")).empty  # results that predate it
    assert against_reference(results[results.method != "ours"]).empty


def test_scale_table_reads_results_that_predate_the_wall_time_column():
    results = pd.DataFrame(
        [{"grid": "C", "N": 12, "M": 20, "P": 0.5, "method": "nearest", "seed": None}]
    ).assign(SR=1.0, TT=90.0, t_a=3.0)
    table = scale_table(results)
    assert table["wall_s"].isna().all() and table["seeds"].tolist() == [0]


def test_the_report_writes_the_stats_tables_from_a_real_evaluation(tiny_eval_cfg, tmp_path):
    from mtorch.eval import evaluate
    from mtorch.eval.report import write_report

    cfg = dataclasses.replace(
        tiny_eval_cfg,
        env=dataclasses.replace(tiny_eval_cfg.env, horizon=300),  # long enough to solve some
        methods=[*tiny_eval_cfg.methods, "oracle"],
        per_trial=True,
    )
    results = evaluate(cfg, tmp_path / "eval")
    trials = pd.read_csv(tmp_path / "eval" / "trials.csv")
    written = write_report(results, tmp_path / "report", trials=trials)
    assert {"paired.md", "paired.csv", "oracle_gap.md", "oracle_gap.tex"} <= set(written)
    paired = pd.read_csv(tmp_path / "report" / "paired.csv")
    assert set(paired["method"]) == {"nearest", "one", "handset", "oracle"}
    assert (paired["trials"] == cfg.trials).all()
