"""``mtorch-eval`` / ``python -m mtorch.eval``: evaluate methods over the grids of SPEC §4."""

import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from mtorch.config import (
    CONF_DIR,
    GRID_AXES,
    EvalConfig,
    register_configs,
    to_typed,
    usage_errors,
)
from mtorch.eval.evaluate import evaluate, find_checkpoints
from mtorch.eval.tables import results_markdown
from mtorch.io import atomic_write_text, removed_if_left_empty

register_configs()


def reject_grid_overrides(overrides: list[str]) -> None:
    """A ValueError for a command-line override of an env field that the grids set per cell
    (``env.n_robots=6`` would be ignored), naming the grid key to override instead."""
    for override in OverridesParser.create().parse_overrides(overrides):
        key = override.get_key_element().lstrip("+~")
        if key in {f"env.{axis}" for axis in GRID_AXES}:
            axis = key.split(".", 1)[1]
            raise ValueError(
                f"{override.input_line}: mtorch-eval takes N, M and P from the grids, so "
                f"override the grid instead, e.g. grids.A.{axis}=[...] (or grids.B.{axis})"
            )


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="eval")
def main(cfg: DictConfig) -> None:
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    with removed_if_left_empty(output_dir), usage_errors("mtorch-eval"):
        reject_grid_overrides(list(HydraConfig.get().overrides.task))
        typed = to_typed(cfg, EvalConfig)
        seeds = find_checkpoints(typed)
    # the resolved config, once it is valid (Hydra itself writes nothing into the folder)
    atomic_write_text(output_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    print(f"mtorch-eval: writing to {output_dir}", flush=True)
    start = time.perf_counter()
    results = evaluate(typed, output_dir, seeds)
    elapsed = time.perf_counter() - start
    print(results_markdown(results), end="")
    print(
        f"mtorch-eval: {len(results)} rows in {elapsed:.1f} s (jobs={typed.jobs}); "
        f"wrote results.csv, results.md, results.tex{', trials.csv' * typed.per_trial} "
        f"to {output_dir}"
    )


if __name__ == "__main__":
    main()
