"""``mtorch-eval`` / ``python -m mtorch.eval``: evaluate methods over the grids of SPEC §4."""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from mtorch.config import CONF_DIR, EvalConfig, register_configs, to_typed
from mtorch.eval.evaluate import evaluate

register_configs()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="eval")
def main(cfg: DictConfig) -> None:
    results = evaluate(to_typed(cfg, EvalConfig), Path(HydraConfig.get().runtime.output_dir))
    print(results.to_markdown(index=False, floatfmt=".3g"))


if __name__ == "__main__":
    main()
