"""Hyper-parameter search: the objective mtorch-train returns, and +search=maddpg through Hydra's
Optuna sweeper and the basic (local) launcher on a tiny budget."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
import yaml
from hydra import compose, initialize_config_dir

from mtorch.config import CONF_DIR
from mtorch.search import FAILURE_TIME, objective

TINY = [
    "env.n_robots=2",
    "env.n_objects=2",
    "env.horizon=12",
    "algo.num_envs=4",
    "algo.collect_steps=4",
    "algo.total_frames=64",
    "algo.init_random_frames=16",
    "algo.anneal_frames=64",
    "algo.batch_size=16",
    "algo.buffer_size=256",
    "algo.depth=2",
    "algo.num_cells=16",
    "eval_trials=2",
    "eval_horizon=30",
    "eval_every=64",
    "checkpoint_every=64",
]


def test_objective_counts_failures_as_the_es_cost_does():
    assert objective({"eval/SR": 1.0, "eval/TT": 120.0}) == 120.0
    # half solved in 100 s, half failed: the mean of the per-trial costs
    assert objective({"eval/SR": 0.5, "eval/TT": 100.0}) == 0.5 * 100.0 + 0.5 * FAILURE_TIME
    assert objective({"eval/SR": 0.0, "eval/TT": math.nan}) == FAILURE_TIME
    assert objective({"eval/SR": 0.25, "eval/TT": 80.0}, failure_time=600.0) == 20.0 + 450.0


@pytest.mark.parametrize(
    "name,searched",
    [
        ("maddpg", {"algo.actor_lr", "algo.critic_lr", "algo.tau", "algo.sigma_init"}),
        ("mappo", {"algo.lr", "algo.entropy_coef", "algo.clip_epsilon", "algo.epochs"}),
    ],
)
def test_search_presets_compose_and_search_algo_fields(compose_train_search, name, searched):
    cfg = compose_train_search(name)
    params = cfg.hydra.sweeper.params
    assert cfg.hydra.sweeper._target_.endswith("OptunaSweeper")
    assert cfg.hydra.sweeper.direction == "minimize"
    assert searched <= set(params) and cfg.algo.name == name
    for key in params:  # every searched key is a field of the algorithm's config
        assert key.split(".", 1)[1] in cfg.algo, key


@pytest.fixture
def compose_train_search():
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")

    def compose_search(name: str):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose("train", overrides=[f"+search={name}"], return_hydra_config=True)

    return compose_search


def test_optuna_search_runs_trials_through_the_local_launcher(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    sweep_dir = tmp_path / "search"
    command = [
        sys.executable,
        "-m",
        "mtorch.train",
        "-m",
        "+search=maddpg",
        "hydra.sweeper.n_trials=3",
        "hydra.sweeper.sampler.n_startup_trials=2",
        f"hydra.sweep.dir={sweep_dir}",
        *TINY,
    ]
    env = {**os.environ, "HYDRA_FULL_ERROR": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        command, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600, check=False
    )
    assert done.returncode == 0, done.stderr[-4000:]
    results = yaml.safe_load((sweep_dir / "optimization_results.yaml").read_text())
    assert results["name"] == "optuna"
    assert {"algo.actor_lr", "algo.critic_lr", "algo.tau", "algo.sigma_init"} <= set(
        results["best_params"]
    )
    # each trial is its own run dir, and the best value is one of the trials' printed costs
    costs = [line for line in done.stdout.splitlines() if "eval/cost=" in line]
    assert len(costs) == 3, done.stdout[-4000:]
    printed = [float(line.split("eval/cost=")[1].split()[0]) for line in costs]
    assert results["best_value"] == pytest.approx(min(printed), rel=1e-3)
    for trial in range(3):
        assert (sweep_dir / str(trial) / "checkpoints" / "actor.pt").is_file()
