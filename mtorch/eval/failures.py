"""What the trials an actor fails look like at the horizon.

    python -m mtorch.eval.failures outputs/reference/checkpoints/ours/seed0.pt --trials 1000

Rolls the actor (its mean action) to the horizon on the trials of one cell that ``evaluate_cell``
and ``mtorch-eval`` draw for the same number of trials and seed (so ``--trials 1000`` lists the
trials that ``mtorch-eval ... trials=1000 seed=1000003`` counts as failed). For each
trial that did not deliver everything it prints the undelivered objects (index and mass), the
robots that select each, how many of them stand at it and how many send and listen in the
last period (d_i, σ_i), the seconds since an object last moved (``idle_s``), and what the trial is
doing at the end:

- ``fixed point``: the state (but its clocks) and the actions equal those of the step before, so
  nothing will ever change: a deadlock that no horizon ends;
- ``stalled``: nothing has moved for the last ``--window`` steps, yet priorities or selections
  still change;
- ``moving``: an object moved in the last ``--window`` steps: slow, not stuck.
"""

from __future__ import annotations

import argparse
import dataclasses

import pandas as pd
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mtorch.config import MethodConfig
from mtorch.envs import TransportConfig, TransportEnv, advance
from mtorch.eval.evaluate import _closed_state, _same_rows
from mtorch.modules import read_checkpoint
from mtorch.modules.actor import load_actor


@torch.no_grad()
def failures(
    actor, env_cfg: TransportConfig, trials: int, seed: int, window: int = 50
) -> pd.DataFrame:
    """One row per failed trial of ``actor`` in ``trials`` trials of ``env_cfg`` (a method's env
    config, its horizon the episode's), seeded as ``evaluate_cell`` seeds them."""
    env = TransportEnv(env_cfg, num_envs=trials, seed=seed)
    td = env.reset()
    last_moved = torch.zeros(trials)
    before = after = None
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(env_cfg.horizon):
            td = env.step(actor(td))
            moved = td.get(("next", "objects", "velocity")).ne(0).flatten(1).any(-1)
            last_moved = torch.where(moved, float(step + 1), last_moved)
            if td.get(("next", "done")).all():
                break
            td = advance(env, td)
            before, after = after, _closed_state(env, td, actor)
    state = env.snapshot()["state"]
    failed = (~state["delivered"].all(-1)).nonzero().squeeze(-1)
    fixed = (
        _same_rows(before, after) if before is not None else torch.zeros(trials, dtype=torch.bool)
    )
    rows = []
    for trial in failed.tolist():  # a report over the failures, not a hot path
        rows.append(_describe(state, env_cfg, trial, int(last_moved[trial]), window, fixed[trial]))
    return pd.DataFrame(rows, columns=["trial", "left", "groups", "idle_s", "end"])


def _describe(state, cfg: TransportConfig, trial: int, last_moved: int, window: int, fixed):
    mass, delivered = state["mass"][trial], state["delivered"][trial]
    selection, robots = state["selection"][trial], state["robot_pos"][trial]
    objects = state["object_pos"][trial]
    left = [f"{l}:{mass[l]:g}kg" for l in range(cfg.n_objects) if not delivered[l]]
    groups = []
    for l in sorted(set(selection.tolist())):
        chosen = selection == l
        at = ((robots[chosen] - objects[l]).norm(dim=-1) <= cfg.contact_radius + 1e-4).sum()
        sends, listens = state["sends"][trial][chosen].sum(), state["listens"][trial][chosen].sum()
        groups.append(
            f"{l}:{int(chosen.sum())} robots ({int(at)} at it, {int(sends)} send, "
            f"{int(listens)} listen)"
        )
    if fixed:
        end = "fixed point"
    elif last_moved <= cfg.horizon - window:
        end = "stalled"
    else:
        end = "moving"
    seconds_ago = (cfg.horizon - last_moved) * cfg.period
    return [trial, " ".join(left), "; ".join(groups), seconds_ago, end]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mtorch.eval.failures",
        description=__doc__.replace("``", "'"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("checkpoint", help="an actor checkpoint (best.pt, actor.pt, seed<k>.pt)")
    parser.add_argument(
        "--cell",
        type=float,
        nargs=3,
        default=[3, 6, 0.5],
        metavar=("N", "M", "P"),
        help="the cell (default: the training cell 3 6 0.5)",
    )
    parser.add_argument("--trials", type=int, default=1000, help="trials (default 1000)")
    parser.add_argument(
        "--seed", type=int, default=1_000_003, help="trial seed (default: the held-out 1000003)"
    )
    parser.add_argument("--horizon", type=int, default=600, help="steps (default 600)")
    parser.add_argument(
        "--window", type=int, default=50, help="steps without motion that make 'stalled'"
    )
    args = parser.parse_args(argv)
    n, m, p = args.cell
    if n < 1 or m < 1 or n != int(n) or m != int(m) or not 0 <= p <= 1:
        parser.error(f"--cell {n:g} {m:g} {p:g}: N, M integers >= 1 and P in [0, 1]")
    if args.trials < 1 or args.horizon < 1 or not 0 < args.window <= args.horizon:
        parser.error(f"--trials {args.trials}, --horizon {args.horizon}, --window {args.window}")
    try:
        saved = read_checkpoint(args.checkpoint)
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    method = MethodConfig(**saved["config"]["method"])
    env_cfg = method.env_config(
        dataclasses.replace(TransportConfig(), n_robots=int(n), n_objects=int(m), heavy_prob=p),
        horizon=args.horizon,
    )
    actor = load_actor(args.checkpoint, env_cfg)
    table = failures(actor, env_cfg, args.trials, args.seed, args.window)
    print(
        f"{args.checkpoint}: {len(table)} of {args.trials} trials failed at (N, M, P) = "
        f"({int(n)}, {int(m)}, {p:g}), trial seed {args.seed}"
    )
    if len(table):
        print(table.to_markdown(index=False))
        print("ends:", table["end"].value_counts().to_dict())


if __name__ == "__main__":
    main()
