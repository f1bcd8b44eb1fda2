"""Issue 22, the mapopt side: silent wrong numbers, crashes and sizes of the public API.

One test (or a parametrised group) per case of the issue: each ends in a ValueError
(TypeError for an object of the wrong kind) naming the argument, or in a finite, correct
number. Warnings are errors here, so a case "handled" by an inf with a RuntimeWarning fails.
"""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt import validation as validation_module
from mapopt.channel import optimal_altitude_m
from mapopt.config import (
    _SECTIONS,
    BANDWIDTH_RANGE_HZ,
    CARRIER_RANGE_HZ,
    MAX_COUNT,
    MAX_SLOTS,
)
from mapopt.energy import (
    MAX_SPEED_MPS,
    RotaryWingConfig,
    level_flight_power_w,
    slot_energy_j,
    vertical_power_w,
)
from mapopt.env.core import VectorEnv, env_bytes, gompertz_delta
from mapopt.kinematics import as_displacements
from mapopt.network import MBS, spectral_efficiency
from mapopt.planning import check_planner_state, planner_state, rollout
from mapopt.targets import MAX_SKLEARN_SEED, kmeans_sklearn
from mapopt.units import db_to_linear, dbm_to_watt, linear_to_db, thermal_noise_dbm, watt_to_dbm
from mapopt.validation import (
    MAX_COORDINATE_M,
    MAX_EXACT_INT,
    AnyOf,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Vector,
    as_float_array,
    check_int,
    check_memory,
    validate,
    validate_fields,
)

MAP = [[50.0, 50.0, 30.0]]
UES = [[50.0, 50.0], [55.0, 45.0], [180.0, 20.0]]
DEMANDS = [1e9, 1e9, 1e9]


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


class _Hover:
    name = "hover"

    def reset(self, initial_state, rng):
        pass

    def act(self, state):
        return np.full(state.config.n_maps, 6)


class _Returns:
    """A planner whose every move is ``moves``."""

    name = "fixed"

    def __init__(self, moves):
        self.moves = moves

    def reset(self, initial_state, rng):
        pass

    def act(self, state):
        return self.moves


# -- 1. carriers and bandwidths: a NaN and a 0 sum-rate -----------------------------------------
@pytest.mark.parametrize("section", ["map_radio", "mbs"])
@pytest.mark.parametrize("value", [1e-150, 5e-324, 1e5, 2e12, 1e300])
def test_carriers_outside_the_radio_range_are_refused(section, value):
    with pytest.raises(ValueError, match=rf"^{section}\.carrier_hz=.* is invalid: must be"):
        ScenarioConfig().replace(**{f"{section}.carrier_hz": value})


@pytest.mark.parametrize("section", ["map_radio", "mbs"])
@pytest.mark.parametrize("value", [1e30, 10**30, 1e-300, 0.5])
def test_bandwidths_outside_the_range_are_refused(section, value):
    with pytest.raises(ValueError, match=rf"^{section}\.bandwidth_hz=.* is invalid: must be"):
        ScenarioConfig().replace(**{f"{section}.bandwidth_hz": value})


@pytest.mark.parametrize("carrier_hz", CARRIER_RANGE_HZ)
@pytest.mark.parametrize("bandwidth_hz", BANDWIDTH_RANGE_HZ)
def test_the_ends_of_the_ranges_give_finite_rates(carrier_hz, bandwidth_hz):
    cfg = ScenarioConfig().replace(
        **{
            "map_radio.carrier_hz": carrier_hz,
            "mbs.carrier_hz": carrier_hz,
            "map_radio.bandwidth_hz": bandwidth_hz,
            "mbs.bandwidth_hz": bandwidth_hz,
        }
    )
    res = evaluate_snapshot(MAP, UES, DEMANDS, cfg)
    assert math.isfinite(res.sum_rate_bps) and res.sum_rate_bps >= 0
    assert np.all(np.isfinite(res.rate_bps)) and np.all(np.isfinite(res.sinr_db))


def test_a_tiny_sinr_gets_its_rate_not_zero():
    # log2(1 + x) is 0 for x < 1.1e-16; log1p keeps the rate, B x / ln 2 to first order
    x = np.array([1e-20, 1e-12, 1e-5])
    series = (x - x**2 / 2 + x**3 / 3) / math.log(2)  # ln(1 + x) to third order
    np.testing.assert_allclose(spectral_efficiency(x), series, rtol=1e-14)
    assert np.all(np.log2(1.0 + x[:1]) == 0)  # what it was
    # the widest band at the far edge of the coordinate bound: SNR about 1e-12
    cfg = ScenarioConfig().replace(**{"map_radio.bandwidth_hz": 1e12})
    res = evaluate_snapshot([[0.0, 0.0, 1e6]], [[0.0, 0.0]], [1e15], cfg)
    assert res.serving.tolist() == [0]
    sinr = 10.0 ** (res.sinr_db[0] / 10.0)
    assert sinr < 1e-9
    assert res.rate_bps[0] == pytest.approx(1e12 * math.log1p(sinr) / math.log(2), rel=1e-9)


def test_the_spectral_efficiency_keeps_the_bits_of_log2_above_the_switch():
    x = np.geomspace(2.0**-10, 1e12, 2001)
    np.testing.assert_array_equal(spectral_efficiency(x), np.log2(1.0 + x))


# -- 2. the energy model: inf with a RuntimeWarning, and OverflowError ---------------------------
def test_a_speed_of_1e200_is_refused_by_name():
    with pytest.raises(ValueError, match=r"^speed_mps=1e\+200 is invalid: must be at most 1e\+10"):
        level_flight_power_w(1e200)
    with pytest.raises(ValueError, match=r"^speed_mps\[1\]=1e\+200 is invalid"):
        level_flight_power_w([1.0, 1e200])
    with pytest.raises(ValueError, match=r"^vertical_speed_mps=-1e\+300 is invalid"):
        vertical_power_w(-1e300)


@pytest.mark.parametrize("duration_s", [1e-300, 5e-324, 1e-4, 1e300])
def test_a_slot_duration_out_of_range_is_refused(duration_s):
    path = np.array([[[0.0, 0.0, 10.0]], [[5.0, 0.0, 10.0]]])
    with pytest.raises(ValueError, match=r"^slot_duration_s="):
        slot_energy_j(path, duration_s)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("fuselage_drag_ratio", 1e308),
        ("weight_n", 1e308),
        ("blade_angular_velocity_rad_s", 1e200),
        ("air_density_kg_m3", 1e-300),
        ("rotor_disc_area_m2", 1e-300),
        ("rotor_radius_m", 1e-300),
        ("profile_drag_coefficient", 1e300),
    ],
)
def test_rotary_wing_parameters_out_of_range_are_refused(name, value):
    with pytest.raises(ValueError, match=rf"^{name}="):
        RotaryWingConfig(**{name: value})


@pytest.mark.parametrize("end", ["lo", "hi"])
def test_every_parameter_at_its_bound_gives_finite_powers_up_to_the_top_speed(end):
    table = RotaryWingConfig._parameter_constraints
    values = {}
    for name, constraint in table.items():
        if isinstance(constraint, Real):
            lo = constraint.lo if constraint.closed in ("both", "left") else 1e-300
            values[name] = lo if end == "lo" else constraint.hi
    cfg = RotaryWingConfig(**values)
    power = level_flight_power_w([0.0, 1.0, MAX_SPEED_MPS], cfg)
    assert np.all(np.isfinite(power)) and np.all(power > 0)
    assert math.isfinite(vertical_power_w(MAX_SPEED_MPS, cfg))
    # the fastest move a scenario makes: the coordinate bound crossed in the shortest slot
    path = np.array([[[-1e6, -1e6, -1e6]], [[1e6, 1e6, 1e6]]])
    assert np.all(np.isfinite(slot_energy_j(path, 1e-3, cfg)))


# -- 3. sizes: counts of 10**30, and allocations no machine has ----------------------------------
COUNT_FIELDS = [
    "n_maps",
    "n_ues",
    "n_clusters",
    "map_radio.capacity_ues",
    "mobility.max_ues",
    "observation.max_neighbour_ues",
    "observation.max_neighbour_maps",
    "reward.kmeans_restarts",
    "reward.target_warm_iterations",
]
SLOT_FIELDS = [
    "episode_length_slots",
    "mobility.pause_slots",
    "reward.target_update_period_slots",
    "reward.target_full_refresh_period_slots",
]


@pytest.mark.parametrize("name", COUNT_FIELDS)
@pytest.mark.parametrize("value", [MAX_COUNT + 1, 10**9, 10**30])
def test_counts_beyond_the_bound_are_refused_by_the_config(name, value):
    with pytest.raises(ValueError, match=rf"^{name}={value} is invalid: must be (None or )?an int"):
        ScenarioConfig().replace(**{name: value})


@pytest.mark.parametrize("name", SLOT_FIELDS)
def test_slot_counts_beyond_the_bound_are_refused_by_the_config(name):
    with pytest.raises(ValueError, match=rf"^{name}=\d+ is invalid: must be (None or )?an integer"):
        ScenarioConfig().replace(**{name: 10**30})
    assert ScenarioConfig().replace(**{name: MAX_SLOTS})  # the bound itself is accepted


def test_a_capacity_beyond_the_ues_never_binds():
    # the matching's (M, capacity) table was allocated at the capacity (10**12: MemoryError)
    ues = np.random.default_rng(0).uniform(30, 70, (40, 2))
    big = ScenarioConfig().replace(**{"map_radio.capacity_ues": MAX_COUNT})
    exact = ScenarioConfig().replace(**{"map_radio.capacity_ues": 40})
    a = evaluate_snapshot(MAP, ues, np.full(40, 1e8), big)
    b = evaluate_snapshot(MAP, ues, np.full(40, 1e8), exact)
    np.testing.assert_array_equal(a.serving, b.serving)
    assert a.sum_rate_bps == b.sum_rate_bps


def test_a_vector_env_beyond_memory_is_refused_with_the_estimate():
    with pytest.raises(ValueError, match=r"^VectorEnv\(num_envs=1000000000000\) .*needs about"):
        VectorEnv(num_envs=10**12)
    cfg = ScenarioConfig(n_ues=MAX_COUNT)
    with pytest.raises(ValueError, match=r"needs about [\d.]+ GiB of memory \(.* available\)"):
        VectorEnv(cfg, num_envs=10**5)


def test_without_a_memory_reading_a_count_bound_still_holds(monkeypatch):
    monkeypatch.setattr(validation_module, "available_memory_bytes", lambda: None)
    with pytest.raises(ValueError, match=r"^num_envs=1000000000000 is invalid"):
        VectorEnv(num_envs=10**12)
    with pytest.raises(ValueError, match=r"^steps=10000000000000 is invalid"):
        rollout(_Hover(), ScenarioConfig(), 0, 10**13)


def test_rollout_refuses_steps_whose_record_would_not_fit():
    with pytest.raises(ValueError, match=r"^rollout\(steps=10000000000000\) .*needs about"):
        rollout(_Hover(), ScenarioConfig(), 0, 10**13)


def test_the_env_estimate_covers_the_measured_peak():
    cfg = ScenarioConfig(n_ues=2000).replace(**{"mobility.model": "group_random_waypoint"})
    VectorEnv(cfg, num_envs=1).reset(seed=0)  # imports and compilations outside the count
    tracemalloc.start()
    try:
        env = VectorEnv(cfg, num_envs=2)
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.full((2, cfg.n_maps), 6))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    estimate = env_bytes(cfg, 2)
    assert peak <= estimate <= 5 * peak


def test_huge_ints_of_real_fields_become_floats():
    # numpy cannot compute with a Python int beyond int64 (step_m=10**30: OverflowError)
    assert validate("x", 2**60, Real()) == 2.0**60 and type(validate("x", 2**60, Real())) is float
    assert type(validate("x", MAX_EXACT_INT, Real())) is int
    with pytest.raises(ValueError, match=r"^step_m=1000000000000000000000000000000 is invalid"):
        ScenarioConfig(step_m=10**30)


# -- 4. rollout(None) and ragged actions ------------------------------------------------------
@pytest.mark.parametrize("planner", [None, object(), "hover", _Hover])
def test_rollout_refuses_a_non_planner_with_a_type_error(planner):
    with pytest.raises(TypeError, match=r"^planner=.* is invalid: must be a Planner"):
        rollout(planner, ScenarioConfig(), 0, 2)


@pytest.mark.parametrize("moves", [[[0, 0, 0], [1, 2], [0, 0, 0]], [0, [1, 2], 3]])
def test_a_ragged_action_names_the_action_and_the_shape(moves):
    with pytest.raises(ValueError, match=r"^actions must be .*of shape \(3,\) or \(3, 3\); got a"):
        rollout(_Returns(moves), ScenarioConfig(), 0, 2)
    env = VectorEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^actions must be .*of shape \(1, 3\) or \(1, 3, 3\)"):
        env.step([moves])
    with pytest.raises(ValueError, match=r"ragged list"):
        as_displacements(moves, 3, 5.0)


# -- 5. seeds reaching scikit-learn ---------------------------------------------------------------
@pytest.mark.parametrize("seed", [2**32, -1, 2**64, 1.5, True])
def test_kmeans_seeds_outside_scikit_learns_range_are_refused_by_name(seed):
    points = np.random.default_rng(0).uniform(0, 100, (12, 2))
    with pytest.raises(ValueError, match=r"^seed=.* is invalid: must be an integer in \[0, 4294"):
        kmeans_sklearn(points, 3, seed=seed)


def test_the_largest_kmeans_seed_is_accepted():
    points = np.random.default_rng(0).uniform(0, 100, (12, 2))
    cent, labels = kmeans_sklearn(points, 3, seed=MAX_SKLEARN_SEED)
    assert cent.shape == (3, 2) and labels.shape == (12,)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_clusters": 0}, "n_clusters"),
        ({"n_init": 0}, "n_init"),
        ({"points": [[1.0, 2.0], [3.0]]}, "points"),
        ({"points": np.zeros(4)}, "points"),
        ({"points": [[0.0], [1.0], [2.0], [3.0]]}, None),
    ],
)
def test_kmeans_arguments_are_checked(kwargs, name):
    args = {"points": np.zeros((4, 2)), "n_clusters": 2, **kwargs}
    if name is None:  # points on a line are a valid point set
        assert kmeans_sklearn(**args)[0].shape == (2, 1)
        return
    with pytest.raises(ValueError, match=rf"^{name}[= ]"):
        kmeans_sklearn(**args)


# -- 6. duplicated UEs at capacity: the sum-rate's last bit depended on their order ----------------
def _duplicated_snapshot(seed):
    rng = np.random.default_rng(seed)
    base = rng.uniform(20, 150, (15, 2))
    ues = np.concatenate([base, base[:10]])  # ten UEs twice, at one position each
    demand = rng.poisson(1000, 25) * 1e6
    demand[15:] = demand[:10]
    maps = np.array([[50.0, 50.0, 30.0], [120.0, 60.0, 35.0]])
    return maps, ues, demand


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 20), perm=st.permutations(range(25)))
def test_the_sum_rate_of_duplicated_ues_is_bit_identical_in_any_order(seed, perm):
    maps, ues, demand = _duplicated_snapshot(seed)
    perm = np.asarray(perm)
    base = evaluate_snapshot(maps, ues, demand)
    res = evaluate_snapshot(maps, ues[perm], demand[perm])
    assert res.sum_rate_bps == base.sum_rate_bps  # bit for bit, not approx
    np.testing.assert_array_equal(np.sort(res.served_bps), np.sort(base.served_bps))


def test_fifty_permutations_of_duplicated_ues_give_one_sum_rate():
    # the measure: 29 of 50 permutations moved the last bit
    maps, ues, demand = _duplicated_snapshot(1)
    base = evaluate_snapshot(maps, ues, demand)
    assert np.sum(base.serving >= 0) >= 2 and np.any(base.serving == MBS)
    sums = set()
    for s in range(50):
        p = np.random.default_rng(s).permutation(25)
        sums.add(evaluate_snapshot(maps, ues[p], demand[p]).sum_rate_bps)
    assert sums == {base.sum_rate_bps}


# -- 7. the rest of the public API: units, channel helpers, rewards, planner states ---------------
@pytest.mark.parametrize(
    ("call", "pattern"),
    [
        (lambda: db_to_linear(1e308), r"^value_db=1e\+308 is invalid"),
        (lambda: db_to_linear([0.0, math.nan]), r"^value_db contains NaN"),
        (lambda: dbm_to_watt(4000.0), r"^power_dbm=4000\.0 is invalid"),
        (lambda: linear_to_db(0.0), r"^value=0\.0 is invalid: must be positive"),
        (lambda: linear_to_db([-1.0]), r"^value=-1\.0 is invalid"),
        (lambda: watt_to_dbm("1"), r"^power_w must be a numeric array"),
        (lambda: thermal_noise_dbm(0.0), r"^bandwidth_hz=0\.0 is invalid"),
        (lambda: thermal_noise_dbm(1e6, math.nan), r"^noise_psd_dbm_per_hz=nan is invalid"),
        (lambda: optimal_altitude_m(1e300, "urban", 28e9), r"^max_path_loss_db=1e\+300"),
        (lambda: optimal_altitude_m(120.0, "urban", 1e-150), r"^carrier_hz=1e-150"),
    ],
)
def test_units_and_channel_helpers_refuse_what_gives_inf_or_nan(call, pattern):
    with pytest.raises(ValueError, match=pattern):
        call()


def test_units_keep_their_values():
    assert float(db_to_linear(10.0)) == 10.0 and float(linear_to_db(100.0)) == 20.0
    assert float(dbm_to_watt(30.0)) == 1.0 and float(watt_to_dbm(1.0)) == 30.0
    assert thermal_noise_dbm(10e6) == pytest.approx(-104.0)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("map_radio.aperture_deg", 1e-12),
        ("map_radio.los_a", 1e30),
        ("map_radio.los_b", 1e15),
        ("reward.max_distance_m", 5e-324),
        ("reward.rate_scale_bps", 5e-324),
        ("reward.d0_m", 1e30),
        ("slot_duration_s", 1e-300),
        ("step_m", 1e300),
    ],
)
def test_scenario_values_that_gave_a_crash_or_inf_are_refused(name, value):
    with pytest.raises(ValueError, match=rf"^{name}="):
        ScenarioConfig().replace(**{name: value})


def test_the_gompertz_indicator_reaches_its_limit_without_a_warning():
    assert gompertz_delta(np.array([0.0]), 1e6, 0.9, 10.0).tolist() == [1.0]


def test_a_near_zero_decorrelation_distance_decorrelates_without_a_warning():
    cfg = ScenarioConfig().replace(
        **{
            "link.shadowing_correlation": "distance",
            "map_radio.shadowing_decorrelation_m": 5e-324,
            "mbs.shadowing_decorrelation_m": 5e-324,
            "mobility.model": "group_random_waypoint",
        }
    )
    env = VectorEnv(cfg)
    env.reset(seed=0)
    for _ in range(3):
        _, rewards, _, _, info = env.step(np.array([[0, 1, 4]]))
    assert np.all(np.isfinite(info["sum_rate_bps"])) and np.all(np.isfinite(rewards))


def _state():
    env = VectorEnv()
    obs = env.reset(seed=0)
    return planner_state(env, 0, obs)


@pytest.mark.parametrize(
    ("observation", "pattern"),
    [
        (None, r"^observation=None is invalid: must be a mapping"),
        ({}, r"^observation\['ue_relative_m'\] is missing"),
        ({"ue_relative_m": np.full((3, 15, 3), np.nan)}, r"contains NaN"),
        ({"ue_relative_m": np.zeros((2, 15, 3))}, r"leading M axis of 3 rows"),
        ({"ue_relative_m": [[1.0, 2.0], [3.0]]}, r"^observation\['ue_relative_m'\] must be"),
    ],
)
def test_check_planner_state_refuses_observations_a_planner_cannot_read(observation, pattern):
    state = dataclasses.replace(_state(), observation=observation)
    with pytest.raises(ValueError, match=pattern):
        check_planner_state(state, ("ue_relative_m",))


def test_check_planner_state_accepts_the_environments_observation():
    state = _state()
    check_planner_state(state, tuple(state.observation))  # masks are bools: accepted
    check_planner_state(dataclasses.replace(state, observation={}))  # nothing required


# -- the sweep: every numeric field of ScenarioConfig at absurd values -----------------------------
def _numeric_fields():
    base = ScenarioConfig()
    names = [f.name for f in dataclasses.fields(base) if f.name not in _SECTIONS]
    names += [
        f"{section}.{f.name}"
        for section in _SECTIONS
        for f in dataclasses.fields(getattr(base, section))
    ]
    return names


# a scenario where every field matters: moving UEs joining and leaving, random LoS states,
# correlated shadowing, no cap on the k-means restarts
_BUSY = ScenarioConfig().replace(
    **{
        "mobility.model": "group_random_waypoint",
        "mobility.join_probability": 0.1,
        "mobility.leave_probability": 0.1,
        "mobility.max_ues": 30,
        "link.los_mode": "random",
        "link.shadowing_correlation": "distance",
        "reward.kmeans_restart_budget_pairs": None,
    }
)


@pytest.mark.parametrize("name", _numeric_fields())
@pytest.mark.parametrize("value", [10**30, 1e300, 1e-300, 5e-324])
def test_every_field_at_an_absurd_value_is_refused_or_gives_finite_numbers(name, value):
    try:
        cfg = _BUSY.replace(**{name: value})
    except ValueError as err:
        # the field itself, or a check across fields that names it (area_size_m in
        # "cluster_radius_m=25.0 is invalid: must be < area_size_m / 2")
        assert name.rpartition(".")[2] in str(err).partition(" is invalid")[2] or str(
            err
        ).startswith(f"{name}=")
        return
    env = VectorEnv(cfg, num_envs=2)
    obs = env.reset(seed=0)
    for _ in range(3):
        obs, rewards, _, _, info = env.step(np.full((2, cfg.n_maps), 6))
    assert np.all(np.isfinite(info["sum_rate_bps"])) and np.all(info["sum_rate_bps"] >= 0)
    assert np.all(np.isfinite(rewards))
    assert all(np.all(np.isfinite(v)) for v in obs.values() if v.dtype.kind == "f")


def test_rollout_on_step_hook_sees_every_slot():
    """The hook gets t, the advanced env and the step's info; its rates are the Rollout's."""
    config = ScenarioConfig(n_ues=6, n_maps=2)
    seen: list[int] = []
    rates: list[float] = []
    positions: list[np.ndarray] = []

    def on_step(t, env, info):
        seen.append(t)
        rates.append(float(info["sum_rate_bps"][0]))
        positions.append(env.map_positions_m[0].copy())
        assert "network" in info and "state" in info and "demand_bps" in info

    plain = rollout(_Hover(), config, seed=3, steps=5)
    hooked = rollout(_Hover(), config, seed=3, steps=5, on_step=on_step)
    assert seen == list(range(5))
    np.testing.assert_array_equal(np.array(rates), hooked.sum_rate_bps)
    np.testing.assert_array_equal(hooked.sum_rate_bps, plain.sum_rate_bps)
    np.testing.assert_array_equal(np.array(positions), hooked.map_positions_m[1:])


def test_rollout_refuses_a_non_callable_on_step():
    with pytest.raises(TypeError, match="on_step"):
        rollout(_Hover(), ScenarioConfig(n_ues=4), seed=0, steps=2, on_step=3)


class _Displacer:
    """Returns displacements (M, 3), one of them longer than a step (a replayed path)."""

    name = "displacer"

    def reset(self, initial_state, rng):
        self.n = initial_state.map_positions_m.shape[0]

    def act(self, state):
        disp = np.zeros((self.n, 3))
        disp[0, 0] = 0.5 * state.config.step_m
        disp[-1, 1] = 3.0 * state.config.step_m  # shortened by the env, counted as a violation
        return disp


def test_rollout_drives_a_planner_returning_displacements():
    config = ScenarioConfig(n_ues=4, n_maps=2)
    out = rollout(_Displacer(), config, seed=1, steps=3)
    assert np.all(np.isfinite(out.sum_rate_bps))
    steps = np.linalg.norm(np.diff(out.map_positions_m, axis=0), axis=-1)
    assert np.all(steps <= config.step_m * (1 + 1e-9))
    assert out.violations.sum() >= 1


# -- 7. the validation helpers check their own arguments ----------------------------------------
_NAN, _INF = float("nan"), float("inf")


def _rotor_table():
    return type(RotaryWingConfig())._parameter_constraints


_BAD_HELPER_ARGUMENTS = {
    "InstanceOf(cls=None)": (lambda: InstanceOf(None), TypeError, "cls"),
    "InstanceOf(cls='abc')": (lambda: InstanceOf("abc"), TypeError, "cls"),
    "InstanceOf(cls=object())": (lambda: InstanceOf(object()), TypeError, "cls"),
    "InstanceOf(cls=())": (lambda: InstanceOf(()), TypeError, "cls"),
    "InstanceOf(cls=(int, 3))": (lambda: InstanceOf((int, 3)), TypeError, "cls"),
    "InstanceOf(description=3)": (lambda: InstanceOf(int, 3), TypeError, "description"),
    "Options(None)": (lambda: Options(None), TypeError, "options"),
    "Options(object())": (lambda: Options(object()), TypeError, "options"),
    "Options('full')": (lambda: Options("full"), TypeError, "options"),
    "Options(())": (lambda: Options(()), ValueError, "options"),
    "Real(allow_inf=nan)": (lambda: Real(allow_inf=_NAN), TypeError, "allow_inf"),
    "Real(allow_inf=1)": (lambda: Real(allow_inf=1), TypeError, "allow_inf"),
    "Real(allow_inf='yes')": (lambda: Real(allow_inf="yes"), TypeError, "allow_inf"),
    "Real(lo='abc')": (lambda: Real("abc"), TypeError, "lo"),
    "Real(lo=True)": (lambda: Real(True), TypeError, "lo"),
    "Real(lo=nan)": (lambda: Real(_NAN), ValueError, "lo"),
    "Real(hi=inf)": (lambda: Real(0, _INF), ValueError, "hi"),
    "Real(hi=np.nan)": (lambda: Real(0, np.float64("nan")), ValueError, "hi"),
    "Real(lo > hi)": (lambda: Real(1, 0), ValueError, "hi"),
    "Real(closed=array)": (lambda: Real(closed=np.array(["both"])), ValueError, "closed"),
    "Integer(lo=2.5)": (lambda: Integer(2.5), TypeError, "lo"),
    "Integer(lo='abc')": (lambda: Integer("abc"), TypeError, "lo"),
    "Integer(hi=nan)": (lambda: Integer(0, _NAN), TypeError, "hi"),
    "Integer(lo > hi)": (lambda: Integer(5, 1), ValueError, "hi"),
    "Vector(length=nan)": (lambda: Vector(_NAN), TypeError, "length"),
    "Vector(length=inf)": (lambda: Vector(_INF), TypeError, "length"),
    "Vector(length=2.5)": (lambda: Vector(2.5), TypeError, "length"),
    "Vector(length=-1)": (lambda: Vector(-1), ValueError, "length"),
    "Vector(item='x')": (lambda: Vector(2, "x"), TypeError, "item"),
    "Optional(inner=None)": (lambda: Optional(None), TypeError, "inner"),
    "AnyOf(Real(), None)": (lambda: AnyOf(Real(), None), TypeError, r"constraints\[1\]"),
    "as_float_array(shape_tail=object())": (
        lambda: as_float_array("x", [1.0], shape_tail=object()),
        TypeError,
        "shape_tail",
    ),
    "as_float_array(shape_tail=None)": (
        lambda: as_float_array("x", [1.0], shape_tail=None),
        TypeError,
        "shape_tail",
    ),
    "as_float_array(shape_tail=[3])": (
        lambda: as_float_array("x", [[1.0, 2.0, 3.0]], shape_tail=[3]),
        TypeError,
        "shape_tail",
    ),
    "as_float_array(shape_tail=(-1,))": (
        lambda: as_float_array("x", [1.0], shape_tail=(-1,)),
        ValueError,
        "shape_tail",
    ),
    "check_int(lo='abc')": (lambda: check_int("n", 3, "abc"), TypeError, "lo"),
    "check_int(lo=object())": (lambda: check_int("n", 3, object()), TypeError, "lo"),
    "check_int(hi='abc')": (lambda: check_int("n", 3, 0, "abc"), TypeError, "hi"),
    "check_int(hi=object())": (lambda: check_int("n", 3, 0, object()), TypeError, "hi"),
    "check_memory(needed_bytes=None)": (
        lambda: check_memory("f(n=3)", None, "use less"),
        TypeError,
        "needed_bytes",
    ),
    "check_memory(needed_bytes='abc')": (
        lambda: check_memory("f(n=3)", "abc", "use less"),
        TypeError,
        "needed_bytes",
    ),
    "check_memory(needed_bytes=object())": (
        lambda: check_memory("f(n=3)", object(), "use less"),
        TypeError,
        "needed_bytes",
    ),
    "check_memory(needed_bytes=1+1j)": (
        lambda: check_memory("f(n=3)", 1 + 1j, "use less"),
        TypeError,
        "needed_bytes",
    ),
    "check_memory(needed_bytes=nan)": (
        lambda: check_memory("f(n=3)", _NAN, "use less"),
        ValueError,
        "needed_bytes",
    ),
    "check_memory(needed_bytes=-1)": (
        lambda: check_memory("f(n=3)", -1.0, "use less"),
        ValueError,
        "needed_bytes",
    ),
    "check_memory(what=None)": (lambda: check_memory(None, 1.0, "use less"), TypeError, "what"),
    "check_memory(hint=1.5)": (lambda: check_memory("f(n=3)", 1.0, 1.5), TypeError, "hint"),
    "validate(constraint=None)": (lambda: validate("x", 0.5, None), TypeError, "constraint"),
    "validate(constraint='abc')": (lambda: validate("x", 0.5, "abc"), TypeError, "constraint"),
    "validate(constraint=object())": (
        lambda: validate("x", 0.5, object()),
        TypeError,
        "constraint",
    ),
    "validate(name=None)": (lambda: validate(None, 0.5, Real()), TypeError, "name"),
    "validate_fields(obj=None)": (lambda: validate_fields(None, _rotor_table()), TypeError, "obj"),
    "validate_fields(obj='abc')": (
        lambda: validate_fields("abc", _rotor_table()),
        TypeError,
        "obj",
    ),
    "validate_fields(table=None)": (
        lambda: validate_fields(RotaryWingConfig(), None),
        TypeError,
        "table",
    ),
    "validate_fields(table='abc')": (
        lambda: validate_fields(RotaryWingConfig(), "abc"),
        TypeError,
        "table",
    ),
    "validate_fields(table={'weight_n': None})": (
        lambda: validate_fields(RotaryWingConfig(), {"weight_n": None}),
        TypeError,
        r"table\['weight_n'\]",
    ),
    "validate_fields(prefix=None)": (
        lambda: validate_fields(RotaryWingConfig(), _rotor_table(), None),
        TypeError,
        "prefix",
    ),
    "validate_fields(prefix=1.5)": (
        lambda: validate_fields(RotaryWingConfig(), _rotor_table(), 1.5),
        TypeError,
        "prefix",
    ),
}


@pytest.mark.parametrize("case", sorted(_BAD_HELPER_ARGUMENTS))
def test_validation_helpers_refuse_their_own_bad_arguments_by_name(case):
    call, error, name = _BAD_HELPER_ARGUMENTS[case]
    with pytest.raises(error, match=rf"^{name}=.* is invalid: must be "):
        call()


def test_validation_helpers_keep_their_valid_behaviour():
    # bounds are stored as written (descriptions unchanged), numpy bounds accepted
    assert Real(0, 1e6, closed="right").describe() == "a finite number in (0, 1000000.0]"
    assert Real(np.float64(0.5), 2).convert(1) == 1
    assert Integer(np.int64(1), 10**30).describe() == (
        "an integer in [1, 1000000000000000000000000000000]"
    )
    assert Vector(np.int64(2)).convert([1, 2.5]) == (1, 2.5)
    assert Options(["a", "b"]).convert("b") == "b"
    assert Options((-1,)).convert(-1) == -1
    assert InstanceOf((int, float)).describe() == "a int or a float"
    assert AnyOf().convert(1) is validation_module.REJECT
    assert check_int("n", np.int64(3), 0, None) == 3
    assert as_float_array("x", [[1.0, 2.0, 3.0]], shape_tail=(3,)).shape == (1, 3)
    check_memory("f(n=3)", np.float64(1e3), "use less")
    check_memory("f(n=3)", 0, "use less")
    rotor = RotaryWingConfig()
    validate_fields(rotor, _rotor_table(), "rotor.")
    assert rotor == RotaryWingConfig()


def test_check_memory_reports_an_int_beyond_the_float_range(monkeypatch):
    monkeypatch.setattr(validation_module, "available_memory_bytes", lambda: 2**30)
    with pytest.raises(ValueError, match=r"^f\(n=3\) needs about inf GiB of memory"):
        check_memory("f(n=3)", 10**400, "use less")


# -- 8. kmeans_sklearn: huge, tiny and duplicated points ----------------------------------
_SIX_UES = np.array([[50, 50], [60, 55], [70, 40], [150, 130], [140, 120], [130, 140]], float)


@pytest.mark.parametrize("value", [1e300, -1e300, 2 * MAX_COORDINATE_M, 1e308])
def test_kmeans_refuses_coordinates_beyond_the_bound_by_name(value):
    points = _SIX_UES.copy()
    points[-1, -1] = value
    with pytest.raises(ValueError, match=r"^points\[5\]=.* is invalid: must be within \+-1e\+06"):
        kmeans_sklearn(points, 2)


def test_kmeans_accepts_coordinates_at_the_bound():
    points = _SIX_UES.copy()
    points[-1] = [MAX_COORDINATE_M, -MAX_COORDINATE_M]
    cent, labels = kmeans_sklearn(points, 2)
    assert np.all(np.isfinite(cent)) and labels.shape == (6,)


@pytest.mark.parametrize("exponent", [-1000, -1060, -300])
def test_kmeans_of_tiny_points_is_the_magnified_clustering_shrunk_exactly(exponent):
    # a power of two scales exactly: centroids bit-identical to the unscaled ones, scaled
    cent, labels = kmeans_sklearn(_SIX_UES, 2, seed=3)
    tiny_cent, tiny_labels = kmeans_sklearn(np.ldexp(_SIX_UES, exponent), 2, seed=3)
    np.testing.assert_array_equal(tiny_labels, labels)
    np.testing.assert_array_equal(tiny_cent, np.ldexp(cent, exponent))


def test_kmeans_of_points_at_1e_300_m_separates_the_two_groups():
    cent, labels = kmeans_sklearn(_SIX_UES * 1e-300, 2)
    ref_cent, ref_labels = kmeans_sklearn(_SIX_UES, 2)
    np.testing.assert_array_equal(labels, ref_labels)
    np.testing.assert_allclose(cent, ref_cent * 1e-300, rtol=1e-12)


def _raw_sklearn(points, n_clusters, seed=0, n_init=10):
    from sklearn.cluster import KMeans

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        km = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed).fit(points)
    return km.cluster_centers_, km.labels_


@pytest.mark.parametrize(
    ("points", "n_clusters"),
    [
        ([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]], 3),
        ([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0]], 4),
        ([[5.0, 5.0]] * 4, 2),
        ([[0.0, 0.0]] * 6, 3),
        ([[5.0, 5.0]], 2),  # fewer points than clusters: padded by repeating
        ([[1.0, 2.0], [3.0, 4.0]], 5),
    ],
)
def test_kmeans_with_fewer_distinct_points_than_clusters_puts_each_on_a_centroid(
    points, n_clusters
):
    points = np.array(points)
    cent, labels = kmeans_sklearn(points, n_clusters)  # warnings are errors here
    assert cent.shape == (n_clusters, 2) and labels.shape == (points.shape[0],)
    assert np.all((labels >= 0) & (labels < n_clusters))
    np.testing.assert_array_equal(cent[labels], points)
    if points.shape[0] >= n_clusters:  # scikit-learn's own result, only its warning silenced
        ref_cent, ref_labels = _raw_sklearn(points, n_clusters)
        np.testing.assert_array_equal(cent, ref_cent)
        np.testing.assert_array_equal(labels, ref_labels)


def test_kmeans_of_distinct_points_is_scikit_learns_result_bit_for_bit():
    points = np.random.default_rng(7).uniform(0, 500, (40, 2))
    cent, labels = kmeans_sklearn(points, 4, seed=11, n_init=3)
    ref_cent, ref_labels = _raw_sklearn(points, 4, seed=11, n_init=3)
    np.testing.assert_array_equal(cent, ref_cent)
    np.testing.assert_array_equal(labels, ref_labels)


def test_kmeans_refuses_a_clustering_whose_work_would_take_minutes():
    # 100 000 clusters of two points: the padded Lloyd steps would run for hours
    with pytest.raises(ValueError, match=r"^n_clusters=100000 is invalid: .*MAX_KMEANS_WORK"):
        kmeans_sklearn(np.array([[40.0, 40.0], [60.0, 60.0]]), 100_000)
    cent, labels = kmeans_sklearn(np.array([[40.0, 40.0], [60.0, 60.0]]), 2)
    assert sorted(map(tuple, cent.tolist())) == [(40.0, 40.0), (60.0, 60.0)]
