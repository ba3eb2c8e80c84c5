"""Evaluation grids and result tables (SPEC §4)."""

from mtorch.eval.evaluate import evaluate, evaluate_cell, run_trials, summarize

__all__ = ["evaluate", "evaluate_cell", "run_trials", "summarize"]
