"""MADDPG training: the CLI end to end, checkpoints, exact resume, sweeps and config checks."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.data import LazyTensorStorage, ReplayBuffer

from mtorch.algos.maddpg import STEPS, STORED_KEYS, Transitions
from mtorch.config import CONF_DIR, EvalConfig, TrainConfig, register_configs, to_typed
from mtorch.envs import TransportEnv
from mtorch.eval.evaluate import evaluate
from mtorch.modules.scripted import HandsetPolicy
from mtorch.train import train

register_configs()

TINY_TRAIN = [
    "algo=maddpg",
    "env.n_robots=2",
    "env.n_objects=3",
    "env.horizon=12",
    "algo.num_envs=4",
    "algo.collect_steps=4",
    "algo.total_frames=64",
    "algo.init_random_frames=16",
    "algo.batch_size=16",
    "algo.buffer_size=256",
    "algo.updates_per_batch=2",
    "algo.depth=2",
    "algo.num_cells=16",
    "eval_trials=2",
    "eval_horizon=30",
    "eval_every=32",
    "checkpoint_every=32",
    "progress=false",
    "threads=1",
]
"""Four collected batches of 16 frames, a tiny net, a 30-step evaluation."""


def compose_train(overrides: list[str]) -> TrainConfig:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return to_typed(compose("train", overrides=TINY_TRAIN + overrides), TrainConfig)


def run_cli(args: list[str], cwd) -> subprocess.CompletedProcess:
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mtorch.train", *args, *TINY_TRAIN],
        cwd=cwd,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    return result


def actor_params(path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["actor"]


def test_cli_trains_one_run_with_overrides(tmp_path):
    result = run_cli([f"hydra.run.dir={tmp_path}/run", "method=local", "seed=3"], tmp_path)
    assert "eval/SR=" in result.stdout
    ckpt = tmp_path / "run" / "checkpoints"
    assert {"actor.pt", "best.pt", "last.pt"} <= {p.name for p in ckpt.iterdir()}
    scalars = tmp_path / "run" / "train" / "scalars"
    assert (scalars / "train" / "R1.csv").is_file() and (scalars / "eval" / "SR.csv").is_file()
    saved = torch.load(ckpt / "last.pt", weights_only=True)
    assert saved["config"]["method"]["global_comm"] is False and saved["config"]["seed"] == 3


def test_losses_finite_and_metrics_namespaced(tmp_path):
    metrics = train(compose_train([]), tmp_path)
    for key in ("train/loss_actor", "train/loss_value"):
        assert math.isfinite(metrics[key]), key
    assert all(k.split("/")[0] in {"train", "eval", "best", "time"} for k in metrics)
    assert metrics["train/frames"] == 64 and metrics["train/updates"] > 0
    assert 0.0 <= metrics["eval/SR"] <= 1.0


@pytest.mark.parametrize("n_steps", [1, 3])
def test_resume_is_exact(tmp_path, n_steps):
    extra = [f"algo.n_steps={n_steps}"]
    train(compose_train(extra), tmp_path / "straight")
    train(compose_train(extra + ["algo.total_frames=32"]), tmp_path / "resumed")
    train(compose_train(extra + ["resume=true"]), tmp_path / "resumed")
    straight = actor_params(tmp_path / "straight" / "checkpoints" / "actor.pt")
    resumed = actor_params(tmp_path / "resumed" / "checkpoints" / "actor.pt")
    assert straight.keys() == resumed.keys()
    for key in straight:
        assert torch.equal(straight[key], resumed[key]), key


def test_n_step_transitions_sum_rewards_and_stop_at_episode_end():
    """Each stored transition carries the discounted reward of its next n steps and the
    observation and done flags n steps ahead, cut at the end of its episode."""
    n, gamma, steps = 3, 0.9, 12
    cfg = compose_train(["env.horizon=5", f"algo.n_steps={n}", f"algo.gamma={gamma}"])
    env = TransportEnv(cfg.method.env_config(cfg.env), num_envs=2, seed=0)
    rollout = env.rollout(steps, HandsetPolicy(2), break_when_any_done=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(100))
    stored = STORED_KEYS + [STEPS]
    Transitions(buffer, stored, cfg.algo, env.reward_key)(rollout.clone())
    got = buffer[:].reshape(2, steps - n)
    reward = rollout.get(("next", "agents", "reward"))
    done = rollout.get(("next", "done")).squeeze(-1)
    for b in range(2):
        for t in range(steps - n):
            window = [t + k for k in range(n)]
            ends = [s for s in window if done[b, s]]
            window = window[: window.index(ends[0]) + 1] if ends else window
            last = window[-1]
            expected = sum(gamma**k * reward[b, s] for k, s in enumerate(window))
            assert torch.allclose(got[b, t]["next", "agents", "reward"], expected)
            assert (got[b, t][STEPS] == len(window)).all()
            assert torch.equal(
                got[b, t]["next", "agents", "observation"],
                rollout[b, last]["next", "agents", "observation"],
            )
            assert got[b, t]["next", "agents", "done"].all() == bool(done[b, last])


def test_different_seeds_train_differently(tmp_path):
    train(compose_train(["seed=0"]), tmp_path / "a")
    train(compose_train(["seed=1"]), tmp_path / "b")
    a = actor_params(tmp_path / "a" / "checkpoints" / "actor.pt")
    b = actor_params(tmp_path / "b" / "checkpoints" / "actor.pt")
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_multirun_makes_one_dir_per_seed(tmp_path):
    run_cli(["-m", "seed=0,1", f"hydra.sweep.dir={tmp_path}/sweep"], tmp_path)
    for seed in (0, 1):
        assert (
            tmp_path / "sweep" / "maddpg" / "ours" / f"seed{seed}" / "checkpoints" / "actor.pt"
        ).is_file()


@pytest.mark.parametrize("override", ["algo.batchsize=4", "+algo.unknown=1", "algo.gamma=abc"])
def test_bad_algo_key_fails(override):
    with pytest.raises(Exception, match="batchsize|unknown|gamma"):
        compose_train([override])


@pytest.mark.parametrize(
    "override,match",
    [
        ("algo.gamma=1.5", "algo.gamma=1.5"),
        ("algo.batch_size=0", "algo.batch_size=0"),
        ("algo.action_margin=-0.1", "algo.action_margin=-0.1"),
        ("method=nearest", "only learned methods train"),
        ("seed=-1", "seed=-1"),
        ("eval_seed=-5", "eval_seed=-5"),
        ("threads=-1", "threads=-1"),
    ],
)
def test_bad_algo_value_fails(override, match):
    with pytest.raises(ValueError, match=match):
        compose_train([override])


def test_eval_reads_learned_checkpoints_from_run_dirs(tmp_path, compose_eval):
    cfg = compose_train(["seed=0"])
    train(cfg, tmp_path / "train" / "ours" / "seed0")
    overrides = [
        "trials=3",
        "methods=[ours,nearest_one]",
        "train_seeds=[0]",
        f"checkpoint_dir={tmp_path}/train",
        "grid@grids.A=train_cell",
        "~grids.B",
        "grids.A.n_robots=[2,4]",
        "grids.A.n_objects=[3]",
        "env.horizon=30",
    ]
    results = evaluate(to_typed(compose_eval(overrides), EvalConfig), tmp_path / "eval")
    learned = results[results.method == "ours"]
    assert list(learned.N) == [2, 4] and set(learned.seed) == {0}  # one actor runs any N
    assert (tmp_path / "eval" / "results.csv").is_file()


def test_eval_without_checkpoint_names_the_path(tmp_path, compose_eval):
    overrides = [
        "trials=2",
        "methods=[ours]",
        f"checkpoint_dir={tmp_path}/none",
        "grid@grids.A=train_cell",
        "~grids.B",
        "env.horizon=10",
    ]
    with pytest.raises(FileNotFoundError, match="none/ours/seed0.pt"):
        evaluate(to_typed(compose_eval(overrides), EvalConfig))


@pytest.mark.parametrize("expert,margin", [("handset", 0.0), ("eager_handset", 0.05)])
def test_warm_start_and_cloning_term_run(tmp_path, expert, margin):
    cfg = compose_train(
        [
            f"algo.warm_start={expert}",
            f"algo.action_margin={margin}",
            "algo.warm_start_frames=32",
            "algo.bc_weight=1.0",
            "algo.bc_anneal_frames=64",
        ]
    )
    metrics = train(cfg, tmp_path)
    assert math.isfinite(metrics["warm_start/mse"]) and math.isfinite(metrics["train/loss_bc"])
    saved = torch.load(tmp_path / "checkpoints" / "actor.pt", weights_only=True)
    assert saved["architecture"]["action_margin"] == margin  # load_actor rebuilds the same range
    nocom = dataclasses.replace(
        cfg, method=dataclasses.replace(cfg.method, global_comm=False, observe_priorities=False)
    )
    assert math.isfinite(train(nocom, tmp_path / "nocom")["warm_start/mse"])


@pytest.mark.parametrize("launcher", ["local_submitit", "local_parallel"])
def test_sweep_through_a_launcher(tmp_path, launcher):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    run_cli(
        [
            "-m",
            "seed=0,1",
            f"hydra/launcher={launcher}",
            "hydra.sweeper.max_batch_size=2",
            f"hydra.sweep.dir={tmp_path}/sweep",
        ],
        tmp_path,
    )
    for seed in (0, 1):
        assert (
            tmp_path / "sweep" / "maddpg" / "ours" / f"seed{seed}" / "checkpoints" / "actor.pt"
        ).is_file()


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(CONF_DIR) / "algo").glob("*.yaml")))
def test_every_algo_config_composes(name):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_typed(compose("train", overrides=[f"algo={name}", "algo.num_envs=8"]), TrainConfig)
    assert cfg.algo.name == name and cfg.algo.num_envs == 8  # its name, and overrides on top
