"""The receding horizon on the map (issue 26): ``RecedingHorizonSettings.map_aware``.

Off, the planner is today's bit for bit on a city; on, the NLP's LoS probability follows
the buildings (the UEs' smoothed skylines, ``SurrogateModel.skyline_deg``)
and the NLP is still built once and re-solved. The smoothed LoS is checked against the
exact segment test :func:`mapopt.city.los_mask`, and the option is refused without a city.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.receding_horizon import RecedingHorizonPlanner
from baselines.surrogate import SurrogateModel, _city_skyline_deg
from mapopt import ScenarioConfig, channel
from mapopt.city import inside_buildings, los_mask, read_footprints
from mapopt.planning import rollout

CITY = ScenarioConfig.preset("city")
DENSE = CITY.replace(**{"city.environment": "dense_urban"})
SEED = 1
# small and deterministic: no deadline (moves must not depend on the machine's load)
FAST = {
    "horizon": 2,
    "n_random_starts": 0,
    "continuation_slots": 3,
    "deadline_s": math.inf,
}
STEPS = 4


def _street_ues(sur: SurrogateModel, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0.0, CITY.area_size_m, (20 * n, 2))
    xy = xy[~inside_buildings(sur.city, xy)][:n]
    return np.column_stack([xy, np.full(n, CITY.link.ue_height_m)])


@pytest.fixture(scope="module")
def default_run():
    planner = RecedingHorizonPlanner(**FAST)
    return planner, rollout(planner, DENSE, seed=SEED, steps=STEPS)


def test_map_aware_off_is_the_default_bit_for_bit(default_run):
    default, run = default_run
    off = RecedingHorizonPlanner(**FAST, map_aware=False)
    run_off = rollout(off, DENSE, seed=SEED, steps=STEPS)
    assert np.array_equal(run.map_positions_m, run_off.map_positions_m)
    assert np.array_equal(run.sum_rate_bps, run_off.sum_rate_bps)
    assert default._nlp.skyline == off._nlp.skyline == []  # no skyline parameter at all
    assert default._nlp.opti.np == off._nlp.opti.np


def test_map_aware_builds_once_resolves_and_flies_feasible_moves(default_run):
    planner = RecedingHorizonPlanner(**FAST, map_aware=True)
    run = rollout(planner, DENSE, seed=SEED, steps=STEPS)
    assert planner.stats["builds"] == 1
    assert len(planner.stats["status"]) == STEPS and planner.stats["failures"] == 0
    assert planner._nlp.skyline  # the skylines are parameters of the one NLP
    assert int(run.violations.sum()) == 0  # C4, C5 and no move into a building
    path = run.map_positions_m
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=-1) <= DENSE.step_m)
    assert np.all((path >= DENSE.zone_low_m) & (path <= DENSE.zone_high_m))
    # the map changes the plan: not the blind twin's moves
    assert not np.array_equal(path, default_run[1].map_positions_m)
    # a second episode (other UEs, so other skylines) re-solves the same NLP
    rollout(planner, DENSE, seed=2, steps=1)
    assert planner.stats["builds"] == 1
    # a move across a building is held by the map-aware planner itself, as the environment
    # would hold it (the blind one cannot tell)
    city = planner._model.city
    b = int(np.argmax(city.heights_m))
    lo, hi = city.footprints_m[b].min(axis=0), city.footprints_m[b].max(axis=0)
    y = 0.5 * (lo[1] + hi[1])
    old = np.array([[lo[0] - 1.0, y, 10.0], [100.0, 5.0, 50.0], [5.0, 100.0, 50.0]])
    across = old.copy()
    across[0, 0] = hi[0] + 1.0
    across[1:] += [[3.0, 0.0, 0.0], [0.0, 3.0, 0.0]]  # clear moves above the roofs
    assert los_mask(city, old, old).all() and not los_mask(city, old, across).all()
    held = planner._held(old, across - old)
    assert np.array_equal(held[0], np.zeros(3)) and np.array_equal(held[1:], (across - old)[1:])
    assert np.array_equal(default_run[0]._held(old, across - old), across - old)


def test_smoothed_los_agrees_with_the_exact_geometry_away_from_edges():
    sur = SurrogateModel(CITY, map_aware=True)
    ues = _street_ues(sur, 20, seed=4)
    axis = np.linspace(5.0, 195.0, 12)
    gx, gy, gz = np.meshgrid(axis, axis, np.linspace(10.0, 120.0, 6), indexing="ij")
    maps = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])  # grid points of the zone
    exact = los_mask(sur.city, maps[:, None, :], ues[None])  # (N, K)
    f = sur.map_los_function(1, ues.shape[0]).map(maps.shape[0])  # one column per grid point
    p = np.asarray(f(maps.T, ues.T, sur.skyline_inputs(ues).T)).T
    assert p.shape == exact.shape and np.all((p >= 0) & (p <= 1))
    # "away from edges": links more than 5 degrees from their raw skyline
    sky = sur.skyline_deg(ues)  # (K, A)
    dx, dy = maps[:, None, 0] - ues[None, :, 0], maps[:, None, 1] - ues[None, :, 1]
    elev = channel.elevation_deg(np.hypot(dx, dy), maps[:, None, 2] - ues[None, :, 2])
    az = np.round(np.mod(np.arctan2(dy, dx), 2 * np.pi) / (2 * np.pi) * sky.shape[1])
    edge = sky[np.arange(ues.shape[0])[None], az.astype(int) % sky.shape[1]]
    away = np.abs(elev - edge) > 5.0
    assert away.mean() > 0.5
    agree = (p > 0.5) == exact
    assert agree[away].mean() >= 0.9
    # and it reads the map where the S-curve cannot: far better than the S-curve's guess
    s_curve = channel.los_probability(elev, sur.a, sur.b) > 0.5
    assert agree.mean() >= (s_curve == exact).mean() + 0.15


def test_skyline_of_one_building_is_its_roof_angle():
    # one 30 m block east of the UE, 20 m away: the ray east clears it above atan(28.5 / 20)
    block = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"height_m": 30.0},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[120, 80], [140, 80], [140, 120], [120, 120], [120, 80]]],
                },
            }
        ],
    }
    city = read_footprints(block, 200.0)
    sky = _city_skyline_deg(city, [[100.0, 100.0, 1.5]])[0]
    expected = math.degrees(math.atan2(28.5, 20.0))
    assert abs(sky[0] - expected) < 0.2  # azimuth 0: east, into the near wall
    assert np.all(sky[18:54] < 0.2)  # the west half sees no building
    assert _city_skyline_deg(city, [[130.0, 100.0, 1.5]]).min() == 90.0  # inside it


def test_map_aware_keeps_the_mixture_law_and_replaces_only_p_los(monkeypatch):
    sur = SurrogateModel(CITY, map_aware=True)
    ues = _street_ues(sur, 6, seed=5)[None]
    maps = np.array([[[60.0, 60.0, 40.0], [150.0, 100.0, 70.0], [100.0, 160.0, 30.0]]])
    demand = np.full((1, 6), 3e9)
    base = sur.sum_rate(maps, ues, demand)[0]
    law = channel.los_probability
    monkeypatch.setattr(channel, "los_probability", lambda *a, **k: 0.5 * law(*a, **k))
    assert SurrogateModel(CITY, map_aware=True).sum_rate(maps, ues, demand)[0] == base
    assert SurrogateModel(CITY).sum_rate(maps, ues, demand)[0] != base  # the blind one reads it
    monkeypatch.undo()
    mix = channel.los_mixture_db
    monkeypatch.setattr(channel, "los_mixture_db", lambda *a, **k: mix(*a, **k) + 6.0)
    assert SurrogateModel(CITY, map_aware=True).sum_rate(maps, ues, demand)[0] < base


def test_map_aware_without_a_city_is_refused():
    with pytest.raises(ValueError, match="map_aware"):
        SurrogateModel(ScenarioConfig(), map_aware=True)
    with pytest.raises(ValueError, match="map_aware"):
        rollout(RecedingHorizonPlanner(**FAST, map_aware=True), ScenarioConfig(), seed=0, steps=1)
    with pytest.raises(ValueError, match="map_aware"):
        RecedingHorizonPlanner(map_aware="yes")


def test_policy_string_reaches_the_option():
    from evaluation.policies import parse_policy

    assert parse_policy("receding-horizon:map_aware=true").make().settings.map_aware is True
    assert parse_policy("receding-horizon").make().settings.map_aware is False
