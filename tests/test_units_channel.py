"""Unit converters and channel laws against hand-computed or published values.

Every expected value below is either written out as the formula evaluated with
``math`` (an independent re-derivation, not a call into mapopt) or a number
published in the cited reference; each test says which.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapopt.channel import (
    APERTURE_EDGE_TOLERANCE_DEG,
    UMI_LOS_BREAKPOINT_M,
    UMI_LOS_DECAY_M,
    abg_path_loss_db,
    air_to_ground_mean_path_loss_db,
    aperture_min_elevation_deg,
    coverage_radius_m,
    covering_altitude_m,
    elevation_deg,
    elevation_shadowing_std_db,
    free_space_path_loss_db,
    in_aperture,
    los_mixture_db,
    los_mixture_shadowing_std_db,
    los_probability,
    map_antenna_gain_dbi,
    optimal_altitude_m,
    optimal_elevation_deg,
    umi_street_canyon_los_probability,
)
from mapopt.config import ENVIRONMENT_PRESETS, MAPRadioConfig
from mapopt.units import (
    SPEED_OF_LIGHT_MPS,
    db_to_linear,
    dbm_to_watt,
    linear_to_db,
    thermal_noise_dbm,
    watt_to_dbm,
)

C = 299_792_458.0

# Al-Hourani, Kandeepan, Lardner, "Optimal LAP Altitude for Maximum Coverage",
# IEEE WCL 2014, Table I: (a, b, eta_LoS dB, eta_NLoS dB), elevation in degrees.
AL_HOURANI_2014 = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
    "highrise": (27.23, 0.08, 2.3, 34.0),
}
# Same letter: optimal elevation angle theta_opt (degrees) of each environment.
AL_HOURANI_2014_OPTIMAL_ELEVATION_DEG = {
    "suburban": 20.34,
    "urban": 42.44,
    "dense_urban": 54.62,
    "highrise": 75.52,
}


# ---------------------------------------------------------------------------
# units
# ---------------------------------------------------------------------------


def test_speed_of_light_is_exact_si_value():
    # SI definition of the metre: c = 299 792 458 m/s exactly.
    assert SPEED_OF_LIGHT_MPS == C


@pytest.mark.parametrize(
    ("value_db", "linear"),
    [(0.0, 1.0), (10.0, 10.0), (20.0, 100.0), (-30.0, 1e-3), (10 * math.log10(2.0), 2.0)],
)
def test_db_to_linear_hand_values(value_db, linear):
    # 10 ** (x / 10) by hand.
    assert float(db_to_linear(value_db)) == pytest.approx(linear, rel=1e-12)
    assert float(linear_to_db(linear)) == pytest.approx(value_db, abs=1e-12)


def test_dbm_watt_hand_values():
    # 30 dBm = 1 W, 0 dBm = 1 mW, 43 dBm = 10**1.3 W = 19.95 W.
    assert float(dbm_to_watt(30.0)) == pytest.approx(1.0, rel=1e-12)
    assert float(dbm_to_watt(0.0)) == pytest.approx(1e-3, rel=1e-12)
    assert float(dbm_to_watt(43.0)) == pytest.approx(19.952623149688797, rel=1e-12)
    assert float(watt_to_dbm(1e-3)) == pytest.approx(0.0, abs=1e-12)
    assert float(watt_to_dbm(100.0)) == pytest.approx(50.0, abs=1e-12)


def test_converters_round_trip_and_keep_shape():
    rng = np.random.default_rng(0)
    values = 10.0 ** rng.uniform(-20, 20, size=(4, 5, 3))
    back = db_to_linear(linear_to_db(values))
    assert back.shape == values.shape
    np.testing.assert_allclose(back, values, rtol=1e-12)
    dbm = rng.uniform(-150, 90, size=(7, 2))
    back_dbm = watt_to_dbm(dbm_to_watt(dbm))
    assert back_dbm.shape == dbm.shape
    np.testing.assert_allclose(back_dbm, dbm, rtol=0, atol=1e-11)


@pytest.mark.parametrize(
    ("bandwidth_hz", "n0", "nf", "expected"),
    [
        # -174 + 10 log10(10e6) + 9 = -174 + 70 + 9
        (10e6, -174.0, 9.0, -95.0),
        # -174 + 10 log10(500e6) + 9 = -174 + 86.98970 + 9
        (500e6, -174.0, 9.0, -174.0 + 10 * math.log10(500e6) + 9.0),
        (1.0, -174.0, 0.0, -174.0),
        (20e6, -170.0, 7.0, -170.0 + 73.01029995663981 + 7.0),
    ],
)
def test_thermal_noise_hand_values(bandwidth_hz, n0, nf, expected):
    assert thermal_noise_dbm(bandwidth_hz, n0, nf) == pytest.approx(expected, abs=1e-9)


def test_thermal_noise_default_is_minus_174_dbm_per_hz():
    # Table I: N0 = -174 dBm/Hz; no noise figure by default: -174 + 70 = -104 dBm.
    assert thermal_noise_dbm(10e6) == pytest.approx(-104.0, abs=1e-12)
    assert thermal_noise_dbm(500e6) == pytest.approx(-174.0 + 86.98970004336019, abs=1e-9)


# ---------------------------------------------------------------------------
# free-space path loss
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("d", "f"), [(1.0, 2e9), (100.0, 28e9), (28.5, 28e9), (1000.0, 2e9), (3.7, 5.8e9)]
)
def test_fspl_matches_definition(d, f):
    # 20 log10(4 pi f d / c), evaluated by hand.
    expected = 20.0 * math.log10(4.0 * math.pi * f * d / C)
    assert float(free_space_path_loss_db(d, f)) == pytest.approx(expected, abs=1e-10)


def test_fspl_textbook_form_and_numbers():
    # Textbook form 20 log10(d_km) + 20 log10(f_MHz) + 32.4478 (Friis with exact c).
    for d, f in [(100.0, 28e9), (1.0, 2e9), (250.0, 2e9)]:
        textbook = 20 * math.log10(d / 1e3) + 20 * math.log10(f / 1e6) + 32.4478
        assert float(free_space_path_loss_db(d, f)) == pytest.approx(textbook, abs=1e-3)
    # Rounded hand numbers: 101.39 dB at 100 m and 28 GHz, 38.47 dB at 1 m and 2 GHz.
    assert float(free_space_path_loss_db(100.0, 28e9)) == pytest.approx(101.39, abs=0.005)
    assert float(free_space_path_loss_db(1.0, 2e9)) == pytest.approx(38.47, abs=0.005)


def test_fspl_is_20_db_per_decade_and_vectorised():
    d = np.array([[1.0, 10.0], [100.0, 1000.0]])
    out = free_space_path_loss_db(d, 28e9)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(np.diff(out.ravel()), 20.0, atol=1e-10)


# ---------------------------------------------------------------------------
# Al-Hourani S-curve LoS probability (elevation in degrees)
# ---------------------------------------------------------------------------


def test_environment_presets_match_al_hourani_2014_table():
    # Published table values, Al-Hourani et al., IEEE WCL 2014.
    assert set(ENVIRONMENT_PRESETS) == set(AL_HOURANI_2014)
    for name, (a, b, el, en) in AL_HOURANI_2014.items():
        preset = ENVIRONMENT_PRESETS[name]
        assert (preset["los_a"], preset["los_b"]) == (a, b)
        assert (preset["eta_los_db"], preset["eta_nlos_db"]) == (el, en)


@pytest.mark.parametrize("env", list(AL_HOURANI_2014))
@pytest.mark.parametrize("theta", [0.0, 5.0, 20.0, 45.0, 60.0, 90.0])
def test_los_probability_matches_s_curve(env, theta):
    a, b, _, _ = AL_HOURANI_2014[env]
    expected = 1.0 / (1.0 + a * math.exp(-b * (theta - a)))
    assert float(los_probability(theta, a, b)) == pytest.approx(expected, rel=1e-12)


def test_los_probability_uses_degrees_not_radians():
    # Notes point 1: urban at 45 deg is 1 / (1 + 9.61 exp(-0.16 * 35.39)) = 0.9677 by hand.
    assert float(los_probability(45.0, 9.61, 0.16)) == pytest.approx(0.96768, abs=5e-5)
    # At theta = a the curve is 1 / (1 + a): 1 / 10.61 = 0.09425.
    assert float(los_probability(9.61, 9.61, 0.16)) == pytest.approx(1 / 10.61, rel=1e-12)
    # Zenith is practically always LoS when read in degrees, except among highrises:
    # 1 / (1 + 27.23 exp(-0.08 * 62.77)) = 0.8478.
    for env in ("suburban", "urban", "dense_urban"):
        a, b, _, _ = AL_HOURANI_2014[env]
        assert float(los_probability(90.0, a, b)) > 0.99
    assert float(los_probability(90.0, 27.23, 0.08)) == pytest.approx(0.84778, abs=5e-6)
    # Read in radians, 90 deg = pi/2 would give about 0.028 (the inconsistency of notes point 1).
    assert float(los_probability(math.pi / 2, 9.61, 0.16)) == pytest.approx(0.028, abs=1e-3)


def test_los_probability_increases_with_elevation():
    theta = np.linspace(0.0, 90.0, 181)
    for a, b, _, _ in AL_HOURANI_2014.values():
        p = los_probability(theta, a, b)
        assert np.all(np.diff(p) >= 0)  # non-decreasing (saturates at 1.0 in floating point)
        assert np.all(np.diff(p[theta <= 30.0]) > 0)
        assert np.all((p > 0) & (p <= 1))


def test_elevation_deg_geometry():
    assert float(elevation_deg(0.0, 10.0)) == pytest.approx(90.0)
    assert float(elevation_deg(10.0, 10.0)) == pytest.approx(45.0)
    assert float(elevation_deg(math.sqrt(3.0), 1.0)) == pytest.approx(30.0)


@pytest.mark.parametrize(
    ("p", "los", "nlos"), [(0.0, 1.0, 20.0), (1.0, 1.0, 20.0), (0.3, 77.7, 100.1)]
)
def test_los_mixture_is_the_probability_weighted_loss(p, los, nlos):
    # Eq. (2): p L_LoS + (1 - p) L_NLoS by hand.
    assert float(los_mixture_db(p, los, nlos)) == pytest.approx(p * los + (1 - p) * nlos, abs=1e-12)


def test_los_mixture_shadowing_std_hand_values():
    # p chi_L + (1 - p) chi_N, independent: variance p^2 s_L^2 + (1 - p)^2 s_N^2.
    # p = 0.5, (6, 8): sqrt(9 + 16) = 5; p = 1 keeps the LoS sigma; p = 0.2, (10, 5): sqrt(4 + 16).
    assert float(los_mixture_shadowing_std_db(0.5, 6.0, 8.0)) == pytest.approx(5.0, abs=1e-12)
    assert float(los_mixture_shadowing_std_db(1.0, 6.0, 8.0)) == pytest.approx(6.0, abs=1e-12)
    assert float(los_mixture_shadowing_std_db(0.2, 10.0, 5.0)) == pytest.approx(
        math.sqrt(20.0), abs=1e-12
    )
    # a Monte-Carlo check of the variance of the mixture
    rng = np.random.default_rng(0)
    chi = 0.3 * 4.0 * rng.standard_normal(400_000) + 0.7 * 9.0 * rng.standard_normal(400_000)
    assert float(los_mixture_shadowing_std_db(0.3, 4.0, 9.0)) == pytest.approx(chi.std(), rel=5e-3)


def test_air_to_ground_mean_loss_hand_value():
    # Notes point 3: FSPL + p eta_LoS + (1 - p) eta_NLoS; urban, 28 GHz.
    h, v = 30.0, 40.0
    d = math.hypot(h, v)
    theta = math.degrees(math.atan2(v, h))
    p = 1.0 / (1.0 + 9.61 * math.exp(-0.16 * (theta - 9.61)))
    expected = 20 * math.log10(4 * math.pi * 28e9 * d / C) + p * 1.0 + (1 - p) * 20.0
    got = air_to_ground_mean_path_loss_db(d, theta, 28e9, 9.61, 0.16, 1.0, 20.0)
    assert float(got) == pytest.approx(expected, abs=1e-10)


# ---------------------------------------------------------------------------
# optimal elevation and coverage (Al-Hourani 2014)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("env", list(AL_HOURANI_2014_OPTIMAL_ELEVATION_DEG))
def test_optimal_elevation_matches_published_value(env):
    # Published to two decimals in Al-Hourani et al. 2014: allow the rounding (0.005).
    published = AL_HOURANI_2014_OPTIMAL_ELEVATION_DEG[env]
    assert optimal_elevation_deg(env) == pytest.approx(published, abs=0.005)


def _coverage_radius(theta_deg: float, budget_db: float, env: str, f: float) -> float:
    """Ground radius reached at elevation theta when the mean loss equals the budget."""
    a, b, el, en = AL_HOURANI_2014[env]
    p = 1.0 / (1.0 + a * math.exp(-b * (theta_deg - a)))
    excess = p * el + (1 - p) * en
    fspl_1m = 20 * math.log10(4 * math.pi * f / C)
    d = 10 ** ((budget_db - fspl_1m - excess) / 20)
    return d * math.cos(math.radians(theta_deg))


@pytest.mark.parametrize("env", list(AL_HOURANI_2014))
@pytest.mark.parametrize(("budget_db", "f"), [(100.0, 2e9), (110.0, 700e6), (120.0, 28e9)])
def test_coverage_radius_is_maximal_at_optimal_angle(env, budget_db, f):
    # Property of the letter: with a fixed loss budget, R(theta) peaks at theta_opt.
    theta_opt = optimal_elevation_deg(env)
    r_opt = _coverage_radius(theta_opt, budget_db, env, f)
    for delta in (1e-2, 0.1, 1.0, 5.0):
        for t in (theta_opt - delta, theta_opt + delta):
            assert _coverage_radius(t, budget_db, env, f) < r_opt
    grid = np.arange(0.5, 89.5, 0.001)
    radii = [_coverage_radius(t, budget_db, env, f) for t in grid]
    assert grid[int(np.argmax(radii))] == pytest.approx(theta_opt, abs=0.002)


@pytest.mark.parametrize("env", list(AL_HOURANI_2014))
def test_optimal_altitude_spends_exactly_the_budget(env):
    budget, f = 105.0, 2e9
    altitude, radius = optimal_altitude_m(budget, env, f)
    theta = optimal_elevation_deg(env)
    # Geometry: h = R tan(theta_opt), and R is the hand-computed coverage radius.
    assert altitude == pytest.approx(radius * math.tan(math.radians(theta)), rel=1e-10)
    assert radius == pytest.approx(_coverage_radius(theta, budget, env, f), rel=1e-10)
    # At the disc edge the mean air-to-ground loss equals the budget.
    a, b, el, en = AL_HOURANI_2014[env]
    p = 1.0 / (1.0 + a * math.exp(-b * (theta - a)))
    d = math.hypot(altitude, radius)
    loss = 20 * math.log10(4 * math.pi * f * d / C) + p * el + (1 - p) * en
    assert loss == pytest.approx(budget, abs=1e-9)


def test_optimal_elevation_rejects_unknown_environment():
    with pytest.raises(ValueError, match="environment"):
        optimal_elevation_deg("rural")
    with pytest.raises(ValueError, match="environment"):
        optimal_altitude_m(100.0, "rural", 2e9)


# ---------------------------------------------------------------------------
# ABG ground-to-ground model (Sun et al. 2016) with the Table I rows
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("row", "alpha", "beta", "gamma"),
    [("los", 2.0, 31.4, 2.1), ("nlos", 3.5, 24.4, 1.9)],
)
@pytest.mark.parametrize("d", [1.0, 10.0, 100.0, 141.4, 500.0])
def test_abg_matches_formula_with_table_rows(row, alpha, beta, gamma, d):
    # 10 alpha log10(d / 1 m) + beta + 10 gamma log10(f / 1 GHz), Table I MBS rows, f = 2 GHz.
    expected = 10 * alpha * math.log10(d) + beta + 10 * gamma * math.log10(2.0)
    assert float(abg_path_loss_db(d, 2e9, alpha, beta, gamma)) == pytest.approx(expected, abs=1e-10)


def test_abg_hand_numbers():
    # LoS, 100 m, 2 GHz: 40 + 31.4 + 21 * 0.30103 = 77.7216 dB.
    assert float(abg_path_loss_db(100.0, 2e9, 2.0, 31.4, 2.1)) == pytest.approx(77.7216, abs=1e-4)
    # NLoS, 100 m, 2 GHz: 70 + 24.4 + 19 * 0.30103 = 100.1196 dB.
    assert float(abg_path_loss_db(100.0, 2e9, 3.5, 24.4, 1.9)) == pytest.approx(100.1196, abs=1e-4)
    # beta is the loss at 1 m and 1 GHz by definition.
    assert float(abg_path_loss_db(1.0, 1e9, 3.5, 24.4, 1.9)) == pytest.approx(24.4, abs=1e-12)


# ---------------------------------------------------------------------------
# 3GPP TR 38.901 UMi street-canyon LoS probability
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("d", [0.0, 0.5, 10.0, 18.0, 18.001, 36.0, 100.0, 300.0, 1e4])
def test_umi_los_probability_matches_38901(d):
    # TR 38.901 Table 7.4.2-1: 1 for d_2D <= 18 m, else 18/d + exp(-d/36) (1 - 18/d).
    expected = 1.0 if d <= 18.0 else 18.0 / d + math.exp(-d / 36.0) * (1 - 18.0 / d)
    assert float(umi_street_canyon_los_probability(d)) == pytest.approx(expected, rel=1e-12)


def test_umi_constants_are_the_38901_distances():
    # TR 38.901 Table 7.4.2-1, UMi street canyon: d1 = 18 m, d2 = 36 m.
    assert (UMI_LOS_BREAKPOINT_M, UMI_LOS_DECAY_M) == (18.0, 36.0)


def test_umi_los_probability_hand_numbers():
    # 36 m: 0.5 + e^-1 * 0.5 = 0.683940; 100 m: 0.18 + e^-2.77778 * 0.82 = 0.230985.
    assert float(umi_street_canyon_los_probability(36.0)) == pytest.approx(0.683940, abs=1e-6)
    assert float(umi_street_canyon_los_probability(100.0)) == pytest.approx(0.230985, abs=1e-6)
    p = umi_street_canyon_los_probability(np.linspace(0, 500, 1001))
    assert np.all(np.diff(p) <= 1e-15) and np.all((p > 0) & (p <= 1))


# ---------------------------------------------------------------------------
# elevation-dependent shadowing (Al-Hourani, Kandeepan, Jamalipour, Globecom 2014)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(("alpha", "beta"), [(10.37, 0.05), (35.85, 0.04)])
@pytest.mark.parametrize("theta", [0.0, 30.0, 45.0, 90.0])
def test_elevation_shadowing_std(alpha, beta, theta):
    # sigma(theta) = alpha exp(-beta theta), theta in degrees; Table I MAP pairs.
    expected = alpha * math.exp(-beta * theta)
    assert float(elevation_shadowing_std_db(theta, alpha, beta)) == pytest.approx(expected)


def test_elevation_shadowing_hand_numbers():
    # LoS at 30 deg: 10.37 * exp(-1.5) = 2.3139 dB; NLoS at 90 deg: 35.85 * exp(-3.6) = 0.9796 dB.
    assert float(elevation_shadowing_std_db(30.0, 10.37, 0.05)) == pytest.approx(2.3139, abs=1e-4)
    assert float(elevation_shadowing_std_db(90.0, 35.85, 0.04)) == pytest.approx(0.9796, abs=1e-4)


# ---------------------------------------------------------------------------
# ideal-cone directive antenna and coverage geometry (notes point 7)
# ---------------------------------------------------------------------------


def test_ideal_cone_gain_at_90_degrees():
    # 2 / (1 - cos 45 deg) = 6.8284 -> 8.34 dBi (notes point 7).
    hand = 10 * math.log10(2.0 / (1.0 - math.cos(math.radians(45.0))))
    assert hand == pytest.approx(8.34, abs=0.005)
    assert MAPRadioConfig().mainlobe_gain() == pytest.approx(hand, abs=1e-12)


@pytest.mark.parametrize("aperture", [30.0, 60.0, 120.0, 179.0])
def test_ideal_cone_gain_other_apertures(aperture):
    hand = 10 * math.log10(2.0 / (1.0 - math.cos(math.radians(aperture / 2))))
    assert MAPRadioConfig(aperture_deg=aperture).mainlobe_gain() == pytest.approx(hand, abs=1e-12)
    # explicit main-lobe gain overrides the cone
    assert MAPRadioConfig(aperture_deg=aperture, mainlobe_gain_dbi=5.0).mainlobe_gain() == 5.0


def test_ideal_cone_gain_tends_to_hemisphere():
    # A 180 deg cone is a hemisphere: gain 2, i.e. 3.01 dBi.
    assert MAPRadioConfig(aperture_deg=179.9999).mainlobe_gain() == pytest.approx(3.0103, abs=1e-4)


def test_map_antenna_gain_inside_and_outside_aperture():
    # Inside iff off-nadir angle 90 - elevation <= aperture / 2.
    elev = np.array([90.0, 60.0, 45.0, 44.999, 10.0, 0.0])
    gain = map_antenna_gain_dbi(elev, 90.0, 8.34, -10.0)
    np.testing.assert_array_equal(gain, [8.34, 8.34, 8.34, -10.0, -10.0, -10.0])
    gain60 = map_antenna_gain_dbi(np.array([60.0, 59.9]), 60.0, 11.0, -20.0)
    np.testing.assert_array_equal(gain60, [11.0, -20.0])


def test_aperture_edge_is_inside_within_the_named_tolerance():
    # 90 - elevation <= aperture / 2: the edge of a 90 deg cone is elevation 45 deg.
    assert aperture_min_elevation_deg(90.0) == 45.0
    assert aperture_min_elevation_deg(60.0) == 60.0
    tol = APERTURE_EDGE_TOLERANCE_DEG
    assert 0.0 < tol <= 1e-6
    elev = np.array([45.0, 45.0 - 0.5 * tol, 45.0 - 2.0 * tol, 90.0, 0.0])
    assert in_aperture(elev, 90.0).tolist() == [True, True, False, True, False]
    # the gain follows the same test
    gain = map_antenna_gain_dbi(elev, 90.0, 8.34, -10.0)
    np.testing.assert_array_equal(gain, np.where(in_aperture(elev, 90.0), 8.34, -10.0))


@pytest.mark.parametrize(
    ("r", "aperture", "h_ue", "expected"),
    [
        (25.0, 90.0, 1.5, 26.5),  # 25 / tan 45 + 1.5
        (25.0, 60.0, 1.5, 25.0 / math.tan(math.radians(30.0)) + 1.5),  # 44.80
        (0.0, 90.0, 1.5, 1.5),
        (10.0, 120.0, 0.0, 10.0 / math.tan(math.radians(60.0))),
    ],
)
def test_covering_altitude_hand_values(r, aperture, h_ue, expected):
    assert float(covering_altitude_m(r, aperture, h_ue)) == pytest.approx(expected, rel=1e-12)


def test_covering_altitude_inverts_coverage_radius():
    r = np.array([0.0, 5.0, 25.0, 80.0])
    for aperture in (30.0, 90.0, 150.0):
        alt = covering_altitude_m(r, aperture, 1.5)
        np.testing.assert_allclose(coverage_radius_m(alt - 1.5, aperture), r, atol=1e-12)
        # the edge of the disc sits exactly on the aperture's border
        np.testing.assert_allclose(
            90.0 - np.degrees(np.arctan2(alt[1:] - 1.5, r[1:])), aperture / 2, atol=1e-9
        )
