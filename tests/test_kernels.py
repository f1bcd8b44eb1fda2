"""Issue 22: the hot-path kernels left out of ``__all__`` map finite in-range inputs to
finite outputs.

They do not check their arguments (they run every slot, some over CasADi symbols too);
the validated entry points that call them (ScenarioConfig, VectorEnv, evaluate_snapshot,
slot_energy_j) keep their inputs inside the bounds of docs/model.md section 2.1: positions
within MAX_COORDINATE_M, carriers in CARRIER_RANGE_HZ. Warnings are errors here.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapopt import ScenarioConfig
from mapopt import channel as ch
from mapopt.config import CARRIER_RANGE_HZ, ENVIRONMENT_PRESETS, MBSConfig
from mapopt.energy import MAX_SPEED_MPS, RotaryWingConfig, slot_power_w
from mapopt.env.core import gompertz_delta
from mapopt.kinematics import apply_moves, feasible_actions, in_zone, random_deployment
from mapopt.network import draw_channel, spectral_efficiency
from mapopt.scenario import deploy_ues, draw_demands
from mapopt.targets import assign_targets, cluster_ues, kmeans_batched
from mapopt.validation import MAX_COORDINATE_M

# the farthest two points within the coordinate bound, and the nearest a law is asked about
_DISTANCE = st.floats(1e-3, 2 * 3**0.5 * MAX_COORDINATE_M)
_CARRIER = st.floats(*CARRIER_RANGE_HZ)
_ELEVATION = st.floats(0.0, 90.0)


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def _finite(x) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))


@settings(max_examples=60, deadline=None)
@given(d=_DISTANCE, f=_CARRIER)
def test_free_space_and_abg_losses_are_finite(d, f):
    mbs = MBSConfig()
    assert _finite(ch.free_space_path_loss_db(d, f))
    assert _finite(ch.abg_path_loss_db(d, f, mbs.los_alpha, mbs.los_beta_db, mbs.los_gamma))
    assert _finite(ch.umi_street_canyon_los_probability(d))


@settings(max_examples=60, deadline=None)
@given(h=st.floats(0.0, 2 * MAX_COORDINATE_M), v=st.floats(0.0, 2 * MAX_COORDINATE_M))
def test_elevation_is_finite_and_in_range(h, v):
    theta = float(ch.elevation_deg(h, v))
    assert 0.0 <= theta <= 90.0


@pytest.mark.parametrize("environment", sorted(ENVIRONMENT_PRESETS))
@settings(max_examples=30, deadline=None)
@given(theta=_ELEVATION, d=_DISTANCE, f=_CARRIER)
def test_air_to_ground_laws_are_finite(environment, theta, d, f):
    p = ENVIRONMENT_PRESETS[environment]
    p_los = ch.los_probability(theta, p["los_a"], p["los_b"])
    assert 0.0 <= float(p_los) <= 1.0
    loss = ch.air_to_ground_mean_path_loss_db(
        d, theta, f, p["los_a"], p["los_b"], p["eta_los_db"], p["eta_nlos_db"]
    )
    assert _finite(loss)
    assert _finite(ch.los_mixture_db(p_los, 1.0, 2.0))
    assert _finite(ch.los_mixture_shadowing_std_db(p_los, 1.0, 2.0))


@settings(max_examples=60, deadline=None)
@given(theta=_ELEVATION, aperture=st.floats(0.1, 180.0))
def test_antenna_gain_is_one_of_the_two_lobes(theta, aperture):
    gain = float(ch.map_antenna_gain_dbi(theta, aperture, 8.3, -10.0))
    assert gain in (8.3, -10.0)


@settings(max_examples=60, deadline=None)
@given(v=st.floats(0.0, MAX_SPEED_MPS), vz=st.floats(-MAX_SPEED_MPS, MAX_SPEED_MPS))
def test_slot_power_is_finite_up_to_the_speed_bound(v, vz):
    assert _finite(slot_power_w(v * v, vz, RotaryWingConfig()))


@settings(max_examples=60, deadline=None)
@given(d=st.floats(0.0, 2 * 3**0.5 * MAX_COORDINATE_M), d0=st.floats(0.0, 1e4))
def test_gompertz_delta_is_finite_in_unit_interval(d, d0):
    value = float(gompertz_delta(np.array([d]), d0, 0.9, 0.5)[0])
    assert 0.0 <= value <= 1.0


def test_spectral_efficiency_is_finite_for_finite_sinr():
    sinr = np.array([0.0, 1e-300, 1e-17, 1.0, 1e300])
    assert _finite(spectral_efficiency(sinr))


def test_kinematics_kernels_keep_maps_in_the_zone():
    cfg = ScenarioConfig(n_maps=3)
    rng = np.random.default_rng(0)
    pos = random_deployment(rng, 2, cfg.n_maps, cfg)
    assert in_zone(pos, cfg).all()
    disp = rng.normal(scale=1e6, size=pos.shape)
    new, _ = apply_moves(pos, disp, cfg)
    assert _finite(new) and in_zone(new, cfg).all()
    assert feasible_actions(new, cfg)[..., -1].all()  # hover always feasible


def test_scenario_network_and_target_kernels_are_finite():
    cfg = ScenarioConfig(n_ues=12, n_maps=3)
    rng = np.random.default_rng(1)
    pop = deploy_ues(rng, 2, cfg)
    ues = pop.positions_m(cfg.link.ue_height_m)
    assert _finite(ues[pop.active])
    demand = draw_demands(rng, (2, cfg.ue_capacity), cfg)
    assert _finite(demand)
    draws = draw_channel(rng, 2, cfg.ue_capacity, cfg.n_maps, cfg)
    drawn = [v for v in vars(draws).values() if v is not None]
    assert drawn and all(_finite(v) for v in drawn)
    xy = rng.uniform(0, cfg.area_size_m, (2, 12, 2))
    cent, lab = kmeans_batched(xy, None, cfg.clusters, rng, 2)
    assert _finite(cent) and (lab >= 0).all()
    targets = cluster_ues(np.concatenate([xy, np.ones((2, 12, 1))], -1), None, cfg, rng)
    assert _finite(targets)
    pos = random_deployment(rng, 2, cfg.n_maps, cfg)
    assignment = assign_targets(pos, targets)
    assert assignment.shape == (2, cfg.n_maps)


# -- evaluate_law: the laws on a user's numbers, checked ----------------------------------


@pytest.mark.parametrize("name", ch.LAWS)
def test_evaluate_law_is_the_kernel_on_valid_numbers(name):
    """Every law of LAWS, through evaluate_law, gives the kernel's own numbers."""
    import inspect

    p = ENVIRONMENT_PRESETS["urban"]
    sample = {
        "distance_m": np.array([5.0, 80.0]),
        "distance_2d_m": np.array([5.0, 80.0]),
        "horizontal_m": np.array([3.0, 40.0]),
        "vertical_m": np.array([30.0, 60.0]),
        "height_m": np.array([30.0, 60.0]),
        "elevation_deg": np.array([10.0, 70.0]),
        "elevation_deg_": np.array([10.0, 70.0]),
        "carrier_hz": 28e9,
        "p_los": np.array([0.2, 0.9]),
        "aperture_deg": 60.0,
        "scenario": "umi_av",
        "a": p["los_a"],
        "b": p["los_b"],
    }
    law = getattr(ch, name)
    params = [
        q.name
        for q in inspect.signature(law).parameters.values()
        if q.kind is q.POSITIONAL_OR_KEYWORD
    ]
    args = [sample.get(q, 3.0) for q in params]
    np.testing.assert_array_equal(ch.evaluate_law(name, tuple(args)), law(*args))


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (("free_space_path_loss_db", (0.0, 28e9)), "distance_m"),
        (("free_space_path_loss_db", ([10.0, np.nan], 28e9)), "distance_m"),
        (("free_space_path_loss_db", (10.0, 1.0)), "carrier_hz"),
        (("los_probability", (95.0, 9.6, 0.16)), "elevation_deg"),
        (("los_mixture_db", (1.5, 1.0, 2.0)), "p_los"),
        (("los_mixture_db", (0.5, "1", 2.0)), "los_db"),
        (("aerial_los_probability", (10.0, 30.0, "mars")), "scenario"),
        (("free_space_path_loss_db", (10.0,)), "args"),
        (("free_space_path_loss_db", 10.0), "args"),
        (("no_such_law", (1.0,)), "name"),
    ],
)
def test_evaluate_law_refuses_what_the_kernel_cannot_take(args, field):
    with pytest.raises((ValueError, TypeError), match=field):
        ch.evaluate_law(*args)
