"""Stored runs as a public API: ``evaluation.load_runs`` reads a sweep back, checked."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

import evaluation
from evaluation import store
from evaluation.harness import run_sweep
from evaluation.store import PER_SLOT_TABLE, StoredRunError, load_run, load_runs, run_paths
from mapopt import ScenarioConfig

CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12).replace(
    **{"mobility.model": "group_random_waypoint"}
)
POLICIES = ["random", "hover"]  # not sorted: the sweep's order is kept
RUNS, STEPS = 2, 3


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    run_sweep(CFG, POLICIES, RUNS, STEPS, seed=4, out_dir=out, progress=False, plots=False)
    return out


@pytest.fixture
def no_pandas(monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas raises ImportError


def test_it_is_exported_by_the_package():
    assert evaluation.load_runs is load_runs and "load_runs" in evaluation.__all__


def test_every_run_is_there_checked_in_the_sweeps_order(sweep, no_pandas):
    runs = load_runs(sweep)
    assert list(runs.arrays) == [(p, r) for p in POLICIES for r in range(RUNS)]
    assert runs.policies == POLICIES
    assert (runs.config, runs.seed, runs.steps) == (CFG, 4, STEPS)
    for (p, r), arrays in runs.arrays.items():
        expected = load_run(sweep, p, r, config=CFG)
        assert list(arrays) == list(expected)
        for key in expected:
            np.testing.assert_array_equal(arrays[key], expected[key])
        assert runs.records[p, r] == store.load_record(sweep, p, r)
    assert runs.arrays["hover", 1]["map_positions_m"].shape == (STEPS + 1, CFG.n_maps, 3)


def test_the_per_slot_table_is_long_format_columns_without_pandas(sweep, no_pandas):
    table = load_runs(sweep).per_slot
    assert isinstance(table, dict) and tuple(table) == PER_SLOT_TABLE
    assert {len(c) for c in table.values()} == {len(POLICIES) * RUNS * STEPS}
    rows = (table["policy"] == "hover") & (table["run"] == 1)
    a = load_run(sweep, "hover", 1)
    np.testing.assert_array_equal(table["t"][rows], np.arange(STEPS))
    np.testing.assert_allclose(table["sum_rate_mbps"][rows], a["sum_rate_bps"] / 1e6, rtol=1e-15)
    np.testing.assert_allclose(table["demand_mbps"][rows], a["total_demand_bps"] / 1e6)
    np.testing.assert_allclose(table["load"][rows], a["load"].mean(axis=1))
    np.testing.assert_allclose(table["decision_ms"][rows], a["decision_s"] * 1e3)
    np.testing.assert_array_equal(table["coverage"][rows], a["coverage"])
    np.testing.assert_array_equal(table["violations"][rows], a["violations"])


def test_the_per_slot_table_is_a_dataframe_where_pandas_is_there(sweep, monkeypatch):
    fake = types.ModuleType("pandas")
    fake.DataFrame = lambda columns: ("DataFrame", columns)  # what load_runs hands pandas
    monkeypatch.setitem(sys.modules, "pandas", fake)
    kind, columns = load_runs(sweep).per_slot
    assert kind == "DataFrame" and tuple(columns) == PER_SLOT_TABLE


def test_a_subset_of_policies(sweep, no_pandas):
    runs = load_runs(sweep, ["hover"])
    assert list(runs.arrays) == [("hover", 0), ("hover", 1)]
    assert set(runs.per_slot["policy"]) == {"hover"}


@pytest.mark.parametrize(
    ("policies", "error", "match"),
    [
        (["greedy"], ValueError, r"policies\[0\]='greedy' is invalid: must be a policy with runs"),
        (["hover", 3], ValueError, r"policies\[1\]=3 is invalid"),
        ("hover", TypeError, "policies='hover' is invalid: must be a list"),
        (7, TypeError, "policies=7 is invalid"),
    ],
)
def test_bad_policies_are_named(sweep, policies, error, match):
    with pytest.raises(error, match=match):
        load_runs(sweep, policies)


def test_a_directory_that_is_no_sweep_is_named(tmp_path):
    with pytest.raises(ValueError, match="out_dir=.* is invalid: must be a sweep directory"):
        load_runs(tmp_path)
    with pytest.raises(ValueError, match="out_dir=.* is invalid: must be an existing sweep"):
        load_runs(tmp_path / "missing")
    with pytest.raises(TypeError, match="out_dir"):
        load_runs(3.5)


def _copy(sweep, tmp_path):
    import shutil

    return shutil.copytree(sweep, tmp_path / "copy")


def test_a_damaged_run_names_its_file(sweep, tmp_path):
    out = _copy(sweep, tmp_path)
    npz, _ = run_paths(out, "random", 1)
    npz.write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(StoredRunError, match=r"run_00001\.npz"):
        load_runs(out)


def test_a_run_of_another_sweep_is_refused(sweep, tmp_path):
    out = _copy(sweep, tmp_path)
    manifest = json.loads((out / "sweep.json").read_text())
    manifest["seed"] = 5  # the runs were played with seed 4
    (out / "sweep.json").write_text(json.dumps(manifest))
    with pytest.raises(StoredRunError, match="sweep.json: its fingerprint"):
        load_runs(out)


def test_a_stray_file_name_is_named(sweep, tmp_path):
    out = _copy(sweep, tmp_path)
    _, js = run_paths(out, "hover", 0)
    (js.parent / "run_extra.json").write_text(js.read_text())
    with pytest.raises(StoredRunError, match="run_extra.json: not a run file name"):
        load_runs(out, ["hover"])
