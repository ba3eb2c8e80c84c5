"""One PPO optimiser step of the shipped MAPPO recipe: loss forward and backward on one minibatch,
eager and under ``torch.compile`` (inductor), with the ops that take the time.

Collects one batch with the shipped settings (conf/algo/mappo.yaml), computes GAE once, then
times ``--steps`` forward+backward passes of ``MAPPOLoss`` on its first minibatch, alternating
eager and compiled for ``--rounds`` rounds; the compile (its first calls, while dynamo
recompiles) is timed apart. Then the eager step's ten costliest ops (torch.profiler, self CPU
time), and its matrix-product floor: the step's matmul FLOPs (the profiler's count of its
products, forward and backward), the rate its ``mm`` and ``addmm`` reach, the rate of one large
square ``mm`` on the same threads (what the cores can do), and the update time of the study's
3e7 frames at that rate with nothing else in a step.

    python benchmarks/ppo_update.py --threads 2
    python benchmarks/ppo_update.py --threads 2 --recompile-limit 64   # no fallback to eager
    python benchmarks/ppo_update.py --threads 1 --no-compile
    python benchmarks/ppo_update.py --threads 2 --no-compile matmul_precision=medium   # oneDNN
    python benchmarks/ppo_update.py --threads 2 --no-compile --torch-beta   # torch's Beta beside

``--torch-beta`` also times each round with ``torch.distributions.Beta`` in the policy head
instead of its own (mtorch/modules/policy.py), alternating in this one process, and checks that
both give the same loss and gradients bit for bit.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import torch
from hydra import compose, initialize_config_dir
from train_throughput import STUDY_FRAMES  # the benchmark beside this one

from mtorch.config import CONF_DIR, TrainConfig, to_typed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--steps", type=int, default=10, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-compile", action="store_true", help="eager only")
    parser.add_argument(
        "--recompile-limit",
        type=int,
        default=None,
        help="dynamo's recompile limit (default: torch's, after which it falls back to eager)",
    )
    parser.add_argument(
        "--torch-beta",
        action="store_true",
        help="also time torch's Beta distribution in the head, alternating with its own",
    )
    parser.add_argument(
        "overrides", nargs="*", help="config overrides, e.g. algo.minibatch_size=1024"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from mtorch.algos.ppo import PPO
    from mtorch.envs import TransportEnv
    from mtorch.train import training_cells

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_typed(compose("train", overrides=["algo=mappo", *args.overrides]), TrainConfig)
    torch.set_float32_matmul_precision(cfg.matmul_precision)  # as mtorch.train.train does
    torch.manual_seed(0)
    env_cfg = training_cells(cfg)[0]
    learner = PPO(cfg.algo, [TransportEnv(env_cfg, num_envs=cfg.algo.num_envs, seed=0)], "cpu")
    learner.start()
    cell = learner.cells[0]
    data = next(cell.batches)
    with torch.no_grad():
        cell.loss.value_estimator(data)
    minibatch = data.select(*learner.trained_keys).reshape(-1)[: cfg.algo.minibatch_size]
    learner.close()

    def step(batch) -> torch.Tensor:
        losses = cell.loss(batch)
        total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
        total.backward()
        return total.detach()

    def timed(fn) -> float:
        for p in learner.parameters:
            p.grad = None
        start = time.perf_counter()
        for _ in range(args.steps):
            for p in learner.parameters:
                p.grad = None
            fn(minibatch)
        return (time.perf_counter() - start) / args.steps * 1e3

    step(minibatch)  # warm-up
    if cfg.matmul_precision != "highest":
        print(
            f"loss and gradients at {cfg.matmul_precision} against highest: largest difference "
            f"{precision_difference(cell.loss, minibatch, learner.parameters, cfg):.1e} of each "
            "tensor's largest value (bfloat16 products would be about 1e-2)"
        )
    print(
        f"minibatch of {minibatch.numel()} transitions x {env_cfg.n_robots} robots, "
        f"threads={args.threads}, matmul_precision={cfg.matmul_precision}"
    )
    compiled = None
    if not args.no_compile:
        if args.recompile_limit is not None:
            torch._dynamo.config.recompile_limit = args.recompile_limit
        compiled = torch.compile(step)
        start = time.perf_counter()
        same = torch.allclose(compiled(minibatch), step(minibatch), rtol=1e-4)
        for _ in range(10):  # dynamo recompiles a few times before it settles
            compiled(minibatch)
        print(f"compile (first 11 calls) {time.perf_counter() - start:8.1f} s   same loss: {same}")
    if args.torch_beta:
        same = same_with_torch_beta(cell.loss, minibatch, learner.parameters)
        print(f"torch's Beta in the head, the same loss and gradients: {same}")
    for index in range(args.rounds):
        line = f"round {index}: eager {timed(step):7.1f} ms/step"
        if args.torch_beta:
            with torch_beta():
                line += f"   eager, torch's Beta {timed(step):7.1f} ms/step"
        if compiled is not None:
            line += f"   compiled {timed(compiled):7.1f} ms/step"
        print(line)

    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.steps):
            step(minibatch)
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events)
    print(f"eager, the costliest ops (self CPU time over {args.steps} steps):")
    for event in events[:10]:
        share = event.self_cpu_time_total / total
        print(
            f"  {event.key:36s} {event.self_cpu_time_total / 1e3 / args.steps:7.2f} ms/step {share:6.1%}"
        )
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True, with_flops=True) as count:
        step(minibatch)  # apart: recording the shapes slows the ops
    matmul_floor(
        sum(e.flops for e in count.key_averages() if e.key in MATMULS),
        sum(e.self_cpu_time_total for e in events if e.key in MATMULS) / 1e6 / args.steps,
        cfg.algo,
    )


MATMULS = ("aten::mm", "aten::addmm", "aten::bmm")


@contextlib.contextmanager
def torch_beta():
    """Within: the policy head draws and scores with ``torch.distributions.Beta``."""
    from mtorch.modules import policy

    own = policy._Beta
    policy._Beta = torch.distributions.Beta
    try:
        yield
    finally:
        policy._Beta = own


def loss_and_gradients(loss, minibatch, parameters) -> list[torch.Tensor]:
    """The step's total loss on ``minibatch`` and its gradients with respect to ``parameters``."""
    losses = loss(minibatch)
    total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
    return [total.detach(), *torch.autograd.grad(total, parameters)]


def same_with_torch_beta(loss, minibatch, parameters) -> bool:
    """Whether the step's loss and gradients with torch's Beta equal the head's, bit for bit."""
    ours = loss_and_gradients(loss, minibatch, parameters)
    with torch_beta():
        torchs = loss_and_gradients(loss, minibatch, parameters)
    return all(torch.equal(a, b) for a, b in zip(ours, torchs, strict=True))


def precision_difference(loss, minibatch, parameters, cfg) -> float:
    """The largest difference between the loss and gradients at ``cfg.matmul_precision`` and at
    ``highest``, relative to each tensor's largest absolute value."""
    torch.set_float32_matmul_precision("highest")
    reference = loss_and_gradients(loss, minibatch, parameters)
    torch.set_float32_matmul_precision(cfg.matmul_precision)  # that of the timed steps again
    ours = loss_and_gradients(loss, minibatch, parameters)
    return max(
        ((a - b).abs().max() / a.abs().max().clamp_min(1e-12)).item()
        for a, b in zip(reference, ours, strict=True)
    )


def matmul_floor(flops: float, matmul_s: float, algo) -> None:
    """Print a step's matmul FLOPs and the rate its products reach, the cores' rate on one
    large square product, and the study's budget's update time at that rate and nothing else."""
    size = 2048
    a, b = torch.randn(size, size), torch.randn(size, size)
    torch.mm(a, b)
    start, repeats = time.perf_counter(), 10
    for _ in range(repeats):
        torch.mm(a, b)
    peak = 2 * size**3 * repeats / (time.perf_counter() - start)
    steps = round(STUDY_FRAMES * algo.epochs / algo.minibatch_size)
    print(
        f"matmul FLOPs per step {flops / 1e9:.2f} G (forward and backward); the step's mm/addmm "
        f"{flops / matmul_s / 1e9:.0f} GFLOP/s, a {size}x{size} mm {peak / 1e9:.0f} GFLOP/s"
    )
    print(
        f"the study's 3e7 frames: {steps:,d} steps ({algo.epochs} epochs of "
        f"{algo.minibatch_size}), {steps * matmul_s / 60:.1f} min of mm/addmm as measured, "
        f"{steps * flops / peak / 60:.1f} min at the square mm's rate with nothing else"
    )


if __name__ == "__main__":
    main()
