"""Grid C (large teams, conf/grid/c.yaml) with each row timed: SR, TT, t_a and wall time.

Every method x training seed runs in a cell of its own (one env of ``trials`` scenarios, as
``mtorch.eval.evaluate.cell_trials`` builds it), so ``wall_s`` is what that actor's trials of the
cell cost, policy built and checkpoint read included. Writes ``results.csv`` (with ``wall_s``),
``trials.csv`` and the tables of :func:`mtorch.eval.stats.write_stats` (``grid_c_scale``,
``oracle_gap``, ``paired``) into ``--out``:

    OMP_NUM_THREADS=1 python benchmarks/grid_c.py --out outputs/grid_c
    python benchmarks/grid_c.py --methods nearest_one,oracle --trials 20 --out /tmp/grid_c
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import pandas as pd
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mtorch.config import CONF_DIR, EvalConfig, register_configs, to_typed
from mtorch.eval.evaluate import cell_trials, summarize
from mtorch.eval.stats import write_stats
from mtorch.modules import make_policy

ALL = "nearest,one,nearest_one,handset,eager_handset,oracle,ours,local,nocom,nodynamics"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default=ALL, help="comma-separated method names")
    parser.add_argument("--trials", type=int, default=100, help="trials per cell")
    parser.add_argument("--out", type=Path, required=True, help="folder for the tables")
    args = parser.parse_args()
    torch.set_num_threads(1)
    register_configs()
    overrides = ["+grid@grids.C=c", "~grid@grids.A", "~grid@grids.B"]
    overrides += [f"methods=[{args.methods}]", f"trials={args.trials}"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_typed(compose("eval", overrides=overrides), EvalConfig)

    rows, per_trial = [], []
    for n, m, p in cfg.grids["C"].cells():
        env_cfg = dataclasses.replace(cfg.env, n_robots=n, n_objects=m, heavy_prob=p)
        for name in cfg.methods:
            method = cfg.method_defs[name]
            for seed in cfg.train_seeds if method.policy == "learned" else [None]:
                start = time.perf_counter()
                policy = make_policy(
                    name,
                    method,
                    method.env_config(env_cfg),
                    generator=torch.Generator().manual_seed(cfg.seed),
                    checkpoint_dir=cfg.checkpoint_dir,
                    train_seed=seed,
                )
                with set_exploration_type(ExplorationType.DETERMINISTIC):
                    trials = cell_trials(env_cfg, method, cfg.trials, cfg.seed, policy)
                key = {"grid": "C", "N": n, "M": m, "P": p, "method": name, "seed": seed}
                row = {**key, "trials": cfg.trials, **summarize(trials)}
                rows.append({**row, "wall_s": time.perf_counter() - start})
                print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in rows[-1].items()), flush=True)  # fmt: skip
                table = pd.DataFrame({k: v.cpu().numpy() for k, v in trials.items()})
                table.insert(0, "trial", range(cfg.trials))
                per_trial.append(table.assign(**key)[[*key, *table.columns]])

    args.out.mkdir(parents=True, exist_ok=True)
    results = pd.DataFrame(rows).astype({"seed": "Int64"})
    trials = pd.concat(per_trial, ignore_index=True).astype({"seed": "Int64"})
    results.to_csv(args.out / "results.csv", index=False, float_format="%.6g")
    trials.to_csv(args.out / "trials.csv", index=False, float_format="%.6g")
    for path in write_stats(results, args.out, trials):
        print(path)
    print(f"total wall time {results['wall_s'].sum():.0f} s")


if __name__ == "__main__":
    main()
