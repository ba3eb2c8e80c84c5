"""Choosing a run's actor on the grids' held-out trials (python -m mtorch.eval.select)."""

from __future__ import annotations

import pandas as pd
import pytest
import torch
from conftest import TINY_EVAL_OVERRIDES
from test_ppo import compose_ppo, weights

from mtorch.eval.evaluate import evaluate
from mtorch.eval.select import claim_cells, keep_best_runs, main
from mtorch.train import train

TINY_GRIDS = [o for o in TINY_EVAL_OVERRIDES if not o.startswith("methods=")]
"""conftest's tiny eval (two cells in grid A, one in grid B); the selection sets the methods."""


def rows(method: str, seed, cells: list[tuple[str, int, float, float]]) -> list[dict]:
    return [
        {"grid": g, "N": 3, "M": m, "P": 0.5, "method": method, "seed": seed, "trials": 100,
         "SR": sr, "TT": tt}
        for g, m, sr, tt in cells
    ]  # fmt: skip


def test_claim_cells_counts_full_success_no_slower_than_the_reference():
    ref = rows("nearest_one", None, [("A", 4, 1.0, 100.0), ("A", 6, 1.0, 100.0), ("B", 6, 1, 100)])
    early = rows("ours", 10, [("A", 4, 1.0, 99.0), ("A", 6, 1.0, 101.0), ("B", 6, 1.0, 101.0)])
    late = rows("ours", 20, [("A", 4, 1.0, 90.0), ("A", 6, 0.99, 95.0), ("B", 6, 1.0, 100.0)])
    table = claim_cells(pd.DataFrame(ref + early + late), "ours")
    assert table["seed"].tolist() == [20, 10]  # 2 cells beat 1, the lost trial notwithstanding
    assert table["cells"].tolist() == [2, 1] and table["lost"].tolist() == [1, 0]
    assert table["of"].tolist() == [3, 3]
    assert table["mean dTT (%)"].iloc[1] == pytest.approx((-1 + 1 + 1) / 3)
    tie = rows("ours", 30, [("A", 4, 1.0, 80.0), ("A", 6, 0.99, 96.0), ("B", 6, 1.0, 100.0)])
    table = claim_cells(pd.DataFrame(ref + early + late + tie), "ours")
    assert table["seed"].tolist()[:2] == [30, 20]  # same cells and losses: the faster first
    means = pd.DataFrame(ref + late).drop(columns="seed").assign(seeds=3)  # report's aggregate
    table = claim_cells(means, "ours")
    assert table["seed"].tolist() == [None] and table["lost"].tolist() == [3]


def test_keep_best_runs_keeps_the_best_chosen_actors_by_the_claim(tmp_path):
    """Each run is scored by its chosen actor (the factor's row where one was chosen); the best
    keep get kept.pt, a copy of selected.pt, and a run no longer among them loses its own."""
    columns = ["cells", "of", "lost", "mean dTT (%)"]
    scores = {0: [9, 13, 0, -1.0], 1: [11, 13, 2, -3.0], 2: [11, 13, 0, -0.5], 3: [8, 13, 0, -5]}
    for seed, row in scores.items():
        folder = tmp_path / "ours" / f"seed{seed}"
        (folder / "selection").mkdir(parents=True)
        (folder / "checkpoints").mkdir()
        (folder / "checkpoints" / "selected.pt").write_text(f"actor of seed {seed}")
        (folder / "checkpoints" / "kept.pt").write_text("kept by an earlier choice")
        # the actor's row at the training's factor; seeds 0-2 chose another (scales.csv)
        actor = row if seed == 3 else [13, 13, 0, -9.0]
        actors = pd.DataFrame([actor, [0] * 4], columns=columns).assign(frames=[2, 1])
        actors.to_csv(folder / "selection" / "selection.csv", index=False)
        if seed != 3:
            pd.DataFrame([row], columns=columns).to_csv(folder / "selection" / "scales.csv")
    table = keep_best_runs(tmp_path, "ours", [0, 1, 2, 3], keep=2)
    assert table["seed"].tolist() == [2, 1, 0, 3] and table["kept"].tolist() == [1, 1, 0, 0]
    assert table["cells"].tolist() == [11, 11, 9, 8]
    for seed in scores:
        kept = tmp_path / "ours" / f"seed{seed}" / "checkpoints" / "kept.pt"
        assert kept.is_file() == (seed in (1, 2))
        assert not kept.is_file() or kept.read_text() == f"actor of seed {seed}"


def test_select_scores_every_kept_actor_and_copies_the_best(tmp_path, capsys):
    run = tmp_path / "run"
    train(compose_ppo(["keep_evaluated=true"]), run)
    main([str(run), *TINY_GRIDS, "action=sample"])
    table = pd.read_csv(run / "selection" / "selection.csv")
    assert sorted(table["frames"]) == [32, 64, 96]
    assert set(table["of"]) == {3}
    chosen = weights(run / "checkpoints" / f"actor-{table['frames'][0]}.pt")
    selected = weights(run / "checkpoints" / "selected.pt")
    assert all(torch.equal(chosen[k], selected[k]) for k in chosen)
    results = pd.read_csv(run / "selection" / "results.csv")
    assert set(results["seed"].dropna()) == {32, 64, 96} and set(results["action"]) >= {"sample"}
    assert "selected.pt = actor-" in capsys.readouterr().out
    assert f"checkpoint_dir: {run / 'checkpoints'}" in (run / "selection/config.yaml").read_text()

    # again with the same config: the earlier choice is kept, not evaluated again
    scored = (run / "selection" / "results.csv").stat().st_mtime_ns
    main([str(run), *TINY_GRIDS, "action=sample"])
    assert "chosen before" in capsys.readouterr().out
    assert (run / "selection" / "results.csv").stat().st_mtime_ns == scored
    main([str(run), *TINY_GRIDS, "action=mean"])  # another config: chosen again
    assert "selected.pt = actor-" in capsys.readouterr().out
    assert set(pd.read_csv(run / "selection" / "results.csv")["action"]) >= {"mean"}

    # the chosen actor on other trials, through mtorch-eval's run_checkpoint
    from conftest import _compose_eval

    from mtorch.config import EvalConfig, to_typed

    overrides = [*TINY_GRIDS, "methods=[ours]", f"checkpoint_dir={tmp_path}", "train_seeds=[0]"]
    (tmp_path / "ours").mkdir()
    (tmp_path / "ours" / "seed0").symlink_to(run)
    cfg = to_typed(_compose_eval([*overrides, "run_checkpoint=selected"]), EvalConfig)
    assert len(evaluate(cfg)) == 3
    with pytest.raises(ValueError, match="run_checkpoint='selected.pt'"):
        to_typed(_compose_eval([*overrides, "run_checkpoint=selected.pt"]), EvalConfig)


def test_select_chooses_the_concentration_factor_and_evaluation_samples_at_it(tmp_path):
    run = tmp_path / "ours" / "seed0"
    train(compose_ppo(["keep_evaluated=true"]), run)
    main([str(run), *TINY_GRIDS, "action=sample", "concentration_scale=30", "scales=[1,30,1000]"])
    scales = pd.read_csv(run / "selection" / "scales.csv")
    assert sorted(scales["concentration_scale"]) == [1, 30, 1000]
    chosen = scales["concentration_scale"][0]
    saved = torch.load(run / "checkpoints" / "selected.pt", weights_only=True)
    assert saved["architecture"]["concentration_scale"] == chosen
    frames = pd.read_csv(run / "selection" / "selection.csv")["frames"][0]
    assert all(torch.equal(v, weights(run / "checkpoints" / f"actor-{frames}.pt")[k])
               for k, v in saved["actor"].items())  # fmt: skip
    held_out = pd.read_csv(run / "selection" / "scales" / "results.csv")
    assert set(held_out.loc[held_out["method"] == "ours", "action"]) == {
        "sample x1", "sample x30", "sample x1000"}  # fmt: skip
    # at the selection's own factor, the same trials and samples: the selection's row
    first = pd.read_csv(run / "selection" / "selection.csv").iloc[0]
    again = scales[scales["concentration_scale"] == 30].iloc[0]
    assert (again["cells"], again["lost"]) == (first["cells"], first["lost"])
    assert again["mean dTT (%)"] == pytest.approx(first["mean dTT (%)"])

    # mtorch-eval with no concentration_scale samples at the actor's own factor, and says so
    saved["architecture"]["concentration_scale"] = 1000.0  # whichever was chosen
    torch.save(saved, run / "checkpoints" / "selected.pt")
    from conftest import _compose_eval

    from mtorch.config import EvalConfig, to_typed

    given = [*TINY_GRIDS, "methods=[ours]", f"checkpoint_dir={tmp_path}", "train_seeds=[0]",
             "run_checkpoint=selected", "action=sample"]  # fmt: skip
    own = evaluate(to_typed(_compose_eval(given), EvalConfig))
    assert set(own["action"]) == {"sample x1000"}
    forced = evaluate(to_typed(_compose_eval([*given, "concentration_scale=1000"]), EvalConfig))
    pd.testing.assert_frame_equal(own.drop(columns="wall_s"), forced.drop(columns="wall_s"))
    as_trained = evaluate(to_typed(_compose_eval([*given, "concentration_scale=1"]), EvalConfig))
    assert not as_trained[["SR", "TT"]].equals(own[["SR", "TT"]])

    # choosing the actor again puts the kept actor back, without the factor chosen since
    main([str(run), *TINY_GRIDS, "action=sample", "concentration_scale=30"])
    saved = torch.load(run / "checkpoints" / "selected.pt", weights_only=True)
    assert saved["architecture"]["concentration_scale"] == 1


@pytest.mark.parametrize(
    "extra, match",
    [
        (["seed=0"], "seed=0 draws the test trials"),
        (["action=sample", "scales=[0,3]"], "scales=[0,3]: give a list of factors > 0"),
        (["action=sample", "scales=[]"], "give a list of factors > 0"),
        (["scales=[3,10]"], "add action=sample"),
        (["train_seeds=[1]"], "the selection sets train_seeds from the run"),
        (["env.n_robots=4"], "mtorch-eval takes N, M and P from the grids"),
    ],
)
def test_select_refuses_bad_input_before_any_work(tmp_path, capsys, extra, match):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    torch.save({}, run / "checkpoints" / "actor-8.pt")
    (run / "config.yaml").write_text("method:\n  name: ours\n")
    with pytest.raises(SystemExit):
        main([str(run), *extra])
    assert match in capsys.readouterr().err
    assert not (run / "selection").exists()


def test_select_needs_kept_actors(tmp_path, capsys):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "config.yaml").write_text("method:\n  name: ours\n")
    with pytest.raises(SystemExit):
        main([str(tmp_path)])
    assert "keep_evaluated=true" in capsys.readouterr().err
