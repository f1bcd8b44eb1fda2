"""Shadowing as a field over positions (``link.shadowing_correlation='field'``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.env import VectorEnv
from mapopt.network import SpatialShadowingField, draw_channel

FIELD = {"link.shadowing_correlation": "field"}


def _field(batch: int, seed: int = 0, **changes) -> SpatialShadowingField:
    field = SpatialShadowingField(ScenarioConfig().replace(**FIELD, **changes))
    field.reset(np.ones(batch, bool), np.random.default_rng(seed))
    return field


def test_the_ensemble_has_unit_normal_marginals_and_gudmundsons_correlation():
    batch = 3000
    field = _field(batch)
    d_map = ScenarioConfig().map_radio.shadowing_decorrelation_m
    d_mbs = ScenarioConfig().mbs.shadowing_decorrelation_m
    base = np.array([50.0, 50.0, 40.0])
    maps = np.stack([base, base + [5, 0, 0], base + [0, 0, 10], base + [20, 0, 0]])
    ues = np.array([[20.0, 30.0, 1.5], [20.0, 35.0, 1.5]])
    s = field.map_shadowing(np.tile(maps, (batch, 1, 1)), np.tile(ues, (batch, 1, 1)))
    ref = s[:, 0, 0]
    assert abs(ref.mean()) < 0.08 and abs(ref.std() - 1.0) < 0.06
    for got, moved_m in (
        (s[:, 0, 1], 5.0),  # the MAP end moved 5 m
        (s[:, 0, 2], 10.0),  # the MAP end moved 10 m up
        (s[:, 0, 3], 20.0),
        (s[:, 1, 0], 5.0),  # the UE end moved 5 m
        (s[:, 1, 1], 10.0),  # both ends moved 5 m: exp(-5/d) exp(-5/d)
    ):
        assert np.corrcoef(ref, got)[0, 1] == pytest.approx(math.exp(-moved_m / d_map), abs=0.06)
    mbs = field.mbs_shadowing(np.tile(ues, (batch, 1, 1)))
    assert abs(mbs.std() - 1.0) < 0.06
    corr = np.corrcoef(mbs[:, 0], mbs[:, 1])[0, 1]
    assert corr == pytest.approx(math.exp(-5.0 / d_mbs), abs=0.06)


def test_one_point_one_value_for_every_map_and_on_return():
    field = _field(2, seed=3)
    ues = np.array([[[30.0, 40.0, 1.5], [120.0, 80.0, 1.5]]] * 2)
    here, there = [60.0, 70.0, 45.0], [90.0, 20.0, 30.0]
    at = field.map_shadowing(np.array([[here, here, there]] * 2), ues)
    np.testing.assert_array_equal(at[:, :, 0], at[:, :, 1])  # two MAPs at one point
    assert not np.allclose(at[:, :, 0], at[:, :, 2])
    assert not np.allclose(at[0], at[1])  # each scenario has its own realisation
    field.map_shadowing(np.array([[there, there, here]] * 2), ues)  # fly elsewhere...
    back = field.map_shadowing(np.array([[here, here, there]] * 2), ues)  # ...and back
    np.testing.assert_array_equal(back, at)


@pytest.mark.parametrize("mode", ["field", "distance"])
def test_planners_flying_different_paths_meet_the_same_channel_only_in_the_field(mode):
    """Two planners on one seed: one hovers, one flies out and back; after the round trip
    the MAPs stand where the hovering ones do. The field gives them the same shadowing; the
    path-correlated ``distance`` mode does not (it is each link's memory of its path)."""
    cfg = ScenarioConfig().replace(**{"link.shadowing_correlation": mode})
    hover, roundtrip = VectorEnv(cfg, 1), VectorEnv(cfg, 1)
    hover.reset(seed=7)
    roundtrip.reset(seed=7)
    out = np.zeros((1, cfg.n_maps, 3))
    out[..., 0] = cfg.step_m * 0.5
    for move in (out, -out):
        *_, info_h = hover.step(np.zeros_like(out))
        *_, info_r = roundtrip.step(move)
    np.testing.assert_allclose(roundtrip.map_positions_m, hover.map_positions_m, atol=1e-9)
    same = np.allclose(info_h["draws"].shadow_map, info_r["draws"].shadow_map)
    assert same == (mode == "field")
    np.testing.assert_array_equal(info_h["draws"].fading_map, info_r["draws"].fading_map)


def test_the_field_stream_leaves_the_other_modes_episodes_alone():
    """The field's stream is spawned after the five others: an independent-mode episode
    draws exactly what the five streams of the same seed give."""
    cfg = ScenarioConfig()
    env = VectorEnv(cfg, 1)
    env.reset(seed=11)
    *_, info = env.step(np.zeros((1, cfg.n_maps, 3)))
    channel = np.random.default_rng(np.random.SeedSequence(11).spawn(5)[3])
    k = info["draws"].shadow_map.shape[1]
    expected = draw_channel(channel, 1, k, cfg.n_maps, cfg)
    np.testing.assert_array_equal(info["draws"].shadow_map, expected.shadow_map)


@pytest.mark.parametrize("mode", ["field", "independent"])
def test_a_snapshot_in_field_mode_is_seeded_and_position_consistent(mode):
    cfg = ScenarioConfig().replace(**{"link.shadowing_correlation": mode, "link.fading": False})
    maps = [[50.0, 50.0, 40.0], [50.0, 50.0, 40.0]]  # two MAPs at one point
    ues = [[40.0, 60.0], [70.0, 30.0]]
    first = evaluate_snapshot(maps, ues, [1e9, 1e9], cfg, rng=np.random.default_rng(5))
    again = evaluate_snapshot(maps, ues, [1e9, 1e9], cfg, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(first.snr_db, again.snr_db)
    same = np.allclose(first.snr_db[:, 0], first.snr_db[:, 1])
    assert same == (mode == "field")


def test_the_feature_count_is_validated():
    with pytest.raises(ValueError, match="shadowing_field_features"):
        ScenarioConfig().replace(**{"link.shadowing_field_features": 0})
