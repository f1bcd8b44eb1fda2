"""Issue 10: API input that was accepted and should not be, or refused obscurely.

One test (or a group) per case of the issue's list, whether the case was fixed by
issue 9's work or here: each ends in a ValueError naming the argument, or in a
correct result. (The CLI cases, ``mapopt snapshot`` and ``--ues``, are in test_cli.)
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from baselines.snapshot import MAX_COORDINATE_M as SNAPSHOT_BOUND
from baselines.snapshot import solve_snapshot
from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.env.core import VectorEnv
from mapopt.env.pettingzoo import MAPParallelEnv
from mapopt.network import MBS
from mapopt.validation import (
    MAX_COORDINATE_M,
    MAX_DEMAND_BPS,
    as_demands,
    as_float_array,
    as_positions,
)

MAP = [[50.0, 50.0, 30.0]]


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    """A case "handled" with only a warning (complex -> real) must fail here."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# -- coordinates beyond about 1e154 m gave a NaN sum-rate ------------------------------------
def test_one_coordinate_bound_shared_by_the_api():
    assert MAX_COORDINATE_M == 1e6
    assert SNAPSHOT_BOUND is MAX_COORDINATE_M  # solve_snapshot's bound is the same one


@pytest.mark.parametrize("x_m", [1e155, 1e200, 1e308, -1e7, np.nextafter(MAX_COORDINATE_M, 2e6)])
def test_ue_coordinates_beyond_the_bound_are_refused_by_evaluate_snapshot(x_m):
    with pytest.raises(ValueError, match=r"^ue_positions_m\[1\]=\(.* is invalid: must be within"):
        evaluate_snapshot(MAP, [[50.0, 50.0], [x_m, 50.0]], [1e9, 1e9])


def test_map_and_height_coordinates_beyond_the_bound_are_refused():
    with pytest.raises(ValueError, match=r"^map_positions_m\[0\]=\(1e\+200, 50\.0, 30\.0\)"):
        evaluate_snapshot([[1e200, 50.0, 30.0]], [[50.0, 50.0]], [1e9])
    with pytest.raises(ValueError, match=r"^map_positions_m\[0\]=.*within \+-1e\+06 m"):
        evaluate_snapshot([[50.0, 50.0, 2e6]], [[50.0, 50.0]], [1e9])
    with pytest.raises(ValueError, match=r"^p\[2\]="):
        as_positions("p", [[0, 0, 0], [1, 1, 1], [0, 0, -1e9]])


def test_coordinates_at_the_bound_give_a_finite_sum_rate():
    far = [[MAX_COORDINATE_M, -MAX_COORDINATE_M], [50.0, 50.0]]
    res = evaluate_snapshot(MAP, far, [1e9, 1e9])
    assert math.isfinite(res.sum_rate_bps) and np.all(np.isfinite(res.rate_bps))
    assert res.serving.tolist() == [MBS, 0]


@pytest.mark.parametrize("method", ["kmeans", "nlp", "grid"])
def test_solve_snapshot_refuses_a_coordinate_of_1e308_by_name(method):
    with pytest.raises(ValueError, match=r"^ue_positions_m\[0\]=\(1e\+308, 50\.0, 1\.5\)"):
        solve_snapshot([[1e308, 50.0]], [1e9], n_maps=1, method=method)


# -- complex positions lost their imaginary part with only a warning -------------------------
@pytest.mark.parametrize("value", [np.array([1 + 1j, 2]), np.array([1 + 0j]), [[1j, 2.0, 3.0]]])
def test_complex_arrays_are_refused(value):
    with pytest.raises(ValueError, match=r"^arg must be a numeric array \(integers or reals\)"):
        as_float_array("arg", value)


def test_complex_positions_are_refused_by_name():
    with pytest.raises(ValueError, match=r"^ue_positions_m must be a numeric array"):
        evaluate_snapshot(MAP, np.array([[50 + 3j, 50]]), [1e9])
    with pytest.raises(ValueError, match=r"^map_positions_m must be a numeric array"):
        evaluate_snapshot(np.array([[50, 50, 30 + 0j]]), [[50, 50]], [1e9])
    with pytest.raises(ValueError, match=r"^ue_positions_m must be a numeric array"):
        solve_snapshot(np.array([[50 + 1j, 50]]), [1e9], n_maps=1, method="kmeans")


# -- strings such as "50" were taken as numbers ----------------------------------------------
@pytest.mark.parametrize(
    "value",
    [["50"], np.array(["50"]), [b"50"], [[1.0, "2"]], [True, False], np.array([1.0, None])],
)
def test_strings_bools_and_objects_are_not_numeric_arrays(value):
    with pytest.raises(ValueError, match=r"^arg must be a numeric array"):
        as_float_array("arg", value)


def test_numeric_arrays_are_still_accepted():
    assert as_float_array("a", [1, 2.5]).tolist() == [1.0, 2.5]
    assert as_float_array("a", np.array([1, 2], dtype=np.int16)).dtype == float
    assert as_float_array("a", np.array([1.5, 2], dtype=object)).tolist() == [1.5, 2.0]
    assert as_float_array("a", np.float32(3)).tolist() == 3.0
    with pytest.raises(ValueError, match=r"^a must be a numeric array, got list"):
        as_float_array("a", [[1.0, 2.0], [3.0]])  # ragged


def test_string_arrays_and_scalars_are_refused_by_name():
    with pytest.raises(ValueError, match=r"^map_positions_m must be a numeric array"):
        evaluate_snapshot([["50", "50", "30"]], [[50, 50]], [1e9])
    with pytest.raises(ValueError, match=r"^demands_bps must be a numeric array"):
        evaluate_snapshot(MAP, [[50, 50]], ["1e9"])
    with pytest.raises(ValueError, match=r"^n_maps='50' is invalid"):
        ScenarioConfig(n_maps="50")
    with pytest.raises(ValueError, match=r"^area_size_m='50' is invalid"):
        ScenarioConfig(area_size_m="50")
    with pytest.raises(ValueError, match=r"^n_maps='2' is invalid"):
        solve_snapshot([[50, 50]], [1e9], n_maps="2")


# -- a reset seed of -1 did not name the argument --------------------------------------------
@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_reset_seed_is_named(seed):
    with pytest.raises(ValueError, match=r"^seed=.* is invalid: must be None or an integer in"):
        VectorEnv(ScenarioConfig(), 1).reset(seed=seed)
    with pytest.raises(ValueError, match=r"^seed=.* is invalid: must be None or an integer in"):
        MAPParallelEnv().reset(seed=seed)


# -- ScenarioConfig.from_dict([1, 2]) raised AttributeError ----------------------------------
def test_from_dict_of_a_list_is_a_value_error():
    with pytest.raises(ValueError, match=r"^data=\[1, 2\] is invalid: must be a mapping"):
        ScenarioConfig.from_dict([1, 2])
    with pytest.raises(ValueError, match=r"^traffic=\[1\] is invalid: must be a mapping"):
        ScenarioConfig.from_dict({"traffic": [1]})


# -- demand mean 1e25 failed at the first step; area 1e11 allocated 149 GiB ------------------
def test_demand_mean_1e25_is_refused_at_construction():
    with pytest.raises(ValueError, match=r"^traffic\.demand_mean_bps=1e\+25 is invalid"):
        ScenarioConfig().replace(**{"traffic.demand_mean_bps": 1e25})
    # a constant demand never reaches numpy's Poisson bound, but sums of it overflowed
    with pytest.raises(ValueError, match=r"^traffic\.demand_mean_bps=1e\+307 is invalid"):
        ScenarioConfig().replace(
            **{"traffic.demand_mean_bps": 1e307, "traffic.distribution": "constant"}
        )


def test_demands_beyond_the_bound_are_refused_by_evaluate_snapshot():
    assert MAX_DEMAND_BPS == 1e15
    with pytest.raises(
        ValueError, match=r"^demands_bps\[1\]=1e\+307 is invalid: must be <= 1e\+15"
    ):
        evaluate_snapshot(MAP, [[50, 50], [60, 60]], [1e9, 1e307])
    with pytest.raises(ValueError, match=r"^d must be non-negative"):
        as_demands("d", [-1.0], 1)
    res = evaluate_snapshot(MAP, [[50, 50]], [MAX_DEMAND_BPS])
    assert 0 < res.sum_rate_bps < MAX_DEMAND_BPS


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"area_size_m": 1e11}, "area_size_m"),
        ({"area_size_m": 1e11, "step_m": 1e5}, "area_size_m"),  # the lattice alone allowed it
        ({"max_altitude_m": 1e11, "step_m": 1e5}, "max_altitude_m"),
        ({"mbs.position_xy_m": (1e11, 0.0)}, "mbs.position_xy_m"),
    ],
)
def test_an_area_of_1e11_m_is_refused_at_construction(changes, field):
    with pytest.raises(ValueError, match=rf"^{field}=.* is invalid"):
        ScenarioConfig().replace(**changes)


def test_the_widest_zone_is_within_the_coordinate_bound():
    cfg = ScenarioConfig(area_size_m=MAX_COORDINATE_M, step_m=1.0, max_altitude_m=1000.0)
    ues = [list(cfg.zone_high_m[:2]), [0.0, 0.0]]
    res = evaluate_snapshot([[0.0, 0.0, 30.0]], ues, [1e9, 1e9], cfg)
    assert math.isfinite(res.sum_rate_bps)


# -- solve_snapshot with K = 0 and method nlp failed with "high <= 0" ------------------------
@pytest.mark.parametrize("method", ["kmeans", "nlp"])
def test_solve_snapshot_without_ues_parks_the_maps(method):
    cfg = ScenarioConfig()
    pos, res = solve_snapshot(np.zeros((0, 2)), np.zeros(0), cfg, method=method)
    assert pos.tolist() == [[100.0, 100.0, cfg.min_altitude_m]] * cfg.n_maps
    assert res.sum_rate_bps == 0.0 and res.serving.shape == (0,)


def test_solve_snapshot_grid_without_ues_is_a_result():
    pos, res = solve_snapshot(np.zeros((0, 2)), np.zeros(0), n_maps=1, method="grid")
    assert pos.shape == (1, 3) and res.sum_rate_bps == 0.0


# -- UEs at one position with different demands: the sum-rate depended on their order -------
def test_the_sum_rate_does_not_depend_on_the_order_of_tied_ues():
    # (the property test over many snapshots is in test_network)
    cfg = ScenarioConfig()
    n = cfg.map_radio.capacity_ues + 2
    ues = np.tile([[50.0, 50.0]], (n, 1))
    demand = np.linspace(1e8, 3e9, n)
    base = evaluate_snapshot(MAP, ues, demand)
    assert base.serving[:2].tolist() == [MBS, MBS]  # the two smallest demands go to the MBS
    for seed in range(5):
        perm = np.random.default_rng(seed).permutation(n)
        res = evaluate_snapshot(MAP, ues[perm], demand[perm])
        assert res.serving.tolist() == base.serving[perm].tolist()
        assert res.sum_rate_bps == pytest.approx(base.sum_rate_bps, rel=1e-12)
