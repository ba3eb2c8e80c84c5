"""The env's step kernels alone, in one process, in alternating rounds: the torch kernels
(``transition`` then ``observe_state``) against the fused numba kernel (``fused.transition``), and
the whole ``env.step`` + ``step_mdp`` of each, from the same state with the same action.

Prints the median wall and CPU milliseconds per step of each. In one process the two see the
same machine load, so their ratio holds on a busy machine where absolute rates do not.

    python benchmarks/env_kernels.py --num-envs 8192 --threads 1
    python benchmarks/env_kernels.py --num-envs 8192 --threads 2 --rounds 8
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=8192)
    parser.add_argument("--robots", type=int, default=6)
    parser.add_argument("--objects", type=int, default=10)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--rounds", type=int, default=6, help="alternating rounds")
    parser.add_argument("--steps", type=int, default=5, help="steps timed per round and case")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from torchrl.envs.utils import step_mdp

    from mtorch.envs import fused
    from mtorch.envs.transport import TransportConfig, TransportEnv, observe_state, transition

    cfg = TransportConfig(n_robots=args.robots, n_objects=args.objects, horizon=10**9)
    envs = {
        f: TransportEnv(dataclasses.replace(cfg, fused_kernel=f), args.num_envs, seed=0)
        for f in (False, True)
    }
    g = torch.Generator().manual_seed(0)
    actions = [
        torch.rand(args.num_envs, cfg.n_robots, cfg.action_dim, generator=g)
        for _ in range(args.steps)
    ]
    tds = {f: env.reset() for f, env in envs.items()}
    for f, env in envs.items():  # leave the start, where nothing moves yet; compile numba
        for action in actions:
            tds[f] = step_mdp(env.step(tds[f].set(env.action_key, action)))
    state = envs[False]._state.to_dict()

    def torch_kernels():
        for action in actions:
            observe_state(transition(state, action, envs[False].goals, cfg), envs[False].goals, cfg)

    def fused_kernel():
        for action in actions:
            fused.transition(state, action, envs[True].goals, envs[True].cfg)

    def env_steps(f):
        def run():
            for action in actions:
                tds[f] = step_mdp(envs[f].step(tds[f].set(envs[f].action_key, action)))

        return run

    cases = {
        "torch kernels": torch_kernels,
        "fused kernel": fused_kernel,
        "env.step, torch kernels": env_steps(False),
        "env.step, fused kernel": env_steps(True),
    }
    times = {name: ([], []) for name in cases}
    for _ in range(args.rounds):
        for name, run in cases.items():
            wall, cpu = time.perf_counter(), time.process_time()
            run()
            times[name][0].append((time.perf_counter() - wall) / args.steps * 1e3)
            times[name][1].append((time.process_time() - cpu) / args.steps * 1e3)
    print(
        f"num_envs={args.num_envs} (N, M)=({cfg.n_robots}, {cfg.n_objects}) threads={args.threads}"
        f", medians of {args.rounds} alternating rounds of {args.steps} steps"
    )
    for name, (wall, cpu) in times.items():
        print(
            f"  {name:<24} {statistics.median(wall):8.2f} ms wall  {statistics.median(cpu):8.2f} ms CPU"
        )
    for prefix in ("", "env.step, "):
        slow = statistics.median(times[f"{prefix}torch kernels"][0])
        fast = statistics.median(times[f"{prefix}fused kernel"][0])
        print(f"  {prefix or 'kernels: '}fused is {slow / fast:.2f}x faster (wall)")


if __name__ == "__main__":
    main()
