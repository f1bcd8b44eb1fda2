"""Issue 25: the public API type-checks for a user (the packages ship ``py.typed``): mypy on a
file that implements the ``Planner`` protocol and calls ``rollout``, the config, a baseline
and the policy registry passes, and the same check catches a planner without ``act``.

Only these usage files are checked (``--follow-imports=silent``): mypy on the packages
themselves still reports a few hundred errors, mostly in the figure kit and the study runner."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

mypy = pytest.importorskip("mypy", reason="mypy is in the test extra: pip install -e '.[test]'")

ROOT = Path(__file__).resolve().parents[1]

USAGE = """
import numpy as np

from baselines import CentralizedPlanner, HoverPlanner
from evaluation.policies import REGISTRY, PolicySpec, describe_policies, parse_policy
from mapopt.config import ScenarioConfig
from mapopt.planning import Planner, PlannerState, Rollout, rollout


class Mine:
    name = "mine"

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        self.m = initial_state.map_positions_m.shape[0]

    def act(self, state: PlannerState) -> np.ndarray:
        return np.zeros((state.map_positions_m.shape[0], 3))


def episode(planner: Planner, config: ScenarioConfig) -> float:
    run: Rollout = rollout(planner, config, seed=0, steps=3)
    return run.mean_sum_rate_bps


cfg: ScenarioConfig = ScenarioConfig().replace(n_ues=5)
rates = [episode(p, cfg) for p in (Mine(), HoverPlanner(), CentralizedPlanner(tau_c=5))]
spec: PolicySpec = parse_policy("centralized:tau=10")
built: Planner = spec.make()
names: list[str] = list(REGISTRY)
about: list[dict[str, object]] = describe_policies(["hover"])
"""

WRONG = """
from mapopt.config import ScenarioConfig
from mapopt.planning import Planner, rollout


class NoAct:
    name = "no-act"


run = rollout(NoAct(), ScenarioConfig(), seed=0, steps="3")
"""


@pytest.mark.slow
def test_the_public_api_type_checks(tmp_path):
    (tmp_path / "usage.py").write_text(textwrap.dedent(USAGE))
    (tmp_path / "wrong.py").write_text(textwrap.dedent(WRONG))
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--follow-imports=silent", "--ignore-missing-imports",
         "--cache-dir", str(tmp_path / "cache"), "--no-error-summary",
         str(tmp_path / "usage.py"), str(tmp_path / "wrong.py")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    errors = [line for line in proc.stdout.splitlines() if ": error:" in line]
    assert not [e for e in errors if "usage.py" in e], proc.stdout
    wrong = [e.split(": error: ")[1] for e in errors if "wrong.py:10:" in e]
    assert any('"NoAct"; expected "Planner"' in e for e in wrong), proc.stdout
    assert any('"steps" to "rollout" has incompatible type "str"' in e for e in wrong), proc.stdout
