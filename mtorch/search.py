"""The objective that ``mtorch-train``'s ``main`` returns to a Hydra sweeper (Optuna, with
``+search=<algo>``; conf/search/, conf/hydra/sweeper/search.yaml).

It is the held-out mean completion time with failures counted, the objective that the ES phase
minimises (mtorch/algos/es.py): over the run's final evaluation at the training cell
(``eval_trials`` held-out trials of ``eval_horizon`` steps), a solved trial costs its completion
time and a failed one ``FAILURE_TIME``. From the SR and TT (mean over the solved trials) that
``train()`` returns this is

    cost = SR · TT + (1 − SR) · FAILURE_TIME        (s; lower is better)

and ``FAILURE_TIME`` alone when no trial was solved.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

FAILURE_TIME = 1500.0
"""Cost (s) of a failed trial: AlgoConfig.es_failure_time's default, fixed here so that searches
of different algorithms minimise the same number."""


def objective(metrics: Mapping[str, float], failure_time: float = FAILURE_TIME) -> float:
    """``cost`` (module docstring) from the ``eval/SR`` and ``eval/TT`` of ``metrics``."""
    sr, tt = float(metrics["eval/SR"]), float(metrics["eval/TT"])
    if sr <= 0.0 or math.isnan(tt):
        return float(failure_time)
    return sr * tt + (1.0 - sr) * failure_time
