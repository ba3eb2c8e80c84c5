"""Evaluation protocol of SPEC §4: trials of a cell, the metrics, the grids and the tables."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from mtorch.config import REFERENCE_CHECKPOINTS, EvalConfig, MethodConfig, to_typed
from mtorch.envs.transport import TransportConfig, TransportEnv
from mtorch.eval import evaluate, evaluate_cell, run_trials, summarize
from mtorch.eval.tables import formatted
from mtorch.modules import make_policy
from mtorch.modules.scripted import NearestPolicy

COLUMNS = [
    *("grid", "N", "M", "P", "method", "seed", "action", "trials"),
    *("SR", "TT", "t_a", "wait", "switches", "wall_s"),
]
EASY = TransportConfig(n_robots=3, n_objects=2, heavy_prob=0.0, horizon=120)
"""Two light objects and three robots: One delivers both well inside the horizon."""
TINY_ENV = TransportConfig(horizon=10)


def test_summarize_tt_is_nan_iff_no_success():
    failed = {
        "success": torch.tensor([False, False]),
        "completion_time": torch.tensor([math.nan, math.nan]),
        "parallel_time": torch.tensor([3.0, 4.0]),
        "wait_time": torch.tensor([5.0, 6.0]),
        "switches": torch.tensor([1.0, 2.0]),
    }
    metrics = summarize(failed)
    assert metrics["SR"] == 0.0 and math.isnan(metrics["TT"]) and math.isnan(metrics["t_a"])
    mixed = {
        "success": torch.tensor([True, False, True, True]),
        "completion_time": torch.tensor([10.0, math.nan, 20.0, 30.0]),
        "parallel_time": torch.tensor([1.0, 9.0, 2.0, 3.0]),
        "wait_time": torch.tensor([3.0, 50.0, 6.0, 0.0]),
        "switches": torch.tensor([0.0, 7.0, 1.0, 2.0]),
    }
    metrics = summarize(mixed)  # over the successful trials only
    assert metrics == {"SR": 0.75, "TT": 20.0, "t_a": 2.0, "wait": 3.0, "switches": 1.0}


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
    stuck = torch.stack([td.get(("next", "agents", "stuck_time"))[..., 0] > 0 for td in history])
    selected = torch.stack([td.get(("agents", "selection"))[..., 0] for td in history])  # [T, B, N]
    delivered = torch.stack([td.get(("next", "objects", "delivered"))[..., 0] for td in history])
    for s in range(4):
        steps = terminated[:, s].nonzero()[0].item() + 1
        assert time[s].item() == steps * cfg.period
        expected = (n_moving[:steps, s] >= 2).sum().item() * cfg.period
        assert trials["parallel_time"][s].item() == expected
        assert torch.isclose(trials["r1"][s], r1[:steps, s].sum())  # every object, once
        assert torch.isclose(trials["r2"][s], r2[:steps, s].sum())
        waited = stuck[:steps, s].float().mean(-1).sum() * cfg.period  # per robot
        assert torch.isclose(trials["wait_time"][s], waited)
        # per robot: a new selection while the one left is still undelivered; the selection
        # at reset is arbitrary, so the first step's change does not count
        switched = 0.0
        for t in range(2, min(steps + 1, len(history))):
            now, left = selected[t, s], selected[t - 1, s]
            switched += ((now != left) & ~delivered[t - 1, s][left]).float().mean().item()
        assert trials["switches"][s].item() == pytest.approx(switched)
    assert (trials["parallel_time"] > 0).any()  # robots on light objects carried in parallel


@pytest.mark.parametrize("horizon,solved", [(EASY.horizon, True), (2, False)])
def test_evaluate_cell_metrics(horizon, solved):
    env_cfg = dataclasses.replace(EASY, horizon=horizon)
    method = MethodConfig(policy="one")
    policy = make_policy(
        "one", method, method.env_config(env_cfg), generator=torch.Generator().manual_seed(0)
    )
    metrics = evaluate_cell(env_cfg, method, trials=3, seed=0, policy=policy)
    assert set(metrics) == {"SR", "TT", "t_a", "wait", "switches"}
    if solved:  # One leaves an object only once it is delivered
        assert metrics["switches"] == 0.0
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


def test_printed_results_round_every_metric():
    row = {"grid": "A", "N": 3, "M": 6, "P": 0.5, "method": "ours", "seed": 1.0, "trials": 100}
    measured = {"SR": 0.987, "TT": 160.14, "t_a": 7.26, "wait": 15.1338, "switches": 2.6997}
    unsolved = {"SR": 0.0, "TT": math.nan, "t_a": math.nan, "wait": math.nan, "switches": math.nan}
    table = pd.DataFrame([{**row, **measured, "wall_s": 49.76}, {**row, **unsolved, "wall_s": 3.0}])
    text = formatted(table)
    printed = text.iloc[0][["SR", "TT", "t_a", "wait", "switches", "wall_s"]].tolist()
    assert printed == ["0.99", "160.1", "7.3", "15.1", "2.70", "49.8"]
    assert text.iloc[1][["SR", "TT", "wait", "switches"]].tolist() == ["0.00", "", "", ""]
    assert text.iloc[0][["P", "seed"]].tolist() == ["0.5", "1"]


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


def outcomes(results: pd.DataFrame) -> pd.DataFrame:
    """The rows without their wall time, which no two runs share."""
    return results.drop(columns="wall_s")


def test_evaluate_is_reproducible(tiny_eval_cfg):
    first, again = evaluate(tiny_eval_cfg), evaluate(tiny_eval_cfg)
    pd.testing.assert_frame_equal(outcomes(first), outcomes(again))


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
    assert (table["wall_s"] > 0).all() and table["wall_s"].nunique() == 1  # one (N, M), one run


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
    assert not (tmp_path / "run").exists()  # a rejected config leaves no folder behind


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
    """This process and jobs - 1 spawned ones share the batches; the rows do not depend on who
    ran which."""
    serial = evaluate(tiny_eval_cfg)
    for jobs in (2, 3):
        parallel = evaluate(dataclasses.replace(tiny_eval_cfg, jobs=jobs))
        pd.testing.assert_frame_equal(outcomes(serial), outcomes(parallel))


def test_published_actors_evaluate_out_of_the_box(compose_eval):
    overrides = [
        "trials=2",
        "jobs=1",
        "methods=[ours,local,nocom,nodynamics,ours_es]",
        "grid@grids.A=train_cell",
        "~grids.B",
        "env.horizon=30",
    ]
    results = evaluate(to_typed(compose_eval(overrides), EvalConfig))
    for method, rows in results.groupby("method"):  # every published seed, and only those
        published = {int(p.stem.removeprefix("seed")) for p in (REFERENCE / method).glob("*.pt")}
        assert published and set(rows.seed) == published, method


# --------------------------------------------------------------------------------------------
# Batched evaluation: the same rows as one env per cell and seed
# --------------------------------------------------------------------------------------------

BATCHED = [
    "trials=20",
    "methods=[ours_es,nodynamics,nearest,one,nearest_one,handset]",
    "train_seeds=[0,1]",
    "grid@grids.A=train_cell",
    "grids.A.n_objects=[4]",
    "grids.A.heavy_prob=[0.0,1.0]",
    "grid@grids.B=train_cell",
    "grids.B.n_objects=[4]",
    "grids.B.heavy_prob=[1.0,0.5]",
    "env.horizon=150",
    "jobs=1",
]
"""Cells sharing (N, M) across grids (one of them twice), learned and scripted methods of one
env variant, One's draws, Nearest's and No-dynamics' deadlocks (fixed points), long enough
for done trials to leave the batch."""


def _one_env_per_cell(cfg: EvalConfig) -> pd.DataFrame:
    """The rows as mtorch-eval computed them before batching: one env per cell and seed."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    rows = []
    for grid, spec in cfg.grids.items():
        for n, m, p in spec.cells():
            for name in cfg.methods:
                method = cfg.method_defs[name]
                learned = method.policy == "learned"
                for seed in cfg.train_seeds if learned else [None]:
                    env_cfg = dataclasses.replace(cfg.env, n_robots=n, n_objects=m, heavy_prob=p)
                    policy = make_policy(
                        name,
                        method,
                        method.env_config(env_cfg),
                        generator=torch.Generator().manual_seed(cfg.seed),
                        train_seed=seed,
                    )
                    with set_exploration_type(ExplorationType.DETERMINISTIC):
                        metrics = evaluate_cell(env_cfg, method, cfg.trials, cfg.seed, policy)
                    key = {"grid": grid, "N": n, "M": m, "P": p, "method": name, "seed": seed}
                    action = cfg.action if learned else "scripted"
                    rows.append({**key, "action": action, "trials": cfg.trials, **metrics})
    return pd.DataFrame(rows, columns=COLUMNS).astype({"seed": "Int64"})


def test_batched_evaluation_equals_one_env_per_cell(compose_eval):
    cfg = to_typed(compose_eval(BATCHED), EvalConfig)
    batched = evaluate(cfg)
    pd.testing.assert_frame_equal(
        outcomes(batched), outcomes(_one_env_per_cell(cfg)), check_exact=True
    )
    assert (batched.SR < 1).any() and (batched.SR > 0).any()  # deadlocks and deliveries


def test_shrinking_and_fixed_points_leave_the_trials_unchanged():
    from mtorch.eval.evaluate import BlockPolicy

    env_cfg = dataclasses.replace(EASY, n_objects=4, heavy_prob=1.0, horizon=300)
    method = MethodConfig(policy="nearest")
    calls = []

    class Counting(NearestPolicy):
        def forward(self, td):
            calls.append(len(td))
            return super().forward(td)

    def trials(**options):
        env = TransportEnv(method.env_config(env_cfg), num_envs=40, seed=2)
        return run_trials(env, BlockPolicy([Counting()] * 2, 20), **options)

    plain = trials()
    steps_plain, calls[:] = len(calls), []
    fast = trials(shrink=True, stop_fixed=True)
    for key in plain:
        torch.testing.assert_close(fast[key], plain[key], rtol=0, atol=0, equal_nan=True)
    assert not plain["success"].all()  # 3 kg objects: Nearest deadlocks in some trials
    assert len(calls) < steps_plain  # the deadlocked trials stopped at their fixed point
    assert min(calls) < 40  # and the batch shrank


# --------------------------------------------------------------------------------------------
# Sampled or mean actions
# --------------------------------------------------------------------------------------------


def _tiny_ours_and_nearest(checkpoint_dir) -> list[str]:
    """Overrides of a tiny evaluation of ``checkpoint_dir``'s Ours seed 0 beside Nearest."""
    return [
        "trials=4",
        "jobs=1",
        "methods=[ours,nearest]",
        "train_seeds=[0]",
        f"checkpoint_dir={checkpoint_dir}",
        "grid@grids.A=train_cell",
        "~grids.B",
        "env.horizon=30",
    ]


def test_sampled_actions_are_seeded_and_every_row_names_its_action(
    compose_eval, stochastic_checkpoint, tmp_path
):
    stochastic_checkpoint(tmp_path, "ours", MethodConfig())
    overrides = [*_tiny_ours_and_nearest(tmp_path), "per_trial=true"]
    cfg = to_typed(compose_eval([*overrides, "action=sample"]), EvalConfig)
    first = evaluate(cfg, tmp_path / "a")
    again = evaluate(cfg, tmp_path / "b")
    pd.testing.assert_frame_equal(outcomes(first), outcomes(again))  # reproducible
    sampled = pd.read_csv(tmp_path / "a" / "trials.csv")
    assert sampled.equals(pd.read_csv(tmp_path / "b" / "trials.csv"))
    assert dict(zip(first.method, first.action)) == {"ours": "sample", "nearest": "scripted"}
    mean_cfg = to_typed(compose_eval([*overrides, "action=mean"]), EvalConfig)
    mean = evaluate(mean_cfg, tmp_path / "mean")
    assert set(mean.action) == {"mean", "scripted"}
    ours_sampled = sampled.query("method == 'ours'")
    ours_mean = pd.read_csv(tmp_path / "mean" / "trials.csv").query("method == 'ours'")
    assert not np.allclose(ours_sampled.r2, ours_mean.r2)  # the draws change the episodes
    pd.testing.assert_frame_equal(  # scripted rows do not depend on the switch
        outcomes(first.query("method == 'nearest'")).drop(columns="action"),
        outcomes(mean.query("method == 'nearest'")).drop(columns="action"),
    )


def test_concentration_scale_sharpens_samples_around_the_same_mean(
    compose_eval, stochastic_checkpoint, tmp_path
):
    from mtorch.modules.actor import load_actor

    path = stochastic_checkpoint(tmp_path, "ours", MethodConfig())
    cfg = TransportConfig()
    env = TransportEnv(cfg, num_envs=64, seed=0)
    td = env.reset()
    spread, mean = {}, {}
    for scale in (None, 1.0, 100.0):
        with torch.no_grad():
            dist = load_actor(path, cfg, concentration_scale=scale).get_dist(td.clone())
            torch.manual_seed(0)
            mean[scale] = dist.deterministic_sample
            beta = slice(0, dist.n_beta)  # the gates of this checkpoint are Bernoulli
            spread[scale] = (dist.sample() - mean[scale])[..., beta].abs().mean()
    assert spread[None] == spread[1.0]  # the checkpoint's own factor is 1
    assert spread[100.0] < spread[1.0] / 5
    torch.testing.assert_close(mean[100.0], mean[1.0])

    overrides = [*_tiny_ours_and_nearest(tmp_path), "action=sample"]
    plain = evaluate(to_typed(compose_eval(overrides), EvalConfig), tmp_path / "plain")
    one = evaluate(to_typed(compose_eval([*overrides, "concentration_scale=1"]), EvalConfig))
    sharp = evaluate(to_typed(compose_eval([*overrides, "concentration_scale=30"]), EvalConfig))
    assert dict(zip(sharp.method, sharp.action)) == {"ours": "sample x30", "nearest": "scripted"}
    assert set(one.action) == {"sample x1", "scripted"}
    pd.testing.assert_frame_equal(
        outcomes(one).drop(columns="action"), outcomes(plain).drop(columns="action")
    )


@pytest.mark.parametrize(
    "overrides, named",
    [
        (["action=sample", "concentration_scale=0"], "concentration_scale=0"),
        (["action=sample", "concentration_scale=-2"], "concentration_scale=-2"),
        (["action=sample", "concentration_scale=inf"], "concentration_scale=inf"),
        (["concentration_scale=30"], "action='mean'"),
    ],
)
def test_bad_concentration_scale_fails_naming_it(compose_eval, overrides, named):
    with pytest.raises(ValueError, match=re.escape(named)):
        to_typed(compose_eval(overrides), EvalConfig)


# --------------------------------------------------------------------------------------------
# Checkpoints: found seeds, method check, weights-only loading
# --------------------------------------------------------------------------------------------

REFERENCE = Path(REFERENCE_CHECKPOINTS)
TINY_LEARNED = [
    "trials=2",
    "jobs=1",
    "grid@grids.A=train_cell",
    "~grids.B",
    "env.horizon=10",
]


def test_checkpoint_dir_evaluates_the_seeds_it_finds(compose_eval, tmp_path, capsys):
    for seed in (0, 2):
        (tmp_path / "ours").mkdir(exist_ok=True)
        shutil.copy(REFERENCE / "ours_es" / f"seed{seed}.pt", tmp_path / "ours" / f"seed{seed}.pt")
    overrides = [*TINY_LEARNED, "methods=[ours]", f"checkpoint_dir={tmp_path}"]
    results = evaluate(to_typed(compose_eval(overrides), EvalConfig))
    assert list(results.seed) == [0, 2]
    out = capsys.readouterr().out
    assert "ours: evaluating training seeds [0, 2]" in out and "seed1.pt" in out  # says which
    missing = [*TINY_LEARNED, "methods=[local]", f"checkpoint_dir={tmp_path}"]
    with pytest.raises(FileNotFoundError, match="local/seed0.pt.*local/seed2.pt"):
        evaluate(to_typed(compose_eval(missing), EvalConfig))


def test_an_actor_of_another_method_is_refused(compose_eval, tmp_path):
    (tmp_path / "ours").mkdir()
    shutil.copy(REFERENCE / "local" / "seed0.pt", tmp_path / "ours" / "seed0.pt")
    overrides = [*TINY_LEARNED, "methods=[ours]", "train_seeds=[0]", f"checkpoint_dir={tmp_path}"]
    with pytest.raises(ValueError, match=r"global_comm=False.*'local'.*allow_method_mismatch"):
        evaluate(to_typed(compose_eval(overrides), EvalConfig))
    allowed = to_typed(compose_eval([*overrides, "allow_method_mismatch=true"]), EvalConfig)
    assert len(evaluate(allowed)) == 1
    with pytest.raises(ValueError, match="allow_method_mismatch"):  # make_policy checks too
        make_policy(
            "ours",
            allowed.method_defs["ours"],
            TINY_ENV,
            checkpoint_dir=str(tmp_path),
            train_seed=0,
        )


def test_published_checkpoints_load_weights_only_and_match_their_method():
    from mtorch.modules import check_method, read_checkpoint

    for name, flags in {
        "ours": {},
        "ours_es": {},
        "local": {"global_comm": False},
        "nocom": {"global_comm": False, "observe_priorities": False},
        "nodynamics": {
            "global_comm": False,
            "observe_priorities": False,
            "priority_dynamics": False,
        },
    }.items():
        paths = sorted((REFERENCE / name).glob("seed*.pt"))
        assert paths, name
        for path in paths:
            check_method(read_checkpoint(path), name, MethodConfig(**flags), path)


class _RunsCode:
    def __reduce__(self):
        return (print, ("this ran while loading a checkpoint",))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path, capsys):
    from mtorch.modules import read_checkpoint

    path = tmp_path / "shared.pt"
    saved = torch.load(REFERENCE / "ours" / "seed0.pt", weights_only=True)
    torch.save({**saved, "extra": _RunsCode()}, path)
    with pytest.raises(ValueError, match=f"{path}.*weights_only=True"):
        read_checkpoint(path)
    assert "this ran" not in capsys.readouterr().out
    path.write_bytes(path.read_bytes()[:100])  # truncated
    with pytest.raises(ValueError, match=str(path)):
        read_checkpoint(path)


# --------------------------------------------------------------------------------------------
# Validation before any work
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "override,key",
    [
        ("grids.A.heavy_prob=[1.5]", "grids.A.heavy_prob"),
        ("grids.B.n_robots=[0]", "grids.B.n_robots"),
        ("grids.A.n_objects=[]", "grids.A.n_objects"),
        ("grids.B.n_robots=[60]", "grids.B"),  # too many robots for the sub-steps
        ("action=greedy", "action"),
    ],
)
def test_bad_values_name_the_key_as_typed(compose_eval, override, key):
    with pytest.raises(ValueError, match=re.escape(key)) as error:
        to_typed(compose_eval([override]), EvalConfig)
    assert "env.heavy_prob" not in str(error.value)


@pytest.mark.parametrize("override", ["env.n_objects=4", "env.heavy_prob=0.2"])
def test_an_env_override_of_a_grid_axis_says_to_override_the_grid(compose_eval, override):
    with pytest.raises(ValueError, match=r"override the grid instead, e\.g\. grids\.A\."):
        to_typed(compose_eval([override]), EvalConfig)


def test_the_cli_refuses_a_grid_axis_even_at_its_default_value():
    from mtorch.eval.__main__ import reject_grid_overrides

    for override in ("env.n_robots=3", "++env.heavy_prob=0.5"):
        with pytest.raises(ValueError, match="grids.A"):
            reject_grid_overrides([override])
    reject_grid_overrides(["grids.A.n_robots=[3]", "env.horizon=50", "grid@grids.B=b"])


def test_failures_lists_exactly_the_failed_trials_and_a_deadlock_as_a_fixed_point():
    """Every robot pulls its nearest object and never communicates; every object needs all three
    robots. A team split between the two objects waits for ever (a fixed point), one that starts
    together delivers both. The failures table lists exactly the trials evaluate_cell fails."""
    from test_ppo import Stubborn

    from mtorch.eval.failures import failures

    cfg = TransportConfig(n_robots=3, n_objects=2, heavy_prob=1.0, horizon=120)
    method = MethodConfig(policy="learned", name="stubborn")
    policy = Stubborn(cfg.n_neighbours)
    trials, seed = 24, 11
    result = evaluate_cell(cfg, method, trials, seed, policy)
    table = failures(policy, method.env_config(cfg), trials, seed, window=30)
    assert 0 < len(table) < trials
    assert len(table) == round(trials * (1 - result["SR"]))
    assert (table["end"] == "fixed point").all()
    assert table["groups"].str.count("robots").eq(2).all()  # the team split in two
    assert (table["idle_s"] >= 30).all()


def test_failures_cli_rejects_a_bad_cell(capsys):
    from mtorch.eval.failures import main

    with pytest.raises(SystemExit):
        main(["missing.pt", "--cell", "3", "6", "1.5"])
    assert "--cell 3 6 1.5" in capsys.readouterr().err
