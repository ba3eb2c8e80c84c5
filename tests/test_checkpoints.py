"""Checkpoints and run folders: what survives a crash, what a resume refuses, and what a rejected
config leaves on disk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
import torch
from test_train import TINY_TRAIN, actor_params, compose_train

from mtorch.train import train


def scalar_steps(run, name: str) -> list[int]:
    path = run / "train" / "scalars" / name
    return [int(float(line.split(",")[0])) for line in path.read_text().splitlines()]


def test_resume_with_another_config_names_the_keys(tmp_path):
    train(compose_train(["algo.total_frames=32"]), tmp_path)
    with pytest.raises(ValueError, match=r"seed: 0 -> 1.*|algo.gamma"):
        train(compose_train(["seed=1", "resume=true"]), tmp_path)
    with pytest.raises(ValueError, match=r"algo.gamma: 0.99 -> 0.9"):
        train(compose_train(["algo.gamma=0.9", "resume=true"]), tmp_path)
    # a longer budget is a resume, not another config
    assert train(compose_train(["resume=true"]), tmp_path)["train/frames"] == 64


@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_a_damaged_checkpoint_is_named(tmp_path, damage):
    train(compose_train(["algo.total_frames=32"]), tmp_path)
    last = tmp_path / "checkpoints" / "last.pt"
    data = last.read_bytes()
    last.write_bytes(b"" if damage == "empty" else data[: len(data) // 2])
    with pytest.raises(ValueError, match=f"cannot read checkpoint {last}"):
        train(compose_train(["resume=true"]), tmp_path)


def test_a_truncated_replay_buffer_is_detected(tmp_path):
    train(compose_train(["algo.total_frames=32"]), tmp_path)
    folder = next((tmp_path / "checkpoints").glob("buffer-*"))
    victim = max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[:10])
    with pytest.raises(ValueError, match=f"replay buffer {folder}.*incomplete or damaged"):
        train(compose_train(["resume=true"]), tmp_path)


def test_the_buffer_checkpoint_holds_what_is_stored_not_the_capacity(tmp_path):
    """32 transitions in a buffer of capacity 1e6: the dump is the 32, and a resume reads them."""
    train(compose_train(["algo.total_frames=32", "algo.buffer_size=1000000"]), tmp_path)
    small = _folder_bytes(next((tmp_path / "checkpoints").glob("buffer-*")))
    train(compose_train(["algo.total_frames=64", "algo.buffer_size=1000000"]), tmp_path / "b")
    double = _folder_bytes(next((tmp_path / "b" / "checkpoints").glob("buffer-*")))
    assert small < 200_000 and 1.5 < double / small < 2.5, (small, double)
    run = train(compose_train(["resume=true", "algo.buffer_size=1000000"]), tmp_path)
    assert run["train/frames"] == 64


def _folder_bytes(folder) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


class RunsCode:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    train(compose_train(["algo.total_frames=32"]), tmp_path)
    last = tmp_path / "checkpoints" / "last.pt"
    saved = torch.load(last, weights_only=True)
    saved["payload"] = RunsCode()
    torch.save(saved, last)
    with pytest.raises(ValueError, match="cannot read checkpoint.*"):
        train(compose_train(["resume=true"]), tmp_path)


def test_a_stray_buffer_from_a_crashed_save_is_ignored(tmp_path):
    """A crash after the new buffer folder is written but before last.pt names it: the resume
    reads the folder last.pt names, and is exact."""
    train(compose_train([]), tmp_path / "straight")
    run = tmp_path / "resumed"
    train(compose_train(["algo.total_frames=32"]), run)
    stray = run / "checkpoints" / "buffer-48"
    stray.mkdir()
    (stray / "storage").write_bytes(b"half written")
    train(compose_train(["resume=true"]), run)
    a = actor_params(tmp_path / "straight" / "checkpoints" / "actor.pt")
    b = actor_params(run / "checkpoints" / "actor.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [p.name for p in (run / "checkpoints").glob("buffer*")] == ["buffer-64"]


def test_metrics_after_a_resume_hold_each_frame_once(tmp_path):
    train(compose_train(["algo.total_frames=48", "checkpoint_every=32"]), tmp_path)
    # the run logged frames 16..48, its last checkpoint is at 48: fake a kill after frame 32
    saved_steps = scalar_steps(tmp_path, "train/sigma.csv")
    assert saved_steps == [16, 32, 48]
    train(compose_train(["resume=true"]), tmp_path)
    steps = scalar_steps(tmp_path, "train/sigma.csv")
    assert steps == sorted(set(steps)) == [16, 32, 48, 64]


def run_cli(args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mtorch.train", *TINY_TRAIN, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_a_rejected_config_touches_nothing(tmp_path):
    run = tmp_path / "run"
    ok = run_cli([f"hydra.run.dir={run}"], tmp_path)
    assert ok.returncode == 0, ok.stderr[-3000:]
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    bad = run_cli([f"hydra.run.dir={run}", "env.light_mass=-1"], tmp_path)
    # one line that names the value, a usage error's status, no traceback
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].startswith("mtorch-train: error: env.light_mass=-1")
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before
    fresh = run_cli([f"hydra.run.dir={tmp_path}/fresh", "env.light_mass=-1"], tmp_path)
    assert fresh.returncode != 0 and not (tmp_path / "fresh").exists()


TINY_ES = ["algo.es_iterations=3", "algo.es_trials=3", "algo.es_pairs=2", "algo.es_eval_every=2"]
KILLS = [  # (crash point, the pass at which the run dies)
    ("iteration", 2),  # between two collected batches
    ("checkpoint.buffer", 1),  # the new buffer written, last.pt not yet
    ("atomic_write", 3),  # inside a file write, before its rename
    ("es.iteration", 2),  # inside the ES phase, before es.pt
]
SLOW_KILLS = KILLS + [("atomic_write", k) for k in (1, 2, 5, 8, 11)] + [("iteration", 4)]


def run_killed(tmp_path, kills) -> tuple[int, int]:
    """Run the tiny MADDPG + ES training; each of ``kills`` SIGKILLs the run at its crash point
    (mtorch.io.crash_point) and the next run resumes; a last run finishes. Returns (kills that
    happened, kills tried)."""
    run = tmp_path / "killed"
    args = [f"hydra.run.dir={run}", "resume=true", *TINY_ES]
    survived = 0
    for point, count in kills:
        env = {**os.environ, "MTORCH_CRASH_AT": f"{point}:{count}"}
        result = subprocess.run(
            [sys.executable, "-m", "mtorch.train", *TINY_TRAIN, *args],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
            check=False,
        )
        assert result.returncode in (0, -signal.SIGKILL), result.stderr[-3000:]
        survived += result.returncode == -signal.SIGKILL
    finish = run_cli(args, tmp_path)
    assert finish.returncode == 0, finish.stderr[-3000:]
    return survived, len(kills)


def check_kills(tmp_path, kills, every: bool = True) -> None:
    """The killed-and-resumed run ends with the uninterrupted run's actors. With ``every``, each
    kill must have hit the run; otherwise a kill at a point that the resumed run, nearer its
    end, no longer passes that often is a run that finished."""
    straight = tmp_path / "straight"
    result = run_cli([f"hydra.run.dir={straight}", *TINY_ES], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    killed, tried = run_killed(tmp_path, kills)
    print(f"kills survived: {killed} of {tried} tried")
    assert killed == tried if every else killed >= tried // 2
    for name in ("actor.pt", "best.pt"):
        a = actor_params(straight / "checkpoints" / name)
        b = actor_params(tmp_path / "killed" / "checkpoints" / name)
        assert all(torch.equal(a[k], b[k]) for k in a), (name, f"{killed}/{tried} kills")


def test_sigkill_at_crash_points_then_resume_gives_the_same_actor(tmp_path):
    check_kills(tmp_path, KILLS)


@pytest.mark.slow
def test_sigkill_at_many_crash_points(tmp_path):
    check_kills(tmp_path, SLOW_KILLS, every=False)
