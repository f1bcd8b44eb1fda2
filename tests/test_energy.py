"""The rotary-wing propulsion model (Zeng, Xu, Zhang, IEEE TWC 2019, Eq. (12), Table I)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mapopt.energy import (
    VERTICAL_MODELS,
    RotaryWingConfig,
    energy_per_map_kj,
    level_flight_power_w,
    slot_energy_j,
    vertical_power_w,
)

CFG = RotaryWingConfig()
FIELDS = [f.name for f in dataclasses.fields(RotaryWingConfig) if f.name != "vertical_model"]


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def test_derived_constants_match_a_hand_computation():
    delta, rho, s, area, omega, radius, k, weight = 0.012, 1.225, 0.05, 0.503, 300.0, 0.4, 0.1, 20
    p0 = delta / 8 * rho * s * area * omega**3 * radius**3
    pi = (1 + k) * weight**1.5 / math.sqrt(2 * rho * area)
    assert rel(CFG.blade_profile_power_w, p0) < 1e-9
    assert rel(CFG.induced_power_w, pi) < 1e-9
    assert rel(CFG.tip_speed_mps, omega * radius) < 1e-9
    assert rel(CFG.mean_induced_velocity_mps, math.sqrt(weight / (2 * rho * area))) < 1e-9
    assert rel(CFG.hover_power_w, p0 + pi) < 1e-9


def test_published_numbers():
    assert CFG.blade_profile_power_w == pytest.approx(79.86, abs=0.01)
    assert CFG.induced_power_w == pytest.approx(88.63, abs=0.01)
    assert CFG.tip_speed_mps == pytest.approx(120.0)
    assert CFG.mean_induced_velocity_mps == pytest.approx(4.03, abs=0.005)


def test_hover_power():
    assert level_flight_power_w(0.0, CFG) == pytest.approx(168.48, abs=0.01)
    assert isinstance(level_flight_power_w(0.0), float)


def test_power_matches_eq_12_by_hand():
    v = 13.0
    p0, pi, utip, v0 = 79.85628, 88.62793774108202, 120.0, CFG.mean_induced_velocity_mps
    by_hand = (
        p0 * (1 + 3 * v**2 / utip**2)
        + pi * math.sqrt(math.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
        + 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * v**3
    )
    assert rel(level_flight_power_w(v, CFG), by_hand) < 1e-9


def test_power_curve_falls_then_rises():
    v = np.linspace(0.0, 40.0, 4001)
    p = level_flight_power_w(v, CFG)
    i = int(np.argmin(p))
    assert np.all(np.diff(p[: i + 1]) < 0) and np.all(np.diff(p[i:]) > 0)
    # the minimum-power (maximum-endurance) speed: about 10.2 m/s for Table I
    assert 9.0 <= v[i] <= 11.5
    # the minimum-energy-per-metre (maximum-range) speed, argmin P(V)/V: about 18.3 m/s
    per_metre = p[1:] / v[1:]
    j = int(np.argmin(per_metre))
    assert 15.0 <= v[1:][j] <= 22.0
    assert np.all(np.diff(per_metre[: j + 1]) < 0) and np.all(np.diff(per_metre[j:]) > 0)


def test_power_is_elementwise_and_refuses_negative_or_nonfinite_speeds():
    grid = np.array([[0.0, 5.0], [10.0, 20.0]])
    out = level_flight_power_w(grid, CFG)
    assert out.shape == (2, 2)
    assert out[1, 0] == level_flight_power_w(10.0, CFG)
    with pytest.raises(ValueError, match="speed_mps"):
        level_flight_power_w(-1.0)
    with pytest.raises(ValueError, match="speed_mps"):
        level_flight_power_w([1.0, math.nan])


def _slot(dz: float, dx: float = 0.0, config: RotaryWingConfig = CFG) -> float:
    path = np.array([[[0.0, 0.0, 100.0]], [[dx, 0.0, 100.0 + dz]]])
    return float(slot_energy_j(path, 2.0, config)[0, 0])


def test_climb_adds_weight_times_vertical_speed():
    # 6 m up in a 2 s slot: v_z = 3 m/s, W v_z = 60 W for 2 s
    assert _slot(6.0) - _slot(0.0) == pytest.approx(20.0 * 3.0 * 2.0)
    assert _slot(6.0, dx=16.0) - _slot(0.0, dx=16.0) == pytest.approx(120.0)
    assert vertical_power_w(3.0, CFG) == pytest.approx(60.0)


def test_descent_adds_nothing_by_default():
    assert _slot(-6.0) == pytest.approx(_slot(0.0))
    assert vertical_power_w(-3.0, CFG) == 0.0


def test_other_vertical_models():
    signed = RotaryWingConfig(vertical_model="signed")
    assert _slot(-6.0, config=signed) == pytest.approx(_slot(0.0) - 120.0)
    assert _slot(6.0, config=signed) == pytest.approx(_slot(0.0) + 120.0)
    # a fall so fast that W v_z exceeds P(V): floored at zero, never negative
    assert _slot(-1000.0, config=signed) == 0.0
    flat = RotaryWingConfig(vertical_model="none")
    assert _slot(6.0, config=flat) == pytest.approx(_slot(0.0))
    assert set(VERTICAL_MODELS) == {"climb_only", "signed", "none"}


def test_hovering_trajectory_costs_hover_power_times_duration():
    t, m, slot = 7, 3, 1.5
    path = np.broadcast_to(np.array([[10.0, 20.0, 120.0], [0, 0, 50], [5, 5, 80]]), (t + 1, m, 3))
    energy = slot_energy_j(path, slot, CFG)
    assert energy.shape == (t, m)
    np.testing.assert_allclose(energy, CFG.hover_power_w * slot, rtol=1e-12)
    np.testing.assert_allclose(
        energy_per_map_kj(path, slot, CFG), CFG.hover_power_w * t * slot / 1000, rtol=1e-12
    )


def test_horizontal_speed_is_distance_over_slot():
    # 3-4-5 triangle over a 0.5 s slot: 10 m/s
    path = np.array([[[0.0, 0.0, 100.0]], [[3.0, 4.0, 100.0]]])
    assert slot_energy_j(path, 0.5)[0, 0] == pytest.approx(level_flight_power_w(10.0) * 0.5)


def test_shapes_with_and_without_a_batch_axis():
    rng = np.random.default_rng(0)
    single = rng.uniform(0, 100, size=(6, 4, 3))
    batch = np.stack([single, single + 1.0, single[::-1]])
    assert slot_energy_j(single, 1.0).shape == (5, 4)
    assert energy_per_map_kj(single, 1.0).shape == (4,)
    out = slot_energy_j(batch, 1.0)
    assert out.shape == (3, 5, 4)
    np.testing.assert_allclose(out[0], slot_energy_j(single, 1.0))
    np.testing.assert_allclose(out[1], out[0])  # a translation changes nothing
    assert energy_per_map_kj(batch, 1.0).shape == (3, 4)
    # reversed in time: the same horizontal speeds (climbs become descents, so drop them)
    flat = RotaryWingConfig(vertical_model="none")
    np.testing.assert_allclose(
        energy_per_map_kj(batch, 1.0, flat)[2], energy_per_map_kj(single, 1.0, flat)
    )


@pytest.mark.parametrize("name", FIELDS)
@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, "1", True])
def test_bad_config_values_are_refused_naming_the_field(name, bad):
    with pytest.raises(ValueError, match=rf"^{name}="):
        RotaryWingConfig(**{name: bad})


def test_unknown_vertical_model_refused():
    with pytest.raises(ValueError, match="^vertical_model="):
        RotaryWingConfig(vertical_model="glide")


def test_config_normalises_numpy_scalars():
    cfg = RotaryWingConfig(weight_n=np.float32(20.0))
    assert type(cfg.weight_n) is float and cfg == CFG


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_positions_refused(bad):
    path = np.zeros((3, 2, 3))
    path[1, 1, 2] = bad
    with pytest.raises(ValueError, match="positions_m"):
        slot_energy_j(path, 1.0)
    with pytest.raises(ValueError, match="positions_m"):
        energy_per_map_kj(path, 1.0)


@pytest.mark.parametrize(
    "path", [np.zeros((3, 2)), np.zeros((3, 2, 2)), np.zeros((1, 2, 3)), np.zeros((2, 2, 2, 2, 3))]
)
def test_bad_position_shapes_refused(path):
    with pytest.raises(ValueError, match="positions_m"):
        slot_energy_j(path, 1.0)


def test_far_positions_and_bad_arguments_refused():
    with pytest.raises(ValueError, match="positions_m"):
        slot_energy_j(np.full((2, 1, 3), 1e7), 1.0)
    with pytest.raises(ValueError, match="^slot_duration_s="):
        slot_energy_j(np.zeros((2, 1, 3)), 0.0)
    with pytest.raises(ValueError, match="^config="):
        slot_energy_j(np.zeros((2, 1, 3)), 1.0, config={"weight_n": 20})
