"""Training throughput at the shipped settings of an algorithm (conf/algo/<algo>.yaml).

Runs ``mtorch.train.train`` for ``--frames`` frames and prints collected frames/s, the update
rate and the projected wall time of the study's budget (2e5 episodes x 150 steps = 3e7 frames).
Targets: that budget in at most 30 minutes on 2 CPU cores (the learning issue), 15 minutes (the
speed issue). Also prints a checksum of the trained
actor's parameters: a speed change that leaves the results as they were leaves it as it was
(run this script against an older commit with ``PYTHONPATH=<its worktree>`` to compare).

    python benchmarks/train_throughput.py --algo maddpg --frames 400000
    python benchmarks/train_throughput.py --algo mappo --frames 262144 --threads 2
    python benchmarks/train_throughput.py --algo mappo --frames 262144 --threads 2 \
        env.fused_kernel=true matmul_precision=medium     # the fused env, oneDNN's products
"""

from __future__ import annotations

import argparse
import hashlib
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from mtorch.config import CONF_DIR, AlgoConfig, PPOConfig, TrainConfig, to_typed

STUDY_FRAMES = 200_000 * 150
TARGET_MINUTES = (30.0, 15.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="maddpg", help="a conf/algo/ choice (maddpg, mappo, …)")
    parser.add_argument("--frames", type=int, default=400_000, help="frames to run")
    parser.add_argument(
        "--method", default="ours", choices=["ours", "local", "nocom", "nodynamics"]
    )
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("overrides", nargs="*", help="further config overrides, e.g. algo.epochs=2")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from mtorch.train import train  # after set_num_threads

    overrides = [
        f"algo={args.algo}",
        f"method={args.method}",
        f"algo.total_frames={args.frames}",
        f"eval_every={10**12}",
        f"checkpoint_every={10**12}",
        "eval_trials=1",
        "progress=false",
        *args.overrides,
    ]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        composed = compose("train", overrides=overrides)
        if isinstance(to_typed(composed, TrainConfig).algo, AlgoConfig):
            shipped = AlgoConfig()  # shorten MADDPG's random start and buffer to the run
            composed = compose(
                "train",
                overrides=[
                    *overrides,
                    f"algo.init_random_frames={min(shipped.init_random_frames, args.frames // 4)}",
                    f"algo.buffer_size={min(shipped.buffer_size, args.frames)}",
                ],
            )
        cfg = to_typed(composed, TrainConfig)
    algo = cfg.algo
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        metrics = train(cfg, out)
        wall = time.perf_counter() - start
        actor = torch.load(Path(out) / "checkpoints" / "actor.pt", weights_only=True)["actor"]
    checksum = hashlib.sha256()
    for name in sorted(actor):
        checksum.update(actor[name].numpy().tobytes())
    frames = metrics["train/frames"]
    collect, update = metrics["time/collect_s"], metrics["time/update_s"]
    if isinstance(algo, PPOConfig):
        per_frame = (collect + update) / frames  # every frame is collected and learned from
        settings = (
            f"num_envs={algo.num_envs} rollout_steps={algo.rollout_steps} epochs={algo.epochs} "
            f"minibatch_size={algo.minibatch_size}"
        )
        rate = f"learned frames/s     {frames * algo.epochs / max(update, 1e-9):>12,.0f}"
    else:  # collection scales with frames, updates with the frames that are learned from
        learning_frames = frames - algo.init_random_frames
        per_frame = collect / frames + update / max(learning_frames, 1)
        settings = (
            f"num_envs={algo.num_envs} frames_per_batch={algo.frames_per_batch} "
            f"batch_size={algo.batch_size} updates_per_batch={algo.updates_per_batch}"
        )
        rate = f"optimiser steps/s     {metrics['train/updates'] / max(update, 1e-9):>12,.1f}"
    projected = STUDY_FRAMES * per_frame
    print(
        f"algo={args.algo} {settings} threads={args.threads} "
        f"matmul_precision={cfg.matmul_precision}"
    )
    print(f"frames run            {frames:>12,d}   ({wall:.1f} s wall)")
    print(f"collected frames/s    {frames / collect:>12,.0f}")
    print(rate)
    print(f"frames/s overall      {frames / (collect + update):>12,.0f}")
    verdicts = ", ".join(
        f"{target:.0f} min: {'met' if projected / 60 <= target else 'NOT met'}"
        for target in TARGET_MINUTES
    )
    print(f"projected 3e7 frames  {projected / 60:>12.1f} min   (targets {verdicts})")
    print(f"actor checksum        {checksum.hexdigest()[:16]}")


if __name__ == "__main__":
    main()
