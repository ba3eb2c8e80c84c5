"""Environment throughput under random actions, as a user loop steps it (env.step + step_mdp).

Prints, per number of scenarios, batched step calls/s, env-steps/s (scenario-steps) and
robot-steps/s at (N, M) = (6, 10), the state memory of one config and the process's peak
resident set size. Target: 1,000,000 robot-steps/s at num_envs = 8192.

    python benchmarks/env_throughput.py                       # 1, 64, 1024, 8192 scenarios
    python benchmarks/env_throughput.py --num-envs 8192 --steps 100 --device cuda

Actions are drawn once before timing (a pool of ``--pool`` batches, cycled); the horizon is set
beyond the run so no scenario is truncated and no reset is timed.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

import torch
from torchrl.envs.utils import step_mdp

from mtorch.envs.transport import TransportConfig, TransportEnv

TARGET_ROBOT_STEPS = 1_000_000
TARGET_NUM_ENVS = 8192


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _mib(num_bytes: float) -> float:
    return num_bytes / 2**20


def _td_bytes(td) -> int:
    return sum(t.numel() * t.element_size() for t in td.values(True, True))


def _peak_rss_mib() -> float:
    # ru_maxrss is in KiB on Linux and bytes on macOS
    scale = 1 if platform.system() == "Darwin" else 1024
    return _mib(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale)


@torch.no_grad()
def measure(
    cfg: TransportConfig, num_envs: int, steps: int, warmup: int, pool: int, device: torch.device
) -> dict[str, float]:
    """Time ``steps`` env steps of ``num_envs`` scenarios after ``warmup`` untimed ones."""
    env = TransportEnv(cfg, num_envs=num_envs, device=str(device), seed=0)
    g = torch.Generator(device=device).manual_seed(0)
    shape = (pool, num_envs, cfg.n_robots, cfg.action_dim)  # [pool, B, N, action]
    if cfg.action_mode == "priority":
        actions = torch.rand(shape, generator=g, device=device)
    else:
        actions = torch.randint(cfg.n_objects, shape, generator=g, device=device)
    keys = {
        "action_keys": env.action_keys,
        "reward_keys": env.reward_keys,
        "done_keys": env.done_keys,
        "exclude_action": True,
    }
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    td = env.reset()
    for t in range(warmup):
        td = step_mdp(env.step(td.set(env.action_key, actions[t % pool])), **keys)
    _sync(device)
    start = time.perf_counter()
    for t in range(steps):
        td = step_mdp(env.step(td.set(env.action_key, actions[t % pool])), **keys)
    _sync(device)
    elapsed = time.perf_counter() - start
    result = {
        "num_envs": num_envs,
        "seconds": elapsed,
        "calls_per_s": steps / elapsed,
        "env_steps_per_s": steps * num_envs / elapsed,
        "robot_steps_per_s": steps * num_envs * cfg.n_robots / elapsed,
        "state_mib": _mib(_td_bytes(env._state)),
        "step_td_mib": _mib(_td_bytes(td)),
        "peak_rss_mib": _peak_rss_mib(),
    }
    if device.type == "cuda":
        result["peak_gpu_mib"] = _mib(torch.cuda.max_memory_allocated(device))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--num-envs",
        type=int,
        nargs="+",
        default=[1, 64, 1024, 8192],
        help="numbers of scenarios to measure",
    )
    parser.add_argument("--steps", type=int, default=200, help="timed steps per config")
    parser.add_argument("--warmup", type=int, default=10, help="untimed steps before timing")
    parser.add_argument("--pool", type=int, default=16, help="distinct pre-drawn action batches")
    parser.add_argument("--device", default="cpu", help='"cpu" or "cuda[:i]"')
    parser.add_argument("--n-robots", type=int, default=6)
    parser.add_argument("--n-objects", type=int, default=10)
    parser.add_argument("--action-mode", default="priority", choices=["priority", "select"])
    parser.add_argument(
        "--threads",
        type=int,
        default=len(os.sched_getaffinity(0)),
        help="torch intra-op threads (default: the cores available)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = TransportConfig(
        n_robots=args.n_robots,
        n_objects=args.n_objects,
        action_mode=args.action_mode,
        horizon=args.steps + args.warmup + 1,
    )  # never truncated while timed

    print(
        f"TransportEnv (N, M, K) = ({cfg.n_robots}, {cfg.n_objects}, {cfg.n_neighbours}), "
        f"action_mode={cfg.action_mode}, substeps={cfg.substeps}, device={device}, "
        f"threads={torch.get_num_threads()}, torch {torch.__version__}"
    )
    print(
        f"{args.steps} timed steps after {args.warmup} warm-up steps; loop = env.step + "
        "step_mdp, random actions drawn beforehand"
    )
    load = os.getloadavg()[0]
    print(
        f"load average at start {load:.2f} on {os.cpu_count()} cores"
        + ("  (busy machine: rates are understated)" if load > 0.5 else "")
    )
    gpu = device.type == "cuda"
    header = (
        f"{'num_envs':>8} | {'calls/s':>9} | {'env-steps/s':>12} | {'robot-steps/s':>13} | "
        f"{'state MiB':>9} | {'step td MiB':>11} | {'peak RSS MiB':>12}"
        + (f" | {'peak GPU MiB':>12}" if gpu else "")
    )
    print(header)
    print("-" * len(header))
    results = []
    for num_envs in args.num_envs:
        r = measure(cfg, num_envs, args.steps, args.warmup, args.pool, device)
        results.append(r)
        print(
            f"{num_envs:>8d} | {r['calls_per_s']:>9,.1f} | {r['env_steps_per_s']:>12,.0f} | "
            f"{r['robot_steps_per_s']:>13,.0f} | {r['state_mib']:>9.2f} | "
            f"{r['step_td_mib']:>11.2f} | {r['peak_rss_mib']:>12.1f}"
            + (f" | {r['peak_gpu_mib']:>12.1f}" if gpu else ""),
            flush=True,
        )
    print("(peak RSS is the process's running maximum, so it includes every earlier row)")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    at_target = [r for r in results if r["num_envs"] == TARGET_NUM_ENVS]
    if at_target:
        rate = at_target[0]["robot_steps_per_s"]
        verdict = "MET" if rate >= TARGET_ROBOT_STEPS else "NOT met"
        print(
            f"target {TARGET_ROBOT_STEPS:,} robot-steps/s at num_envs={TARGET_NUM_ENVS}: "
            f"{verdict} ({rate:,.0f}, {rate / TARGET_ROBOT_STEPS:.2f}x)"
        )
    else:
        print(
            f"target {TARGET_ROBOT_STEPS:,} robot-steps/s at num_envs={TARGET_NUM_ENVS}: "
            "not measured"
        )


if __name__ == "__main__":
    main()
