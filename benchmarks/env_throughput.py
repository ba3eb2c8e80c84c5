"""Environment throughput under random actions, as a user loop steps it (env.step + step_mdp).

Prints, per number of scenarios and problem size (N, M), batched step calls/s, env-steps/s
(scenario-steps), robot-steps/s, the state memory of one config and the peak resident set size
of the process that measured it. Target: 2.5x the robot-steps/s of commit c46af1e at
num_envs = 8192, (N, M) = (6, 10), measured side by side in the same run.

    python benchmarks/env_throughput.py                        # 1, 64, 1024, 8192 scenarios
    python benchmarks/env_throughput.py --num-envs 8192 --baseline-rev c46af1e --rounds 3
    python benchmarks/env_throughput.py --num-envs 8192 --compile   # inductor kernels
    python benchmarks/env_throughput.py --num-envs 8192 --fused --baseline-rev c46af1e  # numba
    python benchmarks/env_throughput.py --scaling docs/figures/env_scaling.png

``--baseline-rev REV`` checks REV out into a temporary ``git worktree`` and measures it in a
subprocess whose ``PYTHONPATH`` puts that checkout first, alternating rounds with the current
code (also in a subprocess), so both see the same machine load; it prints the ratio of the two
medians (the target's verdict) and each round's ratio; the worktree is removed after.
``--scaling PATH`` measures throughput and peak memory against num_envs (1 … 32768) at (6, 10)
and against (N, M) up to (24, 48) at 8192 scenarios, each point in a fresh process, and plots
both to PATH. Actions are drawn once before timing (a pool of ``--pool`` batches, cycled); the
horizon is set beyond the run so no scenario is truncated and no reset is timed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
TARGET_RATIO = 2.5
TARGET_NUM_ENVS = 8192
SCALING_NUM_ENVS = [1, 8, 64, 512, 2048, 8192, 32768]
SCALING_SIZES = [(3, 6), (6, 10), (12, 24), (24, 48)]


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
def measure(args: argparse.Namespace, num_envs: int, n: int, m: int) -> dict[str, float]:
    """Time ``args.steps`` env steps of ``num_envs`` scenarios after ``args.warmup`` untimed ones
    (the first of which compiles, with ``--compile`` or ``--fused``). Imports the env of whatever code is first
    on the path, so the same function measures a baseline checkout."""
    from torchrl.envs.utils import step_mdp

    from mtorch.envs.transport import TransportConfig, TransportEnv

    device = torch.device(args.device)
    options = {"compile_kernels": True} if args.compile else {}
    options.update({"fused_kernel": True} if args.fused else {})
    cfg = TransportConfig(
        n_robots=n,
        n_objects=m,
        action_mode=args.action_mode,
        horizon=args.steps + args.warmup + 1,  # never truncated while timed
        **options,
    )
    rss_before = _peak_rss_mib()
    env = TransportEnv(cfg, num_envs=num_envs, device=str(device), seed=0)
    g = torch.Generator(device=device).manual_seed(0)
    shape = (args.pool, num_envs, cfg.n_robots, cfg.action_dim)  # [pool, B, N, action]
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
    start = time.perf_counter()
    td = env.reset()
    td = step_mdp(env.step(td.set(env.action_key, actions[0])), **keys)
    _sync(device)
    first_step = time.perf_counter() - start
    for t in range(1, args.warmup):
        td = step_mdp(env.step(td.set(env.action_key, actions[t % args.pool])), **keys)
    _sync(device)
    start, cpu_start = time.perf_counter(), time.process_time()
    for t in range(args.steps):
        td = step_mdp(env.step(td.set(env.action_key, actions[t % args.pool])), **keys)
    _sync(device)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    result = {
        "num_envs": num_envs,
        "n_robots": n,
        "n_objects": m,
        "seconds": elapsed,
        "first_step_s": first_step,
        "calls_per_s": args.steps / elapsed,
        "env_steps_per_s": args.steps * num_envs / elapsed,
        "robot_steps_per_s": args.steps * num_envs * n / elapsed,
        # per second of this process's CPU time: steadier than wall time on a shared machine
        "robot_steps_per_cpu_s": args.steps * num_envs * n / cpu,
        "state_mib": _mib(_td_bytes(env._state)),
        "step_td_mib": _mib(_td_bytes(td)),
        "peak_rss_mib": _peak_rss_mib(),
        "env_rss_mib": _peak_rss_mib() - rss_before,
    }
    if device.type == "cuda":
        result["peak_gpu_mib"] = _mib(torch.cuda.max_memory_allocated(device))
    return result


def _row(r: dict, label: str = "") -> str:
    return (
        f"{label:>9} {r['num_envs']:>8d} | ({r['n_robots']:>2d}, {r['n_objects']:>2d}) | "
        f"{r['calls_per_s']:>9,.1f} | {r['env_steps_per_s']:>12,.0f} | "
        f"{r['robot_steps_per_s']:>13,.0f} | {r['robot_steps_per_cpu_s']:>13,.0f} | "
        f"{r['first_step_s']:>8.2f} | {r['state_mib']:>9.2f} | "
        f"{r['peak_rss_mib']:>12.1f}"
        + (f" | {r['peak_gpu_mib']:>12.1f}" if "peak_gpu_mib" in r else "")
    )


HEADER = (
    f"{'code':>9} {'num_envs':>8} | {'(N,  M)':>8} | {'calls/s':>9} | {'env-steps/s':>12} | "
    f"{'robot-steps/s':>13} | {'/ CPU second':>13} | {'1st step':>8} | {'state MiB':>9} | "
    f"{'peak RSS MiB':>12}"
)


def _child(
    args: argparse.Namespace, pythonpath: Path, num_envs: int, n: int, m: int, kernels: bool
):
    """``measure`` in a fresh process that imports mtorch from ``pythonpath``; ``kernels``: with
    the kernel options (``--compile``, ``--fused``) of ``args``, which a baseline may lack."""
    command = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        f"--num-envs={num_envs}",
        f"--sizes={n}x{m}",
        f"--steps={args.steps}",
        f"--warmup={args.warmup}",
        f"--pool={args.pool}",
        f"--device={args.device}",
        f"--action-mode={args.action_mode}",
        f"--threads={args.threads}",
    ]
    if kernels:
        command += ["--compile"] * args.compile + ["--fused"] * args.fused
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"benchmark child failed ({pythonpath}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _sizes(text: str) -> tuple[int, int]:
    n, m = text.lower().split("x")
    return int(n), int(m)


def side_by_side(args: argparse.Namespace) -> None:
    """Alternate rounds of the baseline revision and the current code, one process each."""
    with tempfile.TemporaryDirectory(prefix="mtorch-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), args.baseline_rev],
            check=True,
            capture_output=True,
        )
        try:
            results = {"baseline": [], "current": []}
            for round_ in range(args.rounds):
                for name, path in (("baseline", tree), ("current", ROOT)):
                    for num_envs in args.num_envs:
                        for n, m in args.sizes:
                            r = _child(args, path, num_envs, n, m, name == "current")
                            results[name].append(r)
                            print(_row(r, f"{name[:4]}#{round_ + 1}"), flush=True)
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                check=False,
                capture_output=True,
            )
    print(f"median over {args.rounds} alternating rounds:")
    for num_envs in args.num_envs:
        for n, m in args.sizes:
            point = (num_envs, n, m)
            for rate in ("robot_steps_per_s", "robot_steps_per_cpu_s"):
                olds, news = (_rates(results[name], point, rate) for name in results)
                base, now = statistics.median(olds), statistics.median(news)
                verdict = ""
                if point == (TARGET_NUM_ENVS, 6, 10):
                    met = "MET" if now >= TARGET_RATIO * base else "NOT met"
                    verdict = f"  target {TARGET_RATIO}x: {met}"
                # each round's pair ran back to back: how far the host moved the ratio
                pairs = ", ".join(f"{b / a:.2f}" for a, b in zip(olds, news, strict=True))
                print(
                    f"  num_envs={num_envs} (N, M)=({n}, {m}) {rate}: {args.baseline_rev} "
                    f"{base:,.0f}, current {now:,.0f}, ratio {now / base:.2f}x{verdict}"
                    f"  (per round {pairs})"
                )


def _rates(results: list[dict], point: tuple[int, int, int], rate: str) -> list[float]:
    """``rate`` of each result measured at (num_envs, N, M) = ``point``, in order."""
    return [r[rate] for r in results if (r["num_envs"], r["n_robots"], r["n_objects"]) == point]


def scaling(args: argparse.Namespace) -> None:
    """Throughput and peak memory against num_envs and against (N, M); one process per point.
    With ``--replot``, redraw the figure from the JSON a previous sweep left next to it."""
    path = Path(args.scaling)
    if args.replot:
        data = json.loads(path.with_suffix(".json").read_text())
    else:
        data = {"num_envs": [], "size": [], "load": os.getloadavg()[0]}
        data.update(threads=args.threads, compiled=args.compile, fused=args.fused)
        for num_envs in SCALING_NUM_ENVS:
            data["num_envs"].append(_child(args, ROOT, num_envs, 6, 10, True))
            print(_row(data["num_envs"][-1]), flush=True)
        for n, m in SCALING_SIZES:
            data["size"].append(_child(args, ROOT, TARGET_NUM_ENVS, n, m, True))
            print(_row(data["size"][-1]), flush=True)
        data["load"] = (data["load"] + os.getloadavg()[0]) / 2
        path.with_suffix(".json").write_text(json.dumps(data, indent=1))
    mode = "fused" if data.get("fused") else "compiled" if data["compiled"] else "eager"
    title = (
        f"TransportEnv, {mode}, {data['threads']} thread(s), mean load average "
        f"{data['load']:.1f} on {os.cpu_count()} cores"
    )
    plot_scaling(data, path, title)
    print(f"wrote {path} and {path.with_suffix('.json')}")


def plot_scaling(data: dict, path: Path, title: str) -> None:
    """Two panels: rates (per second and per CPU second) and peak RSS growth against num_envs,
    and against (N, M)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    panels = [
        (data["num_envs"], [r["num_envs"] for r in data["num_envs"]], "num_envs, (N, M) = (6, 10)"),
        (data["size"], list(range(len(data["size"]))), f"(N, M) at num_envs = {TARGET_NUM_ENVS}"),
    ]
    for ax, (rows, x, xlabel) in zip(axes, panels):
        ax.plot(x, [r["robot_steps_per_s"] for r in rows], "o-", color="C0", label="robot-steps/s")
        cpu = [r["robot_steps_per_cpu_s"] for r in rows]
        ax.plot(x, cpu, "o:", color="C0", alpha=0.6, label="robot-steps per CPU second")
        ax.plot(x, [r["env_steps_per_s"] for r in rows], "^-", color="C2", label="env-steps/s")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("steps/s")
        ax.grid(True, which="both", alpha=0.3)
        twin = ax.twinx()
        twin.plot(x, [max(r["env_rss_mib"], 1e-3) for r in rows], "s--", color="C3")
        twin.set_yscale("log")
        twin.set_ylabel("peak RSS growth (MiB)", color="C3")
    axes[0].set_xscale("log")
    axes[0].set_title("against the number of scenarios")
    axes[0].legend(loc="lower right", fontsize=8)
    labels = [f"({r['n_robots']}, {r['n_objects']})" for r in data["size"]]
    axes[1].set_xticks(range(len(labels)), labels)
    axes[1].set_title("against the problem size")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--num-envs",
        type=int,
        nargs="+",
        default=[1, 64, 1024, 8192],
        help="numbers of scenarios to measure",
    )
    parser.add_argument(
        "--sizes", type=_sizes, nargs="+", default=[(6, 10)], help="problem sizes NxM"
    )
    parser.add_argument("--steps", type=int, default=100, help="timed steps per config")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps before timing")
    parser.add_argument("--pool", type=int, default=16, help="distinct pre-drawn action batches")
    parser.add_argument("--device", default="cpu", help='"cpu" or "cuda[:i]"')
    parser.add_argument("--action-mode", default="priority", choices=["priority", "select"])
    parser.add_argument("--compile", action="store_true", help="env.compile_kernels=true")
    parser.add_argument("--fused", action="store_true", help="env.fused_kernel=true (numba)")
    parser.add_argument("--baseline-rev", help="also measure this git revision, side by side")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of the baseline")
    parser.add_argument("--scaling", metavar="PNG", help="measure the scaling sweep, plot it here")
    parser.add_argument("--replot", action="store_true", help="redraw --scaling from its JSON")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument(
        "--threads",
        type=int,
        default=len(os.sched_getaffinity(0)),
        help="torch intra-op threads (default: the cores available)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.child:  # one measurement, as JSON on the last line
        print(json.dumps(measure(args, args.num_envs[0], *args.sizes[0])))
        return

    print(
        f"TransportEnv action_mode={args.action_mode}, compile={args.compile}, "
        f"fused={args.fused}, "
        f"device={args.device}, threads={args.threads}, torch {torch.__version__}"
    )
    print(
        f"{args.steps} timed steps after {args.warmup} warm-up steps (the 1st step column: reset "
        "and first step, which includes compilation); loop = env.step + step_mdp"
    )
    load = os.getloadavg()[0]
    print(
        f"load average at start {load:.2f} on {os.cpu_count()} cores"
        + ("  (busy machine: rates are understated; compare ratios)" if load > 0.5 else "")
    )
    print(HEADER)
    print("-" * len(HEADER))
    if args.scaling:
        scaling(args)
    elif args.baseline_rev:
        side_by_side(args)
    else:
        for num_envs in args.num_envs:
            for n, m in args.sizes:
                print(_row(measure(args, num_envs, n, m)), flush=True)
        print("(peak RSS is the process's running maximum, so it includes every earlier row)")
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
