"""The whole pipeline on a tiny sweep: train runs, evaluation, report; skipping and failures."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from omegaconf import OmegaConf

from mtorch.config import CONF_DIR, compose_config, to_typed
from mtorch.reproduce import ReproduceConfig, check, reproduce

TINY_TRAIN = [
    "env.n_robots=2",
    "env.n_objects=3",
    "env.horizon=12",
    "algo.num_envs=4",
    "algo.collect_steps=4",
    "algo.total_frames=32",
    "algo.buffer_size=256",
    "algo.batch_size=16",
    "algo.warm_start_frames=16",
    "algo.critic_warmup_frames=16",
    "algo.depth=2",
    "algo.num_cells=16",
    "eval_trials=2",
    "eval_horizon=20",
    "eval_every=16",
    "algo.es_iterations=2",
    "algo.es_pairs=1",
    "algo.es_trials=2",
]
TINY_EVAL = [
    "trials=4",
    "jobs=1",
    "env.horizon=40",
    "grids.A.n_robots=[2]",
    "grids.A.n_objects=[2,3]",
    "grids.B.n_robots=[2]",
    "grids.B.n_objects=[3]",
    "grids.B.heavy_prob=[0.0,1.0]",
]


def test_tiny_sweep_end_to_end_skips_and_reports_failures(tmp_path):
    cfg = ReproduceConfig(
        algo="es",
        methods=["ours", "local"],
        seeds=[0, 1],
        train_overrides=TINY_TRAIN,
        eval_methods=["ours", "local", "nearest_one"],
        eval_overrides=TINY_EVAL,
    )
    # one run is broken on purpose: a corrupt checkpoint that its resume cannot read
    broken = tmp_path / "train" / "local" / "seed1" / "checkpoints"
    broken.mkdir(parents=True)
    (broken / "last.pt").write_text("not a checkpoint")

    summary = reproduce(cfg, tmp_path)
    first_train_s = summary["timing"]["train_s"]
    assert summary["failed"] == [str(tmp_path / "train" / "local" / "seed1" / "stdout.log")]
    for method, seed in [("ours", 0), ("ours", 1), ("local", 0)]:
        assert (tmp_path / "train" / method / f"seed{seed}" / "checkpoints" / "actor.pt").is_file()
    assert json.loads((tmp_path / "timing.json").read_text())["failed"] == summary["failed"]

    evaluated = (tmp_path / "eval" / "results.csv").read_text()
    assert "ours" in evaluated and "nearest_one" in evaluated and "local" not in evaluated

    # repair the broken run and rerun: it trains, the finished runs are skipped
    (broken / "last.pt").unlink()
    finished = tmp_path / "train" / "ours" / "seed0" / "checkpoints" / "actor.pt"
    stamp = finished.stat().st_mtime_ns
    published = tmp_path / "published"
    summary = reproduce(dataclasses.replace(cfg, publish=str(published)), tmp_path)
    assert summary["failed"] == []
    assert finished.stat().st_mtime_ns == stamp
    assert summary["timing"]["train_s"] > first_train_s  # the training time adds up
    assert "local" in (tmp_path / "eval" / "results.csv").read_text()

    report = tmp_path / "report"
    for name in ("results.csv", "aggregate.csv", "grid_a.md", "grid_b.tex", "tables.tex"):
        assert (report / name).is_file(), name
    assert (report / "figures" / "training_curves.png").stat().st_size > 10_000
    assert (report / "figures" / "trajectories.png").is_file()
    assert (report / "training_curves.csv").is_file()
    for name in ("timing.json", "grid_a.md", "training_curves.csv", "figures/sr_tt_vs_m.png"):
        assert (published / name).is_file(), name
    page = (published / "report.md").read_text()  # names the published folder, not the run's
    assert f"[`{published}/`](./)" in page and str(report) not in page
    for method, seed in [("ours", 0), ("ours", 1), ("local", 0), ("local", 1)]:
        actor = published / "checkpoints" / method / f"seed{seed}.pt"
        assert (
            actor.is_file()
            and (published / "configs" / "train" / method / f"seed{seed}.yaml").is_file()
        )
    tex = (report / "tables.tex").read_text()
    assert tex.count("\\begin{tabular}") == tex.count("\\end{tabular}") >= 2


def test_select_chooses_on_the_grids_and_publishes_the_chosen_actor(tmp_path):
    """Each run's actor and factor chosen on held-out trials, the better of two seeds kept
    (keep_seeds), and only it evaluated on the test trials and published."""
    from test_ppo import TINY_PPO, weights

    cfg = ReproduceConfig(
        methods=["ours"],
        seeds=[0, 1],
        select=True,
        keep_seeds=1,
        select_scales=[1.0, 1000.0],
        train_overrides=[o for o in TINY_PPO if not o.startswith(("algo=", "progress", "threads"))],
        eval_methods=["ours", "nearest_one"],
        eval_overrides=[*TINY_EVAL, "seed=7", "action=sample", "concentration_scale=30"],
        publish=str(tmp_path / "published"),
    )
    summary = reproduce(cfg, tmp_path)
    assert summary["failed"] == [] and summary["timing"]["select_s"] > 0
    seeds = pd.read_csv(tmp_path / "seeds.csv")
    assert seeds["kept"].tolist() == [True, False] and sorted(seeds["seed"]) == [0, 1]
    kept, dropped = seeds["seed"]
    assert not (tmp_path / "train" / "ours" / f"seed{dropped}" / "checkpoints" / "kept.pt").exists()
    run = tmp_path / "train" / "ours" / f"seed{kept}"
    assert len(list((run / "checkpoints").glob("actor-*.pt"))) == 3  # kept_evaluated
    chosen = pd.read_csv(run / "selection" / "selection.csv")["frames"][0]
    actions = set(pd.read_csv(run / "selection" / "results.csv")["action"])
    assert actions == {"sample x30", "scripted"}  # the actor chosen at the evaluation's factor
    assert "seed: 1000003" in (run / "selection" / "config.yaml").read_text()  # not the test's 7
    factor = pd.read_csv(run / "selection" / "scales.csv")["concentration_scale"][0]
    evaluated = (tmp_path / "eval" / "config.yaml").read_text()
    assert "run_checkpoint: kept" in evaluated and "seed: 7" in evaluated
    assert "concentration_scale: null" in evaluated  # each actor at its chosen factor
    ours = pd.read_csv(tmp_path / "eval" / "results.csv").query("method == 'ours'")
    assert set(ours["action"]) == {"sample" if factor == 1 else "sample x1000"}
    assert set(ours["seed"]) == {kept}  # the dropped run is not evaluated
    published = tmp_path / "published"
    saved = torch.load(published / "checkpoints" / "ours" / f"seed{kept}.pt")
    assert saved["architecture"]["concentration_scale"] == factor
    actor = weights(published / "checkpoints" / "ours" / f"seed{kept}.pt")
    chosen = weights(run / "checkpoints" / f"actor-{chosen}.pt")
    assert all(torch.equal(actor[k], chosen[k]) for k in chosen)
    assert not (published / "checkpoints" / "ours" / f"seed{dropped}.pt").exists()
    assert (published / "selection" / "ours" / f"seed{kept}.csv").is_file()
    assert (published / "selection" / "seeds.md").is_file()
    scores = pd.read_csv(published / "selection" / "ours" / f"seed{kept}_scales.csv")
    assert set(scores["concentration_scale"]) == {1.0, 1000.0}


def test_cli_rejects_a_bad_method():
    result = subprocess.run(
        [sys.executable, "-m", "mtorch.reproduce", "methods=[nearest]"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.startswith("mtorch-reproduce: error: methods=['nearest']: only learned")


@pytest.mark.parametrize(
    "changes,shown",
    [
        ({"train_overrides": ["algo.lr=-1"]}, r"train_overrides=\['algo.lr=-1'\]: algo.lr=-1.0"),
        ({"train_overrides": ["algo.lrr=1"]}, "algo.lrr"),
        ({"eval_overrides": ["trials=0"]}, "eval_overrides=.*trials=0"),
        ({"seeds": [0, -1]}, r"seeds=\[0, -1\]"),
        ({"select_scales": [3.0]}, r"select_scales=\[3.0\] needs select=true"),
        ({"select": True, "select_scales": [0.0]}, "every factor must be > 0"),
        ({"keep_seeds": 1}, "keep_seeds=1 needs select=true"),
        ({"select": True, "keep_seeds": 2}, r"keep_seeds=2 must be in \[0, 1\]"),
    ],
)
def test_bad_overrides_fail_before_any_run(tmp_path, changes, shown):
    """A value every run would reject is refused once, before a run starts, naming it."""
    with pytest.raises(ValueError, match=shown):
        reproduce(ReproduceConfig(**{"methods": ["ours"], "seeds": [0], **changes}), tmp_path)
    assert not (tmp_path / "train").exists()


@pytest.mark.parametrize(
    "preset", sorted(path.stem for path in (Path(CONF_DIR) / "preset").glob("*.yaml"))
)
def test_every_preset_passes_the_check_before_any_run(tmp_path, preset):
    """A preset whose recipe, method or override a run would refuse fails here, not hours in."""
    cfg = to_typed(compose_config("reproduce", [f"preset={preset}"]), ReproduceConfig)
    check(cfg, tmp_path)
    assert cfg.methods and cfg.eval_methods


# Each published folder's training and the preset the docs say reproduces it.
PUBLISHED = [
    ("reference", "outputs/reference"),
    ("reference_es", "outputs/reference"),
    ("reference_sampled", "outputs/reference/sampled_selection"),
    ("reference_mix", "outputs/reference/ours_mix"),
    ("reference_mix_local", "outputs/reference/ours_mix_local"),
    ("reference_mix_ablations", "outputs/reference/ours_mix_ablations"),
]
# Settings of the run, not of the recipe: what it prints, keeps on disk and runs on.
RUN_ONLY = {"threads", "progress", "resume", "keep_evaluated"}


def _leaves(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


@pytest.mark.parametrize("preset, folder", PUBLISHED)
def test_a_preset_still_composes_the_training_configs_it_published(preset, folder):
    """A changed default (say algo.epochs) must not silently change what a documented preset
    reproduces: every setting recorded in a published training config is what the preset
    composes today, and its selection tried the factors the preset tries. Fields added since a
    publication are absent from its configs and skipped."""
    cfg = to_typed(compose_config("reproduce", [f"preset={preset}"]), ReproduceConfig)
    root = Path(__file__).parents[1] / folder / "configs" / "train"
    for method in cfg.methods:
        for seed in cfg.seeds:
            published = _leaves(yaml.safe_load((root / method / f"seed{seed}.yaml").read_text()))
            overrides = [f"method={method}", f"seed={seed}", f"algo={cfg.algo}"]
            composed = compose_config("train", [*overrides, *cfg.train_overrides])
            composed = _leaves(OmegaConf.to_container(composed, resolve=True))
            changed = {
                key: (value, composed.get(key, "<gone>"))
                for key, value in published.items()
                if key not in RUN_ONLY and composed.get(key, "<gone>") != value
            }
            assert not changed, f"{method} seed {seed}: (published, composed) {changed}"
    # and it chooses the actors as they were chosen: on the grids, at the factors tried there
    selection = Path(__file__).parents[1] / folder / "selection"
    assert cfg.select == selection.is_dir()
    tried = {
        k for f in selection.glob("*/*_scales.csv") for k in pd.read_csv(f).concentration_scale
    }
    assert tried == set(cfg.select_scales), f"{folder} tried the factors {sorted(tried)}"


def test_a_recipe_method_is_not_trained_by_another_recipe(tmp_path):
    """ours_es names imitation + ES: training it with MAPPO would publish another recipe under
    its name, so that is refused before any run starts; an already trained run is only read."""
    cfg = ReproduceConfig(methods=["ours_es"], seeds=[0], algo="mappo")
    with pytest.raises(ValueError, match=r"methods=\[ours_es\].*trains with algo=es"):
        reproduce(cfg, tmp_path)
    assert not (tmp_path / "train").exists()
    mixed = ReproduceConfig(methods=["ours_mappo_es"], seeds=[0], algo="mappo")
    with pytest.raises(ValueError, match="algo.es_iterations"):
        reproduce(mixed, tmp_path)


def test_the_example_episode_acts_as_the_evaluation_did(stochastic_checkpoint, tmp_path):
    from omegaconf import OmegaConf

    from mtorch.config import MethodConfig
    from mtorch.eval.figures import episode_title
    from mtorch.eval.report import example_episode

    stochastic_checkpoint(tmp_path / "train", "ours", MethodConfig())
    evaluated = tmp_path / "eval" / "config.yaml"
    evaluated.parent.mkdir()
    episodes = []
    for action, scale in [("mean", None), ("sample", 30.0), ("sample", 30.0)]:
        OmegaConf.save({"action": action, "concentration_scale": scale}, evaluated)
        episodes.append(example_episode(tmp_path / "train", ["local", "ours"], 0, evaluated))
    mean, sampled, again = episodes
    assert "(training seed 0, mean action)" in episode_title(mean)
    assert "(training seed 0, sampled actions x30)" in episode_title(sampled)
    assert (sampled["robot_pos"] == again["robot_pos"]).all()  # the draws are seeded
    assert (
        sampled["robot_pos"].shape != mean["robot_pos"].shape
        or not (sampled["robot_pos"] == mean["robot_pos"]).all()
    )
