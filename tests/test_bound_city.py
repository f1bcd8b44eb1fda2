"""The certified bound on the city (``link.los_mode='geometry'``, issue 26 / issue 24).

Each MAP link may be in either state over a cell unless a building provably blocks every
segment to the cell (step 8 of docs/optimality.md); the placements the bound returns lie
outside the buildings and are scored by the exact model, which decides LoS by the city.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from baselines import (
    CentralizedPlanner,
    HoverPlanner,
    bound_episode,
    bound_snapshot,
    solve_snapshot,
)
from baselines import bound as bound_mod
from baselines.bound import unsupported
from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.city import inside_buildings, los_mask, scenario_city
from mapopt.network import ChannelDraws, NetworkModel, draw_channel
from mapopt.planning import rollout

CITY = ScenarioConfig.preset("city")
ZONE = np.array([CITY.zone_low_m, CITY.zone_high_m])


def _street_ues(seed: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """K UEs (K, 3) drawn in the preset city's streets, and their demands (bps)."""
    rng = np.random.default_rng(seed)
    city = scenario_city(CITY)
    xy = rng.uniform(10.0, 190.0, (8 * k, 2))
    xy = xy[~inside_buildings(city, xy)][:k]
    ues = np.concatenate([xy, np.full((k, 1), CITY.link.ue_height_m)], axis=1)
    return ues, rng.integers(500, 1500, k) * 1e6


def _free_placements(seed: int, n: int, m: int) -> np.ndarray:
    """(n, M, 3) random placements in the zone, every MAP outside the buildings."""
    rng = np.random.default_rng(seed)
    city = scenario_city(CITY)
    pts = rng.uniform(ZONE[0], ZONE[1], (4 * n * m, 3))
    return pts[~inside_buildings(city, pts)][: n * m].reshape(n, m, 3)


def _realised(cfg, placements, ues, demand, draws) -> np.ndarray:
    """(B,) the exact model's sum-rate of B placements with one slot's draws (None: mean)."""
    b = placements.shape[0]
    if draws is not None:
        draws = ChannelDraws(
            **{
                f.name: None if v is None else np.broadcast_to(v, (b, *v.shape[1:]))
                for f in dataclasses.fields(ChannelDraws)
                for v in [getattr(draws, f.name)]
            }
        )
    ue_b = np.broadcast_to(ues, (b, *ues.shape))
    dem = np.broadcast_to(demand, (b, len(demand)))
    return NetworkModel(cfg).evaluate(placements, ue_b, dem, None, draws).sum_rate_bps


def test_the_city_is_bounded_everywhere_the_bound_is_asked():
    assert unsupported(CITY) is None and unsupported(CITY, with_draws=False) is None
    # what stays refused still is, with its reason
    realistic = CITY.replace(**{"link.shadowing_correlation": "distance"})
    assert "shadowing_correlation" in unsupported(realistic)


@pytest.mark.parametrize("seed, k, m", [(0, 6, 1), (1, 5, 2), (2, 6, 2)])
@pytest.mark.parametrize("with_draws", [False, True])
def test_bound_is_above_every_placement_outside_the_buildings(seed, k, m, with_draws):
    """U >= the exact sum-rate (LoS by the city) of random free placements and of the
    map-aware snapshot solver's placement, mean channel or the slot's draws."""
    ues, demand = _street_ues(seed, k)
    draws = draw_channel(np.random.default_rng(seed), 1, k, m, CITY) if with_draws else None
    res = bound_snapshot(ues, demand, m, CITY, draws=draws, max_programmes=2, gap_target=0.0)
    solver, _ = solve_snapshot(ues, demand, CITY, n_maps=m, method="kmeans", map_aware=True)
    placements = np.concatenate([_free_placements(seed, 60, m), solver[None]])
    values = _realised(CITY, placements, ues, demand, draws)
    assert np.all(values <= res.bound_bps), np.max(values) / res.bound_bps
    # the best placement: outside every building, scored by the exact city model
    city = scenario_city(CITY)
    assert not inside_buildings(city, res.best_placement_m).any()
    exact = _realised(CITY, res.best_placement_m[None], ues, demand, draws)[0]
    assert res.best_sum_rate_bps == exact <= res.bound_bps
    if draws is None:
        assert exact == evaluate_snapshot(res.best_placement_m, ues, demand, CITY).sum_rate_bps


def test_the_nlp_placement_is_below_the_bound():
    ues, demand = _street_ues(3, 6)
    res = bound_snapshot(ues, demand, 2, CITY, max_programmes=2, gap_target=0.0)
    _, nlp = solve_snapshot(ues, demand, CITY, n_maps=2, n_random_starts=0, map_aware=True)
    assert nlp.sum_rate_bps <= res.bound_bps


def test_step8_a_proven_nlos_link_is_blocked_at_every_point_of_its_cell():
    """The proof alone: every sampled point of a cell whose link is proven NLoS is blocked
    (los_mask), on random cells of three sizes; and it proves a real share of the links."""
    rng = np.random.default_rng(0)
    ues, demand = _street_ues(0, 12)
    prob = bound_mod._Problem(CITY, ues, demand, ZONE[None], 1)
    city = scenario_city(CITY)
    for edge in (25.0, 5.0, 0.5):
        lo = rng.uniform(ZONE[0], ZONE[1] - edge, (150, 3))
        hi = lo + edge
        proven = prob.nlos_proven(lo, hi)
        assert proven.mean() > 0.1  # not vacuous (about 30 % at 25 m, measured)
        kk, cc = np.nonzero(proven)
        corners = np.stack(np.meshgrid(*[[0.0, 1.0]] * 3, indexing="ij"), -1).reshape(8, 3)
        frac = np.concatenate([corners, rng.uniform(0, 1, (24, 3))])  # corners and inside
        pts = lo[cc][:, None] + frac[None] * (hi - lo)[cc][:, None]  # (T, 32, 3)
        assert not los_mask(city, pts, ues[kk][:, None]).any()


# -- a tower: one blocked link, proven ------------------------------------------------
@pytest.fixture
def tower(tmp_path):
    """The paper's scenario over one 150 m tower (90-110 m x 90-110 m), LoS by geometry."""
    ring = [[90.0, 90.0], [110.0, 90.0], [110.0, 110.0], [90.0, 110.0]]
    feature = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
               "properties": {"height_m": 150.0}}  # fmt: skip
    path = tmp_path / "tower.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    return ScenarioConfig().replace(
        **{
            "city.model": "footprints",
            "city.footprints_path": str(path),
            "link.los_mode": "geometry",
        }  # fmt: skip
    )


UE_SOUTH = np.array([[100.0, 85.0, 1.5]])  # 5 m south of the tower
MAP_NORTH = np.array([[100.0, 115.0, 40.0]])  # north of it, the UE in its cone (52 deg)
POINT = np.array([MAP_NORTH[0], MAP_NORTH[0]])  # a region of one point
DEMAND = np.array([1e12])  # far above any rate: every dB of the link shows


def test_the_tower_blocks_the_link_and_the_map_serves_the_ue(tower):
    assert not los_mask(scenario_city(tower), MAP_NORTH, UE_SOUTH).any()
    assert evaluate_snapshot(MAP_NORTH, UE_SOUTH, DEMAND, tower).serving.tolist() == [0]


def test_a_proven_nlos_state_makes_the_bound_exact_and_without_the_proof_it_is_loose(
    tower, monkeypatch
):
    """One MAP at a point behind the tower: the proof gives the NLoS state and the bound is
    the exact value; the either-state relaxation without it is sound but loose (LoS)."""
    exact = evaluate_snapshot(MAP_NORTH, UE_SOUTH, DEMAND, tower).sum_rate_bps
    res = bound_snapshot(UE_SOUTH, DEMAND, 1, tower, region=POINT, gap_target=0.0)
    assert exact <= res.bound_bps <= exact * (1 + 1e-5)

    def unproven(self, lo, hi):
        return np.zeros((self.k, lo.shape[0]), bool)

    monkeypatch.setattr(bound_mod._Problem, "nlos_proven", unproven)
    loose = bound_snapshot(UE_SOUTH, DEMAND, 1, tower, region=POINT, gap_target=0.0)
    assert loose.bound_bps > 1.05 * exact


def test_a_los_only_relaxation_would_fail_on_a_blocked_link(tower, monkeypatch):
    """With shadowing the NLoS state can be the better one (z = -8 at 52 degrees: 20 dB +
    4.5 dB z is 10 dB below 1 dB + 0.8 dB z), so taking LoS as "the best a link can be"
    is unsound: patched to LoS only, the programme's certificate falls below the exact
    value; the real one (either state, here the proven NLoS) is above it, exact at the
    point."""
    draws = ChannelDraws(shadow_map=np.full((1, 1, 1), -8.0), fading_map=np.ones((1, 1, 1)))
    exact = _realised(tower, MAP_NORTH[None], UE_SOUTH, DEMAND, draws)[0]

    def certificate() -> float:
        """The programme's own bound: bound_snapshot floors it at the exact value of its
        best placement, which would hide a wrong relaxation here."""
        prob = bound_mod._Problem(tower, UE_SOUTH, DEMAND, POINT[None], 1,
                                  bound_mod._as_draws(draws, 1, 1))  # fmt: skip
        return prob.solve(*prob.initial_cells(), math.inf).bound_bps

    assert exact <= certificate() <= exact * (1 + 1e-5)

    def los_only(self, lo, hi):
        shape = (self.k, lo.shape[0])
        return np.ones(shape, bool), np.zeros(shape, bool)

    monkeypatch.setattr(bound_mod._Problem, "link_states", los_only)
    assert certificate() < 0.9 * exact


def test_the_slots_los_map_is_not_taken_for_other_placements(tower):
    """draws.los_map (the slot's given LoS states) holds for one placement only: the bound
    ignores it and gives what it gives without it, above the value of a clear placement
    that the given (all blocked) states would price far lower."""
    above = np.array([[100.0, 70.0, 40.0]])  # near the UE, clear of the tower
    draws = ChannelDraws(shadow_map=np.zeros((1, 1, 1)), fading_map=np.ones((1, 1, 1)))
    blocked = dataclasses.replace(draws, los_map=np.zeros((1, 1, 1), bool))
    a = bound_snapshot(UE_SOUTH, DEMAND, 1, tower, draws=draws, max_programmes=1)
    b = bound_snapshot(UE_SOUTH, DEMAND, 1, tower, draws=blocked, max_programmes=1)
    assert a.bound_bps == b.bound_bps
    assert _realised(tower, above[None], UE_SOUTH, DEMAND, draws)[0] <= b.bound_bps


def test_the_best_placement_is_moved_out_of_the_buildings(tower):
    """A box whose points the incumbents would put inside the tower: the result is outside
    (lifted onto the roof where the box reaches it, else the box's free lattice), and a box
    wholly inside the tower is refused, naming the region."""
    ues = np.array([[80.0, 100.0, 1.5], [120.0, 100.0, 1.5]])
    # the tower's roof above the box (the centroid of the UEs is inside the tower)
    boxes = [(tower, np.array([[85.0, 85.0, 10.0], [115.0, 115.0, 120.0]]))]
    city = scenario_city(CITY)  # and a building of the preset with its roof inside a box
    low = int(np.argmin(np.where(city.heights_m > 12.0, city.heights_m, np.inf)))
    fp = city.footprints_m[low]
    boxes.append((CITY, np.array([[*fp.min(0) + 1.0, 10.0], [*fp.max(0) - 1.0, 120.0]])))
    for cfg, reach in boxes:
        res = bound_snapshot(ues, np.full(2, 1e9), 2, cfg, region=reach, max_programmes=1)
        assert not inside_buildings(scenario_city(cfg), res.best_placement_m).any()
        assert np.all(res.best_placement_m >= reach[0]) and np.all(res.best_placement_m <= reach[1])
        assert res.best_sum_rate_bps <= res.bound_bps
    inside = np.array([[95.0, 95.0, 10.0], [105.0, 105.0, 20.0]])
    with pytest.raises(ValueError, match="region"):
        bound_snapshot(ues, np.full(2, 1e9), 1, tower, region=inside, max_programmes=1)


# -- the episode ----------------------------------------------------------------------
def test_episode_bound_on_the_city_is_above_hover_and_the_map_aware_benchmark():
    """U(t) on the city preset >= R(t) of hover and centralized:map_aware=true in each
    bounded slot (a short episode, two slots, one programme each)."""
    ep = bound_episode(CITY, 0, 6, slots=2, max_programmes=1)
    assert np.all(ep.best_bps <= ep.bound_bps)
    for planner in (HoverPlanner(), CentralizedPlanner(map_aware=True)):
        rate = rollout(planner, CITY, 0, 6).sum_rate_bps[ep.slots]
        assert np.all(rate <= ep.bound_bps), (planner.name, rate / ep.bound_bps)
