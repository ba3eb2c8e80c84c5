"""Evaluation protocol of SPEC §4: trials of a cell, the metrics, the grids and the tables."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pandas as pd
import pytest
import torch

from mtorch.config import EvalConfig, MethodConfig, to_typed
from mtorch.envs.transport import TransportConfig, TransportEnv
from mtorch.eval import evaluate, evaluate_cell, run_trials, summarize
from mtorch.modules import make_policy
from mtorch.modules.scripted import NearestPolicy

COLUMNS = ["grid", "N", "M", "P", "method", "seed", "action", "trials", "SR", "TT", "t_a"]
EASY = TransportConfig(n_robots=3, n_objects=2, heavy_prob=0.0, horizon=120)
"""Two light objects and three robots: One delivers both well inside the horizon."""


def test_summarize_tt_is_nan_iff_no_success():
    failed = {
        "success": torch.tensor([False, False]),
        "completion_time": torch.tensor([math.nan, math.nan]),
        "parallel_time": torch.tensor([3.0, 4.0]),
    }
    metrics = summarize(failed)
    assert metrics["SR"] == 0.0 and math.isnan(metrics["TT"]) and math.isnan(metrics["t_a"])
    mixed = {
        "success": torch.tensor([True, False, True, True]),
        "completion_time": torch.tensor([10.0, math.nan, 20.0, 30.0]),
        "parallel_time": torch.tensor([1.0, 9.0, 2.0, 3.0]),
    }
    metrics = summarize(mixed)
    assert metrics == {"SR": 0.75, "TT": 20.0, "t_a": 2.0}  # over the successful trials only


def test_run_trials_times_match_a_plain_rollout(run_policy):
    cfg = dataclasses.replace(EASY, action_mode="select", n_objects=3)
    env = TransportEnv(cfg, num_envs=4, seed=0)
    trials = run_trials(env, NearestPolicy())
    success, time = trials["success"], trials["completion_time"]
    assert success.shape == time.shape == trials["parallel_time"].shape == (4,)
    assert success.all()
    assert torch.equal(time.isnan(), ~success)
    # the same trials, stepped by hand: completion is the first step with every object delivered
    env = TransportEnv(cfg, num_envs=4, seed=0)
    history = run_policy(env, NearestPolicy(), env.reset(), cfg.horizon)
    terminated = torch.stack([td.get(("next", "terminated"))[:, 0] for td in history])  # [T, B]
    n_moving = torch.stack([td.get(("next", "info", "n_moving"))[:, 0] for td in history])
    r1, r2 = (
        torch.stack([td.get(("next", "info", r))[:, 0] for td in history]) for r in ["r1", "r2"]
    )
    for s in range(4):
        steps = terminated[:, s].nonzero()[0].item() + 1
        assert time[s].item() == steps * cfg.period
        expected = (n_moving[:steps, s] >= 2).sum().item() * cfg.period
        assert trials["parallel_time"][s].item() == expected
        assert torch.isclose(trials["r1"][s], r1[:steps, s].sum())  # every object, once
        assert torch.isclose(trials["r2"][s], r2[:steps, s].sum())
    assert (trials["parallel_time"] > 0).any()  # robots on light objects carried in parallel


@pytest.mark.parametrize("horizon,solved", [(EASY.horizon, True), (2, False)])
def test_evaluate_cell_metrics(horizon, solved):
    env_cfg = dataclasses.replace(EASY, horizon=horizon)
    method = MethodConfig(policy="one")
    policy = make_policy(
        "one", method, method.env_config(env_cfg), generator=torch.Generator().manual_seed(0)
    )
    metrics = evaluate_cell(env_cfg, method, trials=3, seed=0, policy=policy)
    assert set(metrics) == {"SR", "TT", "t_a"}
    assert 0.0 <= metrics["SR"] <= 1.0
    assert math.isnan(metrics["TT"]) == (metrics["SR"] == 0.0)
    if solved:
        assert metrics["SR"] == 1.0 and 0 < metrics["TT"] <= horizon
    else:  # nothing can be delivered in 2 s
        assert metrics["SR"] == 0.0 and math.isnan(metrics["TT"])


def test_evaluate_cell_nearest_deadlock_prone_cell_counts_failures():
    env_cfg = TransportConfig(n_robots=3, n_objects=4, heavy_prob=1.0, horizon=60)
    method = MethodConfig(policy="nearest")
    metrics = evaluate_cell(env_cfg, method, trials=4, seed=1, policy=NearestPolicy())
    assert 0.0 <= metrics["SR"] < 1.0  # 3 kg objects need the whole crew; Nearest splits it


def test_same_seed_gives_same_initial_states_for_every_method(compose_eval):
    cfg = to_typed(compose_eval([]), EvalConfig)
    env_cfg = TransportConfig(n_robots=3, n_objects=5, horizon=10)
    resets = {
        name: TransportEnv(m.env_config(env_cfg), num_envs=4, seed=3).reset()
        for name, m in cfg.method_defs.items()
    }
    first = resets["nearest"]
    for name, td in resets.items():
        for key in (("agents", "position"), ("objects", "position"), ("objects", "mass")):
            assert torch.equal(td.get(key), first.get(key)), (name, key)
    other = TransportEnv(env_cfg, num_envs=4, seed=4).reset()
    assert not torch.equal(other.get(("agents", "position")), first.get(("agents", "position")))


def test_evaluate_writes_the_tables(tiny_eval_cfg, tmp_path):
    results = evaluate(tiny_eval_cfg, tmp_path)
    assert list(results.columns) == COLUMNS
    for name in ("results.csv", "results.md", "results.tex"):
        assert (tmp_path / name).stat().st_size > 0, name
    table = pd.read_csv(tmp_path / "results.csv")
    assert list(table.columns) == COLUMNS
    cells = [(g, c) for g, grid in tiny_eval_cfg.grids.items() for c in grid.cells()]
    assert len(table) == len(cells) * len(tiny_eval_cfg.methods)
    assert set(table["method"]) == set(tiny_eval_cfg.methods)
    assert set(zip(table["grid"], table["N"], table["M"], table["P"])) == {
        (g, n, m, p) for g, (n, m, p) in cells
    }
    assert (table["trials"] == tiny_eval_cfg.trials).all()
    assert table["SR"].between(0, 1).all()
    assert (table["TT"].isna() == (table["SR"] == 0)).all()
    assert table["seed"].isna().all()  # scripted methods have no training seed
    tex = (tmp_path / "results.tex").read_text()
    assert "\\begin{tabular}" in tex and "nearest\\_one" in tex
    assert "nearest_one" in (tmp_path / "results.md").read_text()


def test_per_trial_rows_add_up_to_the_results(tiny_eval_cfg, tmp_path):
    results = evaluate(dataclasses.replace(tiny_eval_cfg, per_trial=True), tmp_path)
    trials = pd.read_csv(tmp_path / "trials.csv")
    assert len(trials) == len(results) * tiny_eval_cfg.trials
    assert set(trials.columns) >= {"trial", "success", "completion_time", "r1", "r2"}
    cell = ["grid", "N", "M", "P", "method"]
    sr = trials.groupby(cell).success.mean()
    tt = trials[trials.success].groupby(cell).completion_time.mean()
    for _, row in results.iterrows():
        key = tuple(row[cell])
        assert sr[key] == pytest.approx(row.SR)
        assert (math.isnan(row.TT) and key not in tt) or tt[key] == pytest.approx(row.TT)
    evaluate(tiny_eval_cfg, tmp_path / "off")  # per_trial is off by default
    assert not (tmp_path / "off" / "trials.csv").exists()


def test_evaluate_is_reproducible(tiny_eval_cfg):
    first, again = evaluate(tiny_eval_cfg), evaluate(tiny_eval_cfg)
    pd.testing.assert_frame_equal(first, again)


def test_cli_writes_results(tmp_path):
    run_dir = tmp_path / "run"
    command = [
        sys.executable,
        "-m",
        "mtorch.eval",
        "trials=2",
        "methods=[nearest]",
        "grid@grids.A=train_cell",
        "grid@grids.B=train_cell",
        "env.horizon=50",
        f"hydra.run.dir={run_dir}",
    ]
    done = subprocess.run(
        command, capture_output=True, text=True, cwd=tmp_path, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr
    table = pd.read_csv(run_dir / "results.csv")
    assert list(table.columns) == COLUMNS
    assert len(table) == 2 and set(table["grid"]) == {"A", "B"}


def test_cli_rejects_a_misspelt_key(tmp_path):
    command = [
        sys.executable,
        "-m",
        "mtorch.eval",
        "env.heavy_prb=0.3",
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    done = subprocess.run(
        command, capture_output=True, text=True, cwd=tmp_path, timeout=300, check=False
    )
    assert done.returncode != 0
    assert "heavy_prb" in done.stderr, done.stderr
    assert not (tmp_path / "run" / "results.csv").exists()


@pytest.mark.slow
def test_scripted_methods_on_the_training_cell(compose_eval, tmp_path):
    """SPEC §3/§5 claims at small scale: One, Nearest-one and Handset solve the training cell;
    One is the slowest of them."""
    cfg = to_typed(
        compose_eval(
            [
                "trials=20",
                "methods=[nearest,one,nearest_one,handset]",
                "grid@grids.A=train_cell",
                "grid@grids.B=train_cell",
                "env.horizon=600",
            ]
        ),
        EvalConfig,
    )
    results = evaluate(cfg, tmp_path).set_index(["grid", "method"]).loc["A"]
    for name in ("one", "nearest_one", "handset"):
        assert results.loc[name, "SR"] == 1.0, results
    assert results.loc["one", "TT"] > results.loc["nearest_one", "TT"]


def test_parallel_jobs_give_the_same_rows(tiny_eval_cfg):
    serial = evaluate(tiny_eval_cfg)
    parallel = evaluate(dataclasses.replace(tiny_eval_cfg, jobs=2))
    pd.testing.assert_frame_equal(serial, parallel)


def test_published_actors_evaluate_out_of_the_box(compose_eval):
    overrides = [
        "trials=2",
        "jobs=1",
        "methods=[ours,local,nocom,nodynamics]",
        "grid@grids.A=train_cell",
        "~grids.B",
        "env.horizon=30",
    ]
    results = evaluate(to_typed(compose_eval(overrides), EvalConfig))
    assert len(results) == 4 * 3 and set(results.seed) == {0, 1, 2}
