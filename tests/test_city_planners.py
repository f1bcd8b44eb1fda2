"""Planners that read the city's map, beside their blind twins (issue 26).

The map-aware target rule (mapopt.targets.map_aware_targets), the centralized benchmark's
``map_aware`` option (targets that see their clusters, paths around the buildings) and the
snapshot solver on a city (placements outside the buildings, the rule as an option).
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.centralized import CentralizedPlanner, CentralizedSettings
from baselines.snapshot import kmeans_placement, repair_placement, solve_snapshot
from mapopt import ScenarioConfig
from mapopt.channel import elevation_deg, in_aperture
from mapopt.city import inside_buildings, los_mask, read_footprints, scenario_city
from mapopt.planning import rollout
from mapopt.targets import centroid_targets, map_aware_targets

AREA_M = 200.0


def _tower_city():
    """One 150 m tower of 20 m x 20 m at the area's centre (above the zone's 120 m)."""
    ring = [[90.0, 90.0], [110.0, 90.0], [110.0, 110.0], [90.0, 110.0]]
    feature = {
        "type": "Feature",
        "geometry": {"type": "Polygon", "coordinates": [ring]},
        "properties": {"height_m": 150.0},
    }
    return read_footprints({"type": "FeatureCollection", "features": [feature]}, AREA_M)


def _seen(city, target, ues, cfg):
    """How many UEs ``target`` (3,) sees in LoS and inside its aperture."""
    los = los_mask(city, target[None, :], ues)
    horiz = np.hypot(*(ues[:, :2] - target[:2]).T)
    inside = in_aperture(elevation_deg(horiz, target[2] - ues[:, 2]), cfg.map_radio.aperture_deg)
    return int((los & inside).sum())


# a cluster around the tower, one UE on each side: its centroid lies inside the tower
_AROUND = np.array(
    [[80.0, 100.0, 1.5], [120.0, 100.0, 1.5], [100.0, 80.0, 1.5], [100.0, 120.0, 1.5]]
)


def test_rule_sees_at_least_the_centroid_and_here_more():
    city = _tower_city()
    cfg = ScenarioConfig()
    ues = _AROUND
    labels = np.zeros(4, dtype=np.int64)
    anchor = centroid_targets(
        ues[None, :, :2].mean(axis=1, keepdims=True), labels[None], ues[None, :, :2], cfg
    )[0]
    np.testing.assert_allclose(anchor[0, :2], [100.0, 100.0])
    assert inside_buildings(city, anchor)[0]  # the blind target: inside, sees nobody
    assert _seen(city, anchor[0], ues, cfg) == 0
    target = map_aware_targets(city, ues, labels, anchor, cfg)
    assert target.shape == (1, 3)
    assert _seen(city, target[0], ues, cfg) >= _seen(city, anchor[0], ues, cfg)
    # three of four: the tower hides the far side's UE from any point below its roof; the
    # nearest such point sees the UE below it and the two beside the tower past its corners
    # (a segment that grazes a corner is clear)
    assert _seen(city, target[0], ues, cfg) == 3
    assert not inside_buildings(city, target)[0]
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    assert np.all((target >= lo) & (target <= hi))
    # deterministic, and demand weights move the choice to the side that matters
    again = map_aware_targets(city, ues, labels, anchor, cfg)
    np.testing.assert_array_equal(target, again)
    for side in range(4):
        weights = np.eye(4)[side]
        chosen = map_aware_targets(city, ues, labels, anchor, cfg, weights=weights)
        assert _seen(city, chosen[0], ues[side : side + 1], cfg) == 1
    # a cluster with no member keeps its anchor
    idle = map_aware_targets(city, ues, np.full(4, -1), anchor, cfg)
    np.testing.assert_array_equal(idle, anchor)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(labels=np.array([0, 1])), "labels[1]"),
        (dict(labels=np.array([0.0, 0.0])), "labels"),
        (dict(weights=[1.0, -1.0]), "weights"),
        (dict(anchors_m=np.zeros((1, 2))), "anchors_m"),
        (dict(ue_positions_m=np.zeros((2, 2))), "ue_positions_m"),
        (dict(altitudes_m=[5.0]), "altitudes_m"),
        (dict(offsets_m=np.zeros((0, 2))), "offsets_m"),
        (dict(city="city"), "city"),
    ],
)
def test_rule_names_bad_input(kwargs, name):
    args = dict(
        city=_tower_city(),
        ue_positions_m=_AROUND[:2],
        labels=np.array([0, 0]),
        anchors_m=np.array([[100.0, 100.0, 20.0]]),
        config=ScenarioConfig(),
    )
    args.update(kwargs)
    with pytest.raises((ValueError, TypeError), match=name.replace("[", r"\[")):
        map_aware_targets(**args)


def test_settings_and_solver_name_a_bad_map_aware():
    with pytest.raises(ValueError, match="map_aware"):
        CentralizedSettings(map_aware="yes")
    with pytest.raises(ValueError, match="map_aware"):
        solve_snapshot(np.array([[50.0, 50.0]]), [1e6], method="kmeans", map_aware=1)


def test_centralized_map_aware_flies_around_the_buildings_and_blind_is_the_default():
    cfg = ScenarioConfig.preset("city").replace(**{"city.environment": "dense_urban"})
    steps = 20
    default = rollout(CentralizedPlanner(), cfg, seed=0, steps=steps)
    blind = rollout(CentralizedPlanner(map_aware=False), cfg, seed=0, steps=steps)
    aware_planner = CentralizedPlanner(map_aware=True)
    aware = rollout(aware_planner, cfg, seed=0, steps=steps)
    # the blind twin is the paper's planner, move for move
    np.testing.assert_array_equal(blind.map_positions_m, default.map_positions_m)
    np.testing.assert_array_equal(blind.sum_rate_bps, default.sum_rate_bps)
    # on this seed the blind planner flies into walls; the map-aware one never does
    assert default.violations.sum() > 0
    assert aware.violations.sum() == 0
    assert aware_planner.name == "centralized:tau=1,map_aware=true"
    city = scenario_city(cfg)
    assert not inside_buildings(city, aware.map_positions_m).any()
    # every position change was one lattice edge (the env made no move of its own)
    steps_m = np.abs(np.diff(aware.map_positions_m, axis=0)).sum(axis=-1)
    assert np.all(np.isclose(steps_m, 0.0) | np.isclose(steps_m, cfg.step_m))


def test_map_aware_without_a_city_is_the_paper_planner():
    cfg = ScenarioConfig()
    blind = rollout(CentralizedPlanner(), cfg, seed=0, steps=8)
    aware = rollout(CentralizedPlanner(map_aware=True), cfg, seed=0, steps=8)
    np.testing.assert_array_equal(aware.map_positions_m, blind.map_positions_m)


def _street_ues(cfg, n, seed):
    """``n`` UEs at ground height in the streets of the config's city."""
    city = scenario_city(cfg)
    rng = np.random.default_rng(seed)
    pts = rng.uniform(20.0, AREA_M - 20.0, (4 * n, 2))
    pts = pts[~inside_buildings(city, pts)][:n]
    return np.concatenate([pts, np.full((n, 1), cfg.link.ue_height_m)], axis=1)


def test_snapshot_on_a_city_places_outside_and_the_rule_is_an_option():
    cfg = ScenarioConfig.preset("city").replace(**{"city.environment": "dense_urban"})
    city = scenario_city(cfg)
    ues = _street_ues(cfg, 12, seed=3)
    demand = np.full(ues.shape[0], 2e8)
    for aware in (False, True):
        pos = kmeans_placement(ues, 2, cfg, seed=0, map_aware=aware)
        assert not inside_buildings(city, pos).any()
    blind_pos, blind = solve_snapshot(ues, demand, cfg, n_maps=2, method="kmeans")
    aware_pos, aware = solve_snapshot(ues, demand, cfg, n_maps=2, method="kmeans", map_aware=True)
    los_blind = los_mask(city, blind_pos[:, None], ues[None]).sum()
    los_aware = los_mask(city, aware_pos[:, None], ues[None]).sum()
    assert not np.array_equal(blind_pos, aware_pos)
    assert los_aware > los_blind
    # the grid search holds the map-aware targets among its points: never below them
    grid_kw = dict(n_maps=2, method="grid", grid_spacing_m=50.0, grid_altitudes_m=[20.0, 60.0])
    grid_pos, grid = solve_snapshot(ues, demand, cfg, map_aware=True, **grid_kw)
    assert grid.sum_rate_bps >= aware.sum_rate_bps
    assert not inside_buildings(city, grid_pos).any()


def test_repair_moves_only_the_points_inside():
    cfg = ScenarioConfig.preset("city")
    city = scenario_city(cfg)
    corner = city.footprints_m[0].min(axis=0)
    points = np.array([[corner[0] + 1.0, corner[1] + 1.0, 10.0], [1.0, 1.0, 50.0]])
    assert inside_buildings(city, points).tolist() == [True, False]
    fixed = repair_placement(points, cfg)
    assert not inside_buildings(city, fixed).any()
    np.testing.assert_array_equal(fixed[1], points[1])
    assert np.linalg.norm(fixed[0] - points[0]) <= 2 * cfg.step_m + np.hypot(
        *(city.footprints_m[0].max(axis=0) - corner)
    )
    # without a city nothing moves
    np.testing.assert_array_equal(repair_placement(points, ScenarioConfig()), points)
