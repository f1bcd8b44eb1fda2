"""The certified bound under the TR 36.777 air-to-ground laws (step 9 of docs/optimality.md).

Each interval bound of a cell (LoS probability range, least and most path loss of each
state, shadowing sigma range) against dense sampling of its law, cells across the laws'
breakpoints included; a cell's link budget against the realised SNR of its points; the
bound against random placements, the snapshot solver and planners' slots; and a wrong
interval bound (the cell centre's value) caught.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from baselines import CentralizedPlanner, HoverPlanner, bound_episode, bound_snapshot
from baselines import bound as bound_mod
from baselines.bound import unsupported
from baselines.snapshot import solve_snapshot
from mapopt import ScenarioConfig, channel, evaluate_snapshot
from mapopt.network import ChannelDraws, NetworkModel, draw_channel, spectral_efficiency
from mapopt.planning import rollout

REALISTIC = ScenarioConfig.preset("realistic")
#: the TR model with independent shadowing: bounded with the slot's draws too
INDEPENDENT = REALISTIC.replace(**{"link.shadowing_correlation": "independent"})
ZONE = np.array([REALISTIC.zone_low_m, REALISTIC.zone_high_m])
#: the laws' own domain (22.5 m < h <= 300 m), where a region may lie
TR_ZONE = np.array([[0.0, 0.0, 22.5 + 1e-9], [200.0, 200.0, 300.0]])
SCENARIOS = ("umi_av", "uma_av")
#: heights (m) around the laws' breakpoints: the domain's ends (22.5, 300), d1's floor of
#: 18 m (UMi-AV 34.2 m, UMa-AV 36.4 m) and UMa-AV's step to P = 1 at 100 m
BREAKPOINTS_M = (22.5, 34.2, 36.4, 100.0, 300.0)


def _d1_m(h_m: np.ndarray, scenario: str) -> np.ndarray:
    """TR 36.777 Table B-1's d1 (the 2D distance up to which P = 1)."""
    slope, offset = channel.TR36777_SCENARIOS[scenario]["d1"]
    return np.maximum(slope * np.log10(h_m) + offset, channel.TR36777_MIN_D1_M)


def _cells(rng: np.random.Generator, n: int, scenario: str):
    """n cells (lo, hi) (n, 3) with one UE (n, 3) each: half at random in the laws' domain,
    half straddling a height breakpoint, with the UE's horizontal distance to the cell
    around d1 of the cell's heights (so the cell crosses the LoS probability's d1)."""
    edge = rng.uniform(0.2, 40.0, (n, 3))
    z_lo = rng.uniform(22.5 + 1e-6, 300.0, n)
    cross = np.arange(n) % 2 == 1
    knee = rng.choice(BREAKPOINTS_M, n)
    z_lo[cross] = knee[cross] - rng.uniform(0.0, 1.0, n)[cross] * edge[cross, 2]
    z_lo = np.clip(z_lo, 22.5 + 1e-6, 300.0)
    z_hi = np.minimum(z_lo + edge[:, 2], 300.0)
    lo = np.column_stack([rng.uniform(0, 160, (n, 2)), z_lo])
    hi = np.column_stack([lo[:, :2] + edge[:, :2], z_hi])
    ue = np.column_stack([rng.uniform(0, 200, (n, 2)), np.full(n, 1.5)])
    # the crossing half: the UE at about d1 from the cell's centre, in a random direction
    d1 = _d1_m((z_lo + z_hi) / 2.0, scenario) + rng.uniform(-20.0, 20.0, n)
    angle = rng.uniform(0, 2 * math.pi, n)
    centre = (lo[:, :2] + hi[:, :2]) / 2.0
    ring = centre + np.maximum(d1, 0.0)[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    ue[cross, :2] = ring[cross]
    return lo, hi, ue


def _samples(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """(C, n + 8, 3): the 8 corners of each cell and n uniform points inside it."""
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T
    at_corners = lo[:, None] + corners[None] * (hi - lo)[:, None]
    inside = lo[:, None] + rng.uniform(0, 1, (lo.shape[0], n, 3)) * (hi - lo)[:, None]
    return np.concatenate([at_corners, inside], axis=1)


def _geometry(cfg: ScenarioConfig, lo, hi, ue):
    """The cell intervals of each (UE c, cell c) pair, (C,) each, as the bound builds them,
    and the sampled points' d2, d3, h (C, S)."""
    prob = bound_mod._Problem(cfg, ue, np.zeros(ue.shape[0]), TR_ZONE[None], 1)
    geo = prob.geometry(lo, hi)
    diag = {f.name: np.diagonal(getattr(geo, f.name)) for f in dataclasses.fields(geo)}
    return prob, bound_mod._CellGeometry(**diag)


def _point_geometry(pts: np.ndarray, ue: np.ndarray, cfg: ScenarioConfig):
    d2 = np.hypot(pts[..., 0] - ue[:, None, 0], pts[..., 1] - ue[:, None, 1])
    d3 = np.maximum(np.hypot(d2, pts[..., 2] - ue[:, None, 2]), cfg.link.min_distance_m)
    return d2, d3, pts[..., 2]


def _config(scenario: str) -> ScenarioConfig:
    return INDEPENDENT.replace(**{"map_radio.air_to_ground_model": f"tr36777_{scenario}"})


# -- each interval bound against dense sampling of its law ---------------------------------
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_los_probability_range_holds_at_every_point_of_random_cells(scenario):
    rng = np.random.default_rng(1)
    cfg = _config(scenario)
    lo, hi, ue = _cells(rng, 300, scenario)
    prob, geo = _geometry(cfg, lo, hi, ue)
    p_min, p_max = prob.los_range(geo)
    d2, _, h = _point_geometry(_samples(rng, lo, hi, 400), ue, cfg)
    p = channel.aerial_los_probability(d2, h, scenario)
    assert np.all(p >= p_min[:, None]) and np.all(p <= p_max[:, None])
    # the cells do cross the breakpoints: some hold both P = 1 and P < 1, and (UMa-AV)
    # some hold heights on both sides of 100 m
    assert np.any((p.max(axis=1) == 1.0) & (p.min(axis=1) < 0.99))
    if scenario == "uma_av":
        assert np.any((h.min(axis=1) <= 100.0) & (h.max(axis=1) > 100.0))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_path_loss_range_holds_at_every_point_of_random_cells(scenario):
    rng = np.random.default_rng(2)
    cfg = _config(scenario)
    lo, hi, ue = _cells(rng, 300, scenario)
    prob, geo = _geometry(cfg, lo, hi, ue)
    los_lb, nlos_lb = prob.state_losses(geo)
    los_ub, nlos_ub = prob.state_losses(geo, worst=True)
    d2, d3, h = _point_geometry(_samples(rng, lo, hi, 400), ue, cfg)
    los, nlos = channel.aerial_path_loss_db(d3, h, cfg.map_radio.carrier_hz, scenario)
    tol = 1e-9  # dB: rounding of the same law at two points
    assert np.all(los >= los_lb[:, None] - tol) and np.all(nlos >= nlos_lb[:, None] - tol)
    assert np.all(los <= los_ub[:, None] + tol) and np.all(nlos <= nlos_ub[:, None] + tol)
    # and the mean mode's mixture over the cell, with P's range
    mix = channel.los_mixture_db(channel.aerial_los_probability(d2, h, scenario), los, nlos)
    assert np.all(mix >= prob.mixture_db(geo)[:, None] - tol)
    assert np.all(mix <= prob.mixture_db(geo, worst=True)[:, None] + tol)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_shadowing_sigma_range_holds_at_every_point_of_random_cells(scenario):
    rng = np.random.default_rng(3)
    cfg = _config(scenario)
    lo, hi, ue = _cells(rng, 300, scenario)
    prob, geo = _geometry(cfg, lo, hi, ue)
    (sl_min, sl_max), (sn_min, sn_max) = prob._sigma_ranges(geo)
    h = _samples(rng, lo, hi, 400)[..., 2]
    los = channel.aerial_los_shadowing_std_db(h, scenario)
    nlos = channel.aerial_nlos_shadowing_std_db(h, scenario)
    assert np.all((los >= sl_min[:, None]) & (los <= sl_max[:, None]))
    assert np.all((nlos >= sn_min[:, None]) & (nlos <= sn_max[:, None]))
    if scenario == "umi_av":  # the floor of 2 dB (above 91.6 m) is crossed by some cells
        assert np.any((los.min(axis=1) == 2.0) & (los.max(axis=1) > 2.0))


# -- a cell's link budget against its points' realised SNR ---------------------------------
LINK_CONFIGS = {
    "realistic_mean": (REALISTIC, False),
    "umi_draws": (INDEPENDENT, True),
    "umi_random_los": (INDEPENDENT.replace(**{"link.los_mode": "random"}), True),
    "uma_constant": (
        _config("uma_av").replace(**{"map_radio.shadowing_mode": "constant"}),
        True,
    ),
    # LoS by the buildings (step 8), each state's TR loss
    "city_umi": (
        ScenarioConfig.preset("city").replace(
            min_altitude_m=25.0, **{"map_radio.air_to_ground_model": "tr36777_umi_av"}
        ),
        True,
    ),
}


def _link_budget_check(cfg: ScenarioConfig, with_draws: bool, seed: int) -> bool:
    """Whether every sampled point of 80 random cells has a spectral efficiency at most its
    cell's bound, for 6 UEs (each cell with the draws of MAP grp[c])."""
    rng = np.random.default_rng(seed)
    ues = np.column_stack([rng.uniform(20, 180, (6, 2)), np.full(6, 1.5)])
    draws = bound_mod._as_draws(draw_channel(rng, 1, 6, 2, cfg), 6, 2) if with_draws else None
    prob = bound_mod._Problem(cfg, ues, np.zeros(6), np.repeat(ZONE[None], 2, 0), 2, draws)
    lo = rng.uniform(ZONE[0], ZONE[1] - [30, 30, 30], (80, 3))
    lo[::3, 2] = ZONE[0, 2]  # a third at the lowest altitude, over the UEs
    hi = lo + rng.uniform(0.5, 30, (80, 3))
    grp = rng.integers(0, 2, 80)
    se_ub, allowed, _ = prob.link_bounds(lo, hi, grp)
    model = NetworkModel(cfg)
    for c in range(80):
        pts = rng.uniform(lo[c], hi[c], (12, 3))
        maps = np.repeat(pts[:, None], 2, axis=1)  # both MAPs at each point: column grp[c]
        wide = None
        if draws is not None:
            wide = ChannelDraws(**{f.name: None if (v := getattr(draws, f.name)) is None
                                   else np.broadcast_to(v, (12, *v.shape[1:]))
                                   for f in dataclasses.fields(ChannelDraws)})  # fmt: skip
        rx_dbm, _ = model.map_links(maps, np.broadcast_to(ues, (12, 6, 3)), wide)
        snr = 10 ** (rx_dbm[:, :, grp[c]] / 10) / model._noise_map_mw
        if draws is not None:
            snr = snr * draws.fading_map[0, :, grp[c]]
        se = spectral_efficiency(snr)
        if np.any(se[:, allowed[:, c]] > se_ub[allowed[:, c], c] * (1 + 1e-9)):
            return False
    return True


@pytest.mark.parametrize("name", sorted(LINK_CONFIGS))
def test_a_cell_bounds_the_link_budget_of_each_of_its_points(name):
    cfg, with_draws = LINK_CONFIGS[name]
    assert _link_budget_check(cfg, with_draws, seed=4)


def test_an_interval_bound_at_the_cells_centre_is_caught(monkeypatch):
    """The test that could fail: the path loss of each state patched to its value at the
    cell's centre (not its least over the cell) gives some point a better link than its
    cell's bound."""
    assert _link_budget_check(REALISTIC, False, seed=5)

    def centre(d3_lo, d3_hi, h_lo, h_hi, carrier_hz, scenario):
        los, nlos = channel.aerial_path_loss_db(
            (d3_lo + d3_hi) / 2.0, (h_lo + h_hi) / 2.0, carrier_hz, scenario
        )
        return (los, los), (nlos, nlos)

    monkeypatch.setattr(bound_mod, "_tr_loss_range", centre)
    assert not _link_budget_check(REALISTIC, False, seed=5)


def test_a_los_probability_range_at_the_cells_centre_is_caught(monkeypatch):
    """The same with the LoS probability range (random LoS states, the slot's draws)."""
    cfg, _ = LINK_CONFIGS["umi_random_los"]
    assert _link_budget_check(cfg, True, seed=6)

    def centre(d2_lo, d2_hi, h_lo, h_hi, scenario):
        p = channel.aerial_los_probability((d2_lo + d2_hi) / 2.0, (h_lo + h_hi) / 2.0, scenario)
        return p, p

    monkeypatch.setattr(bound_mod, "_tr_los_range", centre)
    assert not _link_budget_check(cfg, True, seed=6)


# -- the bound against placements, the solver and the planners ----------------------------
def _snapshot(seed: int, k: int):
    rng = np.random.default_rng(seed)
    centre = rng.uniform(40, 160, 2)
    ues = np.clip(centre + rng.uniform(-80, 80, (k, 2)), 0, 200)
    return ues, rng.integers(4000, 9000, k) * 1e6  # demands no placement meets at once


def _realised(cfg, placements, ues, demand, draws) -> np.ndarray:
    b = placements.shape[0]
    ues3 = np.column_stack([ues, np.full(ues.shape[0], cfg.link.ue_height_m)])
    wide = None
    if draws is not None:
        wide = ChannelDraws(**{f.name: None if (v := getattr(draws, f.name)) is None
                               else np.broadcast_to(v, (b, *v.shape[1:]))
                               for f in dataclasses.fields(ChannelDraws)})  # fmt: skip
    state = NetworkModel(cfg).evaluate(
        placements, np.broadcast_to(ues3, (b, *ues3.shape)),
        np.broadcast_to(demand, (b, len(demand))), None, wide,
    )  # fmt: skip
    return state.sum_rate_bps


@pytest.mark.parametrize(
    "name, seed, k, m, with_draws",
    [
        ("realistic", 0, 6, 1, False),
        ("realistic", 1, 8, 2, False),
        ("independent", 2, 6, 2, True),
        ("random_los", 3, 5, 2, True),
    ],
)
def test_bound_is_above_random_placements_and_the_snapshot_solver(name, seed, k, m, with_draws):
    cfg = {
        "realistic": REALISTIC,
        "independent": INDEPENDENT,
        "random_los": INDEPENDENT.replace(**{"link.los_mode": "random"}),
    }[name]
    ues, demand = _snapshot(seed, k)
    draws = draw_channel(np.random.default_rng(seed), 1, k, m, cfg) if with_draws else None
    res = bound_snapshot(ues, demand, m, cfg, draws=draws, max_programmes=3, gap_target=0.0)
    rng = np.random.default_rng(seed)
    low = rng.uniform(ZONE[0], [200, 200, 45], (60, m, 3))
    anywhere = rng.uniform(ZONE[0], ZONE[1], (60, m, 3))
    above = np.concatenate([ues[rng.integers(0, k, (60, m))], rng.uniform(25, 40, (60, m, 1))], 2)
    placements = np.concatenate([low, anywhere, above])
    nlp_pos, nlp = solve_snapshot(ues, demand, cfg, n_maps=m, n_random_starts=1, seed=seed)
    placements = np.concatenate([placements, nlp_pos[None]])
    values = _realised(cfg, placements, ues, demand, draws)
    assert np.all(values <= res.bound_bps)
    assert res.best_sum_rate_bps <= res.bound_bps
    if draws is None:  # the mean channel: evaluate_snapshot's value, the solver's own
        assert nlp.sum_rate_bps <= res.bound_bps
        exact = evaluate_snapshot(res.best_placement_m, ues, demand, cfg).sum_rate_bps
        assert res.best_sum_rate_bps == exact
    # not vacuous: below the demand bound, which no placement meets here
    assert res.bound_bps < demand.sum()


def test_episode_bound_is_above_hover_and_centralized_on_the_tr_model():
    """U(t) >= R(t) of hover and centralized in every bounded slot of a short episode of the
    TR 36.777 model with independent shadowing (moving UEs, the slot's draws)."""
    moving = {"mobility.model": "group_random_waypoint", "traffic.demand_mean_bps": 4e9}
    cfg = INDEPENDENT.replace(n_ues=10, **moving)  # demands U(t) stays below
    ep = bound_episode(cfg, 3, 8, slots=3, max_programmes=2)
    assert np.all(ep.best_bps <= ep.bound_bps)
    for planner in (HoverPlanner(), CentralizedPlanner(tau_c=1)):
        rate = rollout(planner, cfg, 3, 8).sum_rate_bps[ep.slots]
        assert np.all(rate <= ep.bound_bps), (planner.name, rate / ep.bound_bps)


# -- what is bounded, what is refused -----------------------------------------------------
def test_the_realistic_preset_is_bounded_for_the_mean_channel_and_refused_with_draws():
    assert unsupported(REALISTIC, with_draws=False) is None
    assert "link.shadowing_correlation" in unsupported(REALISTIC)
    assert unsupported(INDEPENDENT) is None
    with pytest.raises(ValueError, match="link.shadowing_correlation"):
        bound_episode(REALISTIC, 0, 5)


@pytest.mark.parametrize("z_m", [(20.0, 60.0), (30.0, 310.0)])
def test_a_region_outside_the_laws_heights_is_refused(z_m):
    region = [[0.0, 0.0, z_m[0]], [200.0, 200.0, z_m[1]]]
    with pytest.raises(ValueError, match="region"):
        bound_snapshot([[50.0, 50.0]], [1e9], 1, REALISTIC, region=region)
