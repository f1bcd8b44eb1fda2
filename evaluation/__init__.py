"""Evaluation: one harness running every planner on the same seeded scenarios, the CLI, figures.

``load_runs(out_dir)``: a sweep's stored runs read back, checked (:func:`.store.load_runs`).
"""

from evaluation.store import load_runs

__all__ = ["load_runs"]
