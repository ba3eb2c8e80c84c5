"""Throughput of the evolution-strategies phase at the shipped settings (conf/algo/es.yaml).

Times ``--iterations`` ES iterations of the published Ours actor (seed 0) at the training cell (every perturbed actor
of an iteration rolls the same trials, all in one batched env) and prints seconds per iteration,
the frames (scenario steps) rolled per second, and the projected wall time of the phase
(its ``algo.es_frames`` budget at this actor's frames per iteration, or ``algo.es_iterations``
iterations if that comes first; without its held-out evaluations). For comparison it also
times the same iteration's actors rolled one after another, each in its own env.

    python benchmarks/es_throughput.py --iterations 3
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import torch
from hydra import compose, initialize_config_dir

from mtorch.config import CONF_DIR, REFERENCE_CHECKPOINTS, TrainConfig, register_configs, to_typed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=3, help="ES iterations to time")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--checkpoint", default=f"{REFERENCE_CHECKPOINTS}/ours/seed0.pt", help="actor to perturb"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from mtorch.algos.es import EvolutionStrategies, repeated_trials
    from mtorch.eval.evaluate import Population, run_trials
    from mtorch.modules.actor import load_actor

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_typed(compose("train", overrides=["algo=es"]), TrainConfig)
    algo = cfg.algo
    env_cfg = dataclasses.replace(cfg.method.env_config(cfg.env), horizon=cfg.eval_horizon)
    actor = load_actor(args.checkpoint, env_cfg)
    es = EvolutionStrategies(actor, algo, env_cfg, seed=0)

    start, frames = time.perf_counter(), 0.0
    for _ in range(args.iterations):
        frames += es.step()["es/frames"]
    per_iteration = (time.perf_counter() - start) / args.iterations

    # the same population, one actor at a time (what batching the population saves)
    population = es.params.data.expand(2 * algo.es_pairs)
    start = time.perf_counter()
    for member in range(2 * algo.es_pairs):
        env = repeated_trials(env_cfg, algo.es_trials, 1, seed=0)
        run_trials(env, Population(actor, population[member : member + 1], [algo.es_trials]))
    sequential = time.perf_counter() - start

    print(
        f"settings: es_pairs={algo.es_pairs} (x2 actors) es_trials={algo.es_trials} "
        f"horizon={env_cfg.horizon} threads={args.threads}"
    )
    print(f"s per iteration, batched     {per_iteration:>8.1f}")
    print(f"s per iteration, one by one  {sequential:>8.1f}   (rolled once)")
    print(f"frames/s (batched)           {frames / args.iterations / per_iteration:>8,.0f}")
    iterations = algo.es_iterations
    if algo.es_frames:
        iterations = min(iterations, math.ceil(algo.es_frames * args.iterations / frames))
    print(f"projected {iterations} iterations   {iterations * per_iteration / 60:>8.1f} min")


if __name__ == "__main__":
    main()
