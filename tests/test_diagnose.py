"""``studies/diagnose.py``: the replay reproduces an episode through ``rollout``, and the
quick mode's outputs exist with finite, sane numbers."""

from __future__ import annotations

import ast
import csv
import doctest
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from evaluation.policies import parse_policy
from mapopt.planning import rollout

STUDIES = Path(__file__).resolve().parents[1] / "studies"
if str(STUDIES) not in sys.path:  # the studies are scripts beside each other, not a package
    sys.path.insert(0, str(STUDIES))
import diagnose  # noqa: E402


def test_moves_are_read_back_from_a_path():
    p = np.array([[[0.0, 0, 10]], [[0.0, -5, 10]], [[0.0, -5, 15]], [[1.0, -5, 15]]])
    assert diagnose.moves_from_positions(p, 5.0).tolist() == [[5], [2], [-1]]


def test_reversals_flag_a_move_that_undoes_the_previous_one():
    moves = np.array([[0], [1], [6], [6], [2], [3], [4]])
    assert diagnose.reversals(moves)[:, 0].tolist() == [0, 1, 0, 0, 0, 1, 0]


def test_replay_reproduces_the_episode_and_splits_the_loss_exactly():
    cfg = diagnose.scenario_config("moving")
    run = rollout(parse_policy("random").make(), cfg, seed=3, steps=25, planner_seed=1)
    d = diagnose.replay(cfg, 3, run.map_positions_m)
    np.testing.assert_array_equal(d["sum_rate_bps"], run.sum_rate_bps)
    np.testing.assert_array_equal(d["moves"] >= 0, np.ones((25, cfg.n_maps), bool))
    lost = d["demand_bps"] - d["sum_rate_bps"]
    parts = d["loss_coverage_bps"] + d["loss_capacity_bps"] + d["loss_link_bps"]
    np.testing.assert_allclose(parts, lost, rtol=1e-9, atol=1.0)
    assert (d["loss_interference_bps"] <= d["loss_link_bps"] + 1e-6).all()
    assert (d["n_served"].sum(axis=1) == d["n_active"]).all()


def test_replay_is_driven_by_the_one_episode_loop(monkeypatch):
    calls = []

    def counting(*args, **kwargs):
        calls.append(kwargs.get("on_step"))
        return rollout(*args, **kwargs)

    monkeypatch.setattr(diagnose, "rollout", counting)
    cfg = diagnose.scenario_config("static")
    run = rollout(parse_policy("hover").make(), cfg, seed=3, steps=4)
    d = diagnose.replay(cfg, 3, run.map_positions_m)
    assert len(calls) == 1 and callable(calls[0])
    np.testing.assert_array_equal(d["sum_rate_bps"], run.sum_rate_bps)
    assert "VectorEnv(" not in (STUDIES / "diagnose.py").read_text()  # no second loop


def test_replay_flies_displacements_where_a_step_is_no_single_move():
    class Wander:
        name = "wander"

        def reset(self, state, rng):
            self.rng = rng

        def act(self, state):
            m = state.map_positions_m.shape[0]
            if state.t % 3 == 0:
                return self.rng.integers(0, 7, m)
            return self.rng.uniform(-2.0, 2.0, (m, 3))

    cfg = diagnose.scenario_config("moving")
    run = rollout(Wander(), cfg, seed=5, steps=12)
    d = diagnose.replay(cfg, 5, run.map_positions_m)
    assert (d["moves"] < 0).any() and (d["moves"] >= 0).all(axis=1).any()
    np.testing.assert_array_equal(d["sum_rate_bps"], run.sum_rate_bps)


def test_replay_refuses_a_path_it_cannot_fly():
    cfg = diagnose.scenario_config("static")
    run = rollout(parse_policy("hover").make(), cfg, seed=3, steps=6)
    path = run.map_positions_m.copy()
    path[3:, 0, 0] += 30.0  # one step of 30 m: the environment shortens it to 5 m
    with pytest.raises(ValueError, match="left the stored path"):
        diagnose.replay(cfg, 3, path)


def test_docstring_examples_hold():
    # pytest's --doctest-modules covers the packages only; the studies are outside them
    result = doctest.testmod(diagnose, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 1 and result.failed == 0


@pytest.mark.parametrize("name", ["diagnose.py", "settled.py"])
def test_studies_import_no_private_name_and_are_not_installed(name):
    tree = ast.parse((STUDIES / name).read_text())
    private = [
        f"{node.module}.{alias.name}"
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
        if alias.name.startswith("_")
    ]
    assert not private
    # scripts run by hand, not a package that pip installs
    assert not (STUDIES / "__init__.py").exists()
    pyproject = tomllib.loads((STUDIES.parent / "pyproject.toml").read_text())
    include = pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    assert not [pattern for pattern in include if pattern.startswith("studies")]


def test_replay_refuses_a_path_from_another_deployment():
    cfg = diagnose.scenario_config("static")
    run = rollout(parse_policy("hover").make(), cfg, seed=3, steps=3)
    with pytest.raises(ValueError, match="seeded deployment"):
        diagnose.replay(cfg, 4, run.map_positions_m)


@pytest.mark.slow
def test_quick_mode_writes_its_figures_and_sane_numbers(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["--out", str(out), "--cache", str(tmp_path / "cache"), "--quick", "--no-progress"]
    assert diagnose.main(args) == 0
    assert "worst (moving" in capsys.readouterr().out
    for name in (
        "diagnosis_ratio.png",
        "diagnosis_drift.png",
        "diagnosis_trajectories.png",
        "diagnosis_limits.png",
        "diagnosis_static.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    summary = json.loads((out / "diagnosis_summary.json").read_text())
    assert summary["command"] == "python3 studies/diagnose.py --out OUT --quick"
    for scenario in ("moving", "static"):
        block = summary[scenario]
        assert block["runs"] == diagnose.QUICK["runs"]
        for policy in (diagnose.GREEDY, diagnose.SAMPLED):
            entry = block["policies"][policy]
            assert 0 < entry["ratio"][0] < 3 and 0 < entry["ratio_min"] < 3
            assert 0 < entry["sum_rate_gbps"][0] < 25 * 1.5  # the demand is about 25 Gbps
            assert 0 <= entry["served_fraction"][0] <= 1
            for key, (value, _) in ((k, v) for k, v in entry.items() if isinstance(v, list)):
                # None only where a measure does not apply (no stacking, no interval)
                assert value is None or math.isfinite(value), key
            assert math.isfinite(entry["sum_rate_gbps"][0])
    drift = summary["moving"]["drift"][diagnose.GREEDY]
    assert all(0 < v < 40 for v in drift["window_gbps"])
    rows = list(csv.DictReader((out / "diagnosis_deployments.csv").open()))
    assert len(rows) == 2 * 3 * diagnose.QUICK["runs"]
    # a second call reuses the cached sweeps and replays and gives the same numbers
    assert diagnose.main(args) == 0
    assert json.loads((out / "diagnosis_summary.json").read_text()) == summary
