"""The network model through its public API: link budgets, association, SINR and rates.

The link budgets are recomputed here from the formulas of Section II / Table I
(``_hand_map_link`` and ``_hand_mbs_link`` use only ``math``), never by calling
mapopt's own channel helpers. Association is compared with a brute-force greedy
assignment written from the definition (notes point 8).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.network import INACTIVE, MBS, ChannelDraws, NetworkModel, draw_channel

C = 299_792_458.0
UE_H = 1.5

# The paper scenario with the assumed values (notes point 6) pinned explicitly, so
# that the hand budgets below do not depend on those defaults.
CFG = ScenarioConfig().replace(
    **{
        "map_radio.tx_power_dbm": 30.0,
        "map_radio.sidelobe_gain_dbi": -10.0,
        "map_radio.environment": "urban",
        "map_radio.capacity_ues": 10,
        "mbs.tx_power_dbm": 43.0,
        "mbs.height_m": 25.0,
        "mbs.position_xy_m": None,
        "link.noise_figure_db": 9.0,
        "link.ue_height_m": UE_H,
        "link.min_distance_m": 1.0,
    }
)


def _noise_dbm(bandwidth_hz: float, nf_db: float = 9.0) -> float:
    return -174.0 + 10.0 * math.log10(bandwidth_hz) + nf_db


def _hand_map_link(
    map_xyz,
    ue_xyz,
    *,
    tx_dbm=30.0,
    side_dbi=-10.0,
    aperture_deg=90.0,
    a=9.61,
    b=0.16,
    eta_los=1.0,
    eta_nlos=20.0,
    min_d=1.0,
):
    """Received power (dBm) and SNR (dB) of a 28 GHz / 500 MHz MAP link, mean channel.

    Al-Hourani form (notes point 3): FSPL + p eta_LoS + (1 - p) eta_NLoS with the
    S-curve in degrees (urban preset), ideal-cone main lobe inside the aperture.
    """
    dx, dy, dz = (map_xyz[i] - ue_xyz[i] for i in range(3))
    horiz = math.hypot(dx, dy)
    d = max(math.sqrt(horiz**2 + dz**2), min_d)
    theta = math.degrees(math.atan2(dz, horiz))
    p = 1.0 / (1.0 + a * math.exp(-b * (theta - a)))
    fspl = 20.0 * math.log10(4.0 * math.pi * 28e9 * d / C)
    loss = fspl + p * eta_los + (1.0 - p) * eta_nlos
    half = math.radians(aperture_deg / 2.0)
    main = 10.0 * math.log10(2.0 / (1.0 - math.cos(half)))
    gain = main if theta >= 90.0 - aperture_deg / 2.0 else side_dbi
    rx = tx_dbm + gain - loss
    return rx, rx - _noise_dbm(500e6)


def _hand_mbs_link(ue_xyz, *, mbs_xyz=(100.0, 100.0, 25.0), tx_dbm=43.0):
    """Received power (dBm) and SNR (dB) of the 2 GHz / 10 MHz MBS link, mean channel.

    ABG rows of Table I (Sun et al. 2016) mixed by the TR 38.901 UMi street-canyon
    LoS probability of the horizontal distance, in dB as in the paper's Eq. (2).
    """
    d2 = math.hypot(ue_xyz[0] - mbs_xyz[0], ue_xyz[1] - mbs_xyz[1])
    d3 = max(math.hypot(d2, ue_xyz[2] - mbs_xyz[2]), 1.0)
    p = 1.0 if d2 <= 18.0 else 18.0 / d2 + math.exp(-d2 / 36.0) * (1.0 - 18.0 / d2)
    pl_los = 20.0 * math.log10(d3) + 31.4 + 21.0 * math.log10(2.0)
    pl_nlos = 35.0 * math.log10(d3) + 24.4 + 19.0 * math.log10(2.0)
    pl = p * pl_los + (1.0 - p) * pl_nlos
    rx = tx_dbm + 17.0 - pl
    return rx, rx - _noise_dbm(10e6)


def _lin(db):
    return 10.0 ** (np.asarray(db, dtype=float) / 10.0)


def _inside(maps, ues, aperture_deg=90.0):
    """(K, M) aperture mask from the geometry: off-nadir angle <= aperture / 2.

    A UE on the cone's edge counts as inside despite rounding (1e-9 deg, docs/model.md).
    """
    delta = maps[None, :, :] - ues[:, None, :]
    horiz = np.hypot(delta[..., 0], delta[..., 1])
    elev = np.degrees(np.arctan2(delta[..., 2], horiz))
    return elev >= 90.0 - aperture_deg / 2.0 - 1e-9


def _greedy_reference(snr_db, inside, rule, capacity, bw_map=500e6, bw_mbs=10e6):
    """Brute force: walk the allowed (UE, MAP) pairs in decreasing SNR, fill MAPs up to P.

    Allowed pairs: inside the aperture (coverage rule), or MAP SNR / full-band
    rate above the MBS's (literal max_snr / max_rate); everyone else is on the MBS.
    """
    k, m1 = snr_db.shape
    m = m1 - 1
    snr_map, snr_mbs = snr_db[:, :m], snr_db[:, m]
    if rule == "coverage_max_snr":
        allowed = inside.copy()
    elif rule == "max_snr":
        allowed = snr_map > snr_mbs[:, None]
    else:
        rate_map = bw_map * np.log2(1.0 + _lin(snr_map))
        rate_mbs = bw_mbs * np.log2(1.0 + _lin(snr_mbs))
        allowed = rate_map > rate_mbs[:, None]
    pairs = sorted((-snr_map[j, i], j, i) for j in range(k) for i in range(m) if allowed[j, i])
    serving = np.full(k, MBS)
    done = np.zeros(k, bool)
    count = np.zeros(m, int)
    for _, j, i in pairs:
        if not done[j] and count[i] < capacity:
            serving[j], done[j] = i, True
            count[i] += 1
    return serving


def _ues(*xy):
    return np.array([[x, y, UE_H] for x, y in xy], dtype=float)


# ---------------------------------------------------------------------------
# full hand link budgets
# ---------------------------------------------------------------------------


def test_hand_link_budget_one_map_link_and_one_mbs_link():
    maps = np.array([[60.0, 80.0, 40.0]])
    ues = _ues((75.0, 90.0), (170.0, 30.0))  # the first inside the aperture, the second not
    demand = np.array([1e12, 1e12])  # above any rate: served = rate
    res = evaluate_snapshot(maps, ues, demand, CFG)

    _, snr_map0 = _hand_map_link(maps[0], ues[0])
    _, snr_map1 = _hand_map_link(maps[0], ues[1])
    _, snr_mbs0 = _hand_mbs_link(ues[0])
    _, snr_mbs1 = _hand_mbs_link(ues[1])
    np.testing.assert_allclose(
        res.snr_db, [[snr_map0, snr_mbs0], [snr_map1, snr_mbs1]], rtol=0, atol=1e-9
    )
    assert res.serving.tolist() == [0, MBS]
    # One MAP, nothing else in its band: SINR = SNR; the MBS link has no interferer.
    np.testing.assert_allclose(res.sinr_db, [snr_map0, snr_mbs1], atol=1e-9)
    rate_map = 500e6 * math.log2(1.0 + 10 ** (snr_map0 / 10))
    rate_mbs = 10e6 * math.log2(1.0 + 10 ** (snr_mbs1 / 10))
    np.testing.assert_allclose(res.rate_bps, [rate_map, rate_mbs], rtol=1e-10)
    np.testing.assert_allclose(res.served_bps, res.rate_bps, rtol=0)
    assert res.sum_rate_bps == pytest.approx(rate_map + rate_mbs, rel=1e-10)
    np.testing.assert_allclose(res.load, [0.5])
    # Sanity of the magnitudes: a MAP link of about 30 dB SNR, the macro near 59 dB.
    assert 20.0 < snr_map0 < 40.0 and 50.0 < snr_mbs1 < 70.0


def test_hand_numbers_of_the_budget_components():
    # UE straight below a MAP at 30 m (28.5 m above the UE), urban, 28 GHz.
    rx, snr = _hand_map_link((50.0, 50.0, 30.0), (50.0, 50.0, UE_H))
    # FSPL(28.5 m) = 90.49 dB, p(90 deg) = 1 -> excess 1.0 dB, gain 8.34 dBi:
    # rx = 30 + 8.34 - 91.49 = -53.15 dBm; noise -78.01 dBm -> SNR 24.86 dB.
    assert rx == pytest.approx(-53.15, abs=0.01)
    assert snr == pytest.approx(24.86, abs=0.01)
    res = evaluate_snapshot([[50.0, 50.0, 30.0]], [[50.0, 50.0]], [1e9], CFG)
    assert res.snr_db[0, 0] == pytest.approx(snr, abs=1e-9)


@pytest.mark.parametrize("env", ["suburban", "urban", "dense_urban", "highrise"])
def test_environment_presets_change_the_map_link(env):
    params = {
        "suburban": (4.88, 0.43, 0.1, 21.0),
        "urban": (9.61, 0.16, 1.0, 20.0),
        "dense_urban": (12.08, 0.11, 1.6, 23.0),
        "highrise": (27.23, 0.08, 2.3, 34.0),
    }[env]
    cfg = CFG.replace(**{"map_radio.environment": env})
    maps = np.array([[40.0, 40.0, 50.0]])
    ues = _ues((70.0, 55.0), (140.0, 40.0))
    res = evaluate_snapshot(maps, ues, [1e9, 1e9], cfg)
    a, b, el, en = params
    for j in range(2):
        _, snr = _hand_map_link(maps[0], ues[j], a=a, b=b, eta_los=el, eta_nlos=en)
        assert res.snr_db[j, 0] == pytest.approx(snr, abs=1e-9)


def test_mbs_link_forced_los_and_nlos_rows():
    ue = _ues((160.0, 30.0))
    d3 = math.dist(ue[0], (100.0, 100.0, 25.0))
    for model, alpha, beta, gamma in (("los", 2.0, 31.4, 2.1), ("nlos", 3.5, 24.4, 1.9)):
        cfg = CFG.replace(**{"mbs.los_probability_model": model})
        res = evaluate_snapshot([[50.0, 50.0, 30.0]], ue, [1e9], cfg)
        pl = 10 * alpha * math.log10(d3) + beta + 10 * gamma * math.log10(2.0)
        assert res.snr_db[0, 1] == pytest.approx(60.0 - pl - _noise_dbm(10e6), abs=1e-9)


def test_explicit_mainlobe_gain_and_aperture():
    cfg = CFG.replace(**{"map_radio.aperture_deg": 60.0, "map_radio.mainlobe_gain_dbi": 12.0})
    maps = np.array([[50.0, 50.0, 41.5]])  # 40 m above the UEs: disc radius 40 tan 30 = 23.1 m
    ues = _ues((70.0, 50.0), (75.0, 50.0))  # 20 m inside, 25 m outside
    res = evaluate_snapshot(maps, ues, [1e9, 1e9], cfg)
    assert res.serving.tolist() == [0, MBS]
    rx_in, _ = _hand_map_link(maps[0], ues[0], aperture_deg=60.0)
    rx_out, _ = _hand_map_link(maps[0], ues[1], aperture_deg=60.0)
    gain60 = 10 * math.log10(2 / (1 - math.cos(math.radians(30))))
    assert res.snr_db[0, 0] == pytest.approx(rx_in - gain60 + 12.0 - _noise_dbm(500e6), abs=1e-9)
    assert res.snr_db[1, 0] == pytest.approx(rx_out - _noise_dbm(500e6), abs=1e-9)


# ---------------------------------------------------------------------------
# association
# ---------------------------------------------------------------------------


def test_coverage_rule_outside_goes_to_mbs_inside_to_best_map():
    maps = np.array([[50.0, 50.0, 30.0], [70.0, 50.0, 40.0]])
    # UE0 under MAP0 only... UE1 inside both (nearer MAP1), UE2 outside both,
    # UE3 next to the MBS (huge MBS SNR) but inside MAP1's aperture.
    ues = _ues((45.0, 50.0), (68.0, 52.0), (150.0, 160.0), (95.0, 70.0))
    res = evaluate_snapshot(maps, ues, np.full(4, 1e9), CFG)
    inside = _inside(maps, ues)
    assert inside.tolist() == [[True, True], [True, True], [False, False], [False, True]]
    assert res.serving[2] == MBS
    assert res.serving[3] == 1  # coverage beats the macro's higher SNR (notes point 8)
    assert res.snr_db[3, 2] > res.snr_db[3, 1]
    for j in (0, 1):
        assert res.serving[j] == int(np.argmax(res.snr_db[j, :2]))


def test_ues_on_the_edge_of_the_covered_disc_are_inside():
    # A MAP at the covering altitude r / tan(aperture / 2) + h_UE over a cluster centre
    # covers UEs exactly on the disc's rim (notes point 7), whatever the rounding.
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    for aperture, radius in ((90.0, 25.0), (60.0, 17.3), (120.0, 40.0)):
        cfg = CFG.replace(**{"map_radio.aperture_deg": aperture, "map_radio.capacity_ues": 12})
        alt = radius / math.tan(math.radians(aperture / 2)) + UE_H
        ues = _ues(*zip(100 + radius * np.cos(angles), 60 + radius * np.sin(angles), strict=True))
        res = evaluate_snapshot([[100.0, 60.0, alt]], ues, np.full(12, 1e9), cfg)
        assert np.all(res.serving == 0)
        # just outside the rim: the MBS
        out = _ues((100.0 + radius * 1.001, 60.0))
        assert evaluate_snapshot([[100.0, 60.0, alt]], out, [1e9], cfg).serving[0] == MBS


def test_capacity_keeps_best_snr_ues_rest_fall_to_next_map_or_mbs():
    maps_one = np.array([[50.0, 50.0, 30.0]])
    rng = np.random.default_rng(3)
    radius = rng.permutation(np.linspace(0.5, 12.0, 14))  # distinct distances, shuffled
    angle = rng.uniform(0, 2 * np.pi, 14)
    ues = _ues(*zip(50 + radius * np.cos(angle), 50 + radius * np.sin(angle), strict=True))
    order = np.argsort(radius)  # SNR decreases with the horizontal distance under one MAP
    res = evaluate_snapshot(maps_one, ues, np.full(14, 1e9), CFG)
    expected = np.full(14, MBS)
    expected[order[:10]] = 0
    np.testing.assert_array_equal(res.serving, expected)
    np.testing.assert_allclose(res.load, [10 / 14])

    # A second, weaker MAP covering the whole group takes the rejected UEs.
    maps_two = np.array([[50.0, 50.0, 30.0], [60.0, 50.0, 60.0]])
    res2 = evaluate_snapshot(maps_two, ues, np.full(14, 1e9), CFG)
    assert np.all(res2.snr_db[:, 0] > res2.snr_db[:, 1])  # everyone prefers MAP0
    expected2 = np.ones(14, int)
    expected2[order[:10]] = 0
    np.testing.assert_array_equal(res2.serving, expected2)

    # With P = 5: MAP0 keeps its 5 best, MAP1 the 5 best of the rest by *its* SNR.
    cfg5 = CFG.replace(**{"map_radio.capacity_ues": 5})
    res5 = evaluate_snapshot(maps_two, ues, np.full(14, 1e9), cfg5)
    rest = order[5:]
    best_for_1 = rest[np.argsort(-res5.snr_db[rest, 1])[:5]]
    expected5 = np.full(14, MBS)
    expected5[order[:5]] = 0
    expected5[best_for_1] = 1
    np.testing.assert_array_equal(res5.serving, expected5)
    assert np.bincount(res5.serving[res5.serving >= 0]).tolist() == [5, 5]


def _random_instance(rng):
    m = int(rng.integers(1, 5))
    k = int(rng.integers(1, 31))
    maps = np.column_stack([rng.uniform(0, 200, m), rng.uniform(0, 200, m), rng.uniform(10, 60, m)])
    near = rng.integers(0, m, k)
    xy = maps[near, :2] + rng.normal(0, 25, (k, 2))
    far = rng.random(k) < 0.3
    xy[far] = rng.uniform(0, 200, (int(far.sum()), 2))
    ues = np.column_stack([np.clip(xy, 0, 200), np.full(k, UE_H)])
    return maps, ues


@pytest.mark.parametrize(
    ("rule", "extra"),
    [
        ("coverage_max_snr", {}),
        ("max_rate", {}),
        # literal max-SNR with a loud MAP, so that both tiers win somewhere
        ("max_snr", {"map_radio.tx_power_dbm": 75.0}),
    ],
)
def test_association_equals_brute_force_greedy(rule, extra):
    rng = np.random.default_rng(2024)
    n_map_served = 0
    n_mbs_served = 0
    for _ in range(60):
        maps, ues = _random_instance(rng)
        capacity = int(rng.choice([1, 2, 3, 5, 10]))
        cfg = CFG.replace(
            **{"link.association_rule": rule, "map_radio.capacity_ues": capacity, **extra}
        )
        res = evaluate_snapshot(maps, ues, np.full(len(ues), 1e9), cfg)
        expected = _greedy_reference(res.snr_db, _inside(maps, ues), rule, capacity)
        np.testing.assert_array_equal(res.serving, expected)
        n_map_served += int((res.serving >= 0).sum())
        n_mbs_served += int((res.serving == MBS).sum())
    assert n_map_served > 50 and n_mbs_served > 50  # both tiers exercised


def test_literal_max_snr_sends_nearly_everyone_to_the_mbs():
    # Notes point 8: at the default powers the 17 dBi / 10 MHz macro beats the MAP's
    # SNR almost always, even with MAPs right above the clusters at covering altitude.
    from mapopt.scenario import deploy_ues

    rng = np.random.default_rng(7)
    literal = CFG.replace(**{"link.association_rule": "max_snr"})
    on_mbs_literal = on_mbs_coverage = total = 0
    for _ in range(40):
        pop = deploy_ues(rng, 1, CFG)
        ues = pop.positions_m(UE_H)[0]
        maps = np.column_stack([pop.centres_m[0], np.full(3, 26.5)])
        demand = np.full(len(ues), 1e9)
        on_mbs_literal += int((evaluate_snapshot(maps, ues, demand, literal).serving == -1).sum())
        on_mbs_coverage += int((evaluate_snapshot(maps, ues, demand, CFG).serving == -1).sum())
        total += len(ues)
    assert on_mbs_literal / total >= 0.95
    assert on_mbs_coverage / total <= 0.05


def test_max_rate_compares_full_band_shannon_rates():
    # Directly below a MAP: 500 MHz at ~25 dB beats 10 MHz at ~60 dB -> the MAP.
    cfg = CFG.replace(**{"link.association_rule": "max_rate"})
    res = evaluate_snapshot([[50.0, 50.0, 30.0]], [[50.0, 50.0]], [1e9], cfg)
    rate_map = 500e6 * math.log2(1 + _lin(res.snr_db[0, 0]))
    rate_mbs = 10e6 * math.log2(1 + _lin(res.snr_db[0, 1]))
    assert rate_map > rate_mbs and res.serving[0] == 0
    # A weak enough MAP loses to the macro under max_rate (but not under coverage).
    weak = cfg.replace(**{"map_radio.tx_power_dbm": -40.0})
    res_w = evaluate_snapshot([[50.0, 50.0, 30.0]], [[50.0, 50.0]], [1e9], weak)
    rate_map = 500e6 * math.log2(1 + _lin(res_w.snr_db[0, 0]))
    rate_mbs = 10e6 * math.log2(1 + _lin(res_w.snr_db[0, 1]))
    assert rate_map < rate_mbs and res_w.serving[0] == MBS
    cov = CFG.replace(**{"map_radio.tx_power_dbm": -40.0})
    assert evaluate_snapshot([[50.0, 50.0, 30.0]], [[50.0, 50.0]], [1e9], cov).serving[0] == 0


def test_ties_break_towards_lower_index():
    cfg1 = CFG.replace(**{"map_radio.capacity_ues": 1})
    same = _ues((50.0, 50.0), (50.0, 50.0), (50.0, 50.0))
    res = evaluate_snapshot([[50.0, 50.0, 30.0]], same, np.full(3, 1e9), cfg1)
    assert res.serving.tolist() == [0, MBS, MBS]
    # Two identical MAPs: the lower MAP index first, then the next.
    twin = np.array([[50.0, 50.0, 30.0], [50.0, 50.0, 30.0]])
    res2 = evaluate_snapshot(twin, same, np.full(3, 1e9), cfg1)
    assert res2.serving.tolist() == [0, 1, MBS]
    res3 = evaluate_snapshot(twin, same[:1], [1e9], CFG)
    assert res3.serving.tolist() == [0]
    # deterministic: the same call gives the same answer
    again = evaluate_snapshot(twin, same, np.full(3, 1e9), cfg1)
    np.testing.assert_array_equal(again.serving, res2.serving)


def test_exact_snr_ties_at_a_capacity_cut_go_to_the_larger_demand_not_the_index():
    # issue 10: UEs at one position, different demands: the MAP (capacity 1) used to keep
    # the lowest index, so the sum-rate depended on the order of the UEs.
    cfg1 = CFG.replace(**{"map_radio.capacity_ues": 1})
    same = _ues((50.0, 50.0), (50.0, 50.0), (50.0, 50.0))
    demand = np.array([2e8, 3e9, 1e9])
    res = evaluate_snapshot([[50.0, 50.0, 30.0]], same, demand, cfg1)
    assert res.serving.tolist() == [MBS, 0, MBS]
    for perm in ([2, 1, 0], [1, 0, 2], [0, 2, 1]):
        res_p = evaluate_snapshot([[50.0, 50.0, 30.0]], same[perm], demand[perm], cfg1)
        assert res_p.serving.tolist() == res.serving[perm].tolist()
        assert res_p.sum_rate_bps == pytest.approx(res.sum_rate_bps, rel=1e-12)
    # equal SNR from different positions (mirror images under the MAP), equal demands:
    # the larger x keeps the MAP, whatever the order
    mirror = _ues((45.0, 50.0), (55.0, 50.0))
    for order in ([0, 1], [1, 0]):
        res_m = evaluate_snapshot([[50.0, 50.0, 30.0]], mirror[order], [1e9, 1e9], cfg1)
        assert res_m.snr_db[0, 0] == res_m.snr_db[1, 0]
        assert res_m.serving[order.index(1)] == 0 and res_m.serving[order.index(0)] == MBS


def test_associate_without_tie_keys_breaks_ties_by_index():
    model = NetworkModel(CFG.replace(**{"map_radio.capacity_ues": 2}))
    snr_map = np.full((1, 4, 1), 100.0)
    snr_mbs = np.ones((1, 4))
    inside = np.ones((1, 4, 1), bool)
    assert model.associate(snr_map, snr_mbs, inside, None).tolist() == [[0, 0, MBS, MBS]]
    keys = (np.array([[1.0, 1.0, 5.0, 5.0]]), np.array([[0.0, 1.0, 0.0, 1.0]]))
    # larger first key wins; among equal first keys the larger second key
    assert model.associate(snr_map, snr_mbs, inside, None, keys).tolist() == [[MBS, MBS, 0, 0]]
    keys = (np.array([[5.0, 1.0, 5.0, 1.0]]),)  # a (1, K) key broadcasts; rest by index
    snr_map[0, 1, 0] = 200.0  # a strictly better UE is kept before any tie
    out = model.associate(snr_map, snr_mbs, inside, None, keys)
    assert out.tolist() == [[0, 0, MBS, MBS]]


_SITES = st.lists(
    st.tuples(st.sampled_from([20.0, 45.0, 50.0, 55.0, 120.0]), st.sampled_from([50.0, 80.0])),
    min_size=1,
    max_size=4,
)


@settings(max_examples=150, derandomize=True, database=None, deadline=None)
@given(
    sites=_SITES,
    picks=st.lists(st.integers(0, 3), min_size=1, max_size=16),
    demand_levels=st.lists(st.sampled_from([0.0, 2e8, 1e9, 3e9]), min_size=16, max_size=16),
    n_maps=st.integers(1, 3),
    capacity=st.integers(1, 4),
    rule=st.sampled_from(["coverage_max_snr", "max_snr", "max_rate"]),
    perm_seed=st.integers(0, 2**32 - 1),
)
def test_permuting_the_ues_permutes_serving_and_keeps_the_sum_rate(
    sites, picks, demand_levels, n_maps, capacity, rule, perm_seed
):
    cfg = CFG.replace(**{"map_radio.capacity_ues": capacity, "link.association_rule": rule})
    model = NetworkModel(cfg)
    k = len(picks)
    ues = np.array([[*sites[p % len(sites)], UE_H] for p in picks])  # many exact ties
    demand = np.array(demand_levels[:k])
    maps = np.array([[50.0, 50.0, 30.0], [50.0, 80.0, 25.0], [120.0, 50.0, 40.0]])[:n_maps]
    perm = np.random.default_rng(perm_seed).permutation(k)
    # one batch: an untied scenario first (so the tied ones are a subset of the live
    # scenarios), then the snapshot, then its permutation
    free = np.column_stack([np.linspace(0.0, 200.0, k), np.linspace(200.0, 0.0, k), [UE_H] * k])
    ue_b = np.stack([free, ues, ues[perm]])
    dem_b = np.stack([demand, demand, demand[perm]])
    state = model.evaluate(np.broadcast_to(maps, (3, n_maps, 3)), ue_b, dem_b)
    serving, served = state.serving[1], state.served_bps[1]
    serving_p, served_p = state.serving[2], state.served_bps[2]
    assert state.sum_rate_bps[2] == pytest.approx(state.sum_rate_bps[1], rel=1e-12, abs=1e-6)

    # UEs that differ in position or demand are told apart: row j of the permuted
    # snapshot is UE perm[j]; identical UEs may swap, so compare them as multisets
    def rows(pos, dem, srv, rate):
        cols = (map(tuple, pos.tolist()), dem.tolist(), srv.tolist(), rate.tolist())
        return sorted(zip(*cols, strict=True))

    assert rows(ues[perm], demand[perm], serving_p, served_p) == rows(
        ues[perm], demand[perm], serving[perm], served[perm]
    )


# ---------------------------------------------------------------------------
# SINR, interference, bandwidth modes, served rate, load
# ---------------------------------------------------------------------------


def test_idle_map_does_not_interfere_unless_configured():
    maps = np.array([[50.0, 50.0, 30.0], [150.0, 150.0, 30.0]])
    ue = _ues((52.0, 49.0))
    res = evaluate_snapshot(maps, ue, [1e9], CFG)
    assert res.serving.tolist() == [0]
    _, snr0 = _hand_map_link(maps[0], ue[0])
    _, inr1 = _hand_map_link(maps[1], ue[0])  # side lobe: outside MAP1's aperture
    assert res.sinr_db[0] == pytest.approx(snr0, abs=1e-9)
    idle = CFG.replace(**{"link.interference_from_idle_maps": True})
    res_idle = evaluate_snapshot(maps, ue, [1e9], idle)
    expected = 10 * math.log10(_lin(snr0) / (_lin(inr1) + 1.0))
    assert res_idle.sinr_db[0] == pytest.approx(expected, abs=1e-9)
    assert res_idle.sinr_db[0] < res.sinr_db[0]


def test_active_maps_interfere_weighted_by_their_antenna_gain():
    # MAP1 serves UE1 and its aperture also covers UE0 (main lobe towards UE0);
    # MAP2 serves UE2 and reaches UE0 through its side lobe only.
    maps = np.array([[50.0, 50.0, 30.0], [62.0, 50.0, 30.0], [150.0, 150.0, 30.0]])
    ues = _ues((50.0, 50.0), (64.0, 50.0), (150.0, 152.0))
    res = evaluate_snapshot(maps, ues, np.full(3, 1e9), CFG)
    assert res.serving.tolist() == [0, 1, 2]
    inside = _inside(maps, ues)
    assert inside[0, 1] and not inside[0, 2]
    for sidelobe in (-10.0, -30.0):
        cfg = CFG.replace(**{"map_radio.sidelobe_gain_dbi": sidelobe})
        res = evaluate_snapshot(maps, ues, np.full(3, 1e9), cfg)
        for j in range(3):
            links = [_hand_map_link(maps[i], ues[j], side_dbi=sidelobe)[1] for i in range(3)]
            interference = sum(_lin(links[i]) for i in range(3) if i != j)
            expected = 10 * math.log10(_lin(links[j]) / (interference + 1.0))
            assert res.sinr_db[j] == pytest.approx(expected, abs=1e-9)
            rate = 500e6 * math.log2(1 + 10 ** (expected / 10))
            assert res.rate_bps[j] == pytest.approx(rate, rel=1e-10)


def test_mbs_ues_see_no_map_interference():
    maps = np.array([[50.0, 50.0, 30.0]])
    ues = _ues((50.0, 50.0), (170.0, 170.0))
    res = evaluate_snapshot(maps, ues, [1e9, 1e9], CFG)
    assert res.serving.tolist() == [0, MBS]
    assert res.sinr_db[1] == pytest.approx(_hand_mbs_link(ues[1])[1], abs=1e-9)


@pytest.mark.parametrize("xi", [0.0, 0.1, 0.5, 1.0])
def test_intra_cell_interference_factor_in_full_mode(xi):
    cfg = CFG.replace(**{"link.intra_cell_interference_factor": xi})
    maps = np.array([[50.0, 50.0, 30.0]])
    ues = _ues((50.0, 50.0), (55.0, 50.0), (50.0, 58.0), (180.0, 20.0), (20.0, 180.0))
    res = evaluate_snapshot(maps, ues, np.full(5, 1e12), cfg)
    assert res.serving.tolist() == [0, 0, 0, MBS, MBS]
    for j in range(5):
        on_map = j < 3
        snr = _hand_map_link(maps[0], ues[j])[1] if on_map else _hand_mbs_link(ues[j])[1]
        n_cell = 3 if on_map else 2
        s = _lin(snr)
        sinr = s / (xi * (n_cell - 1) * s + 1.0)  # I_intra = xi (n - 1) S
        assert res.sinr_db[j] == pytest.approx(10 * math.log10(sinr), abs=1e-9)
        band = 500e6 if on_map else 10e6
        assert res.rate_bps[j] == pytest.approx(band * math.log2(1 + sinr), rel=1e-10)


def test_shared_mode_splits_the_band_by_the_ap_ue_count():
    maps = np.array([[50.0, 50.0, 30.0], [150.0, 150.0, 30.0]])
    ues = _ues(
        (50.0, 50.0), (55.0, 50.0), (50.0, 58.0), (150.0, 150.0), (180.0, 20.0), (20.0, 180.0)
    )
    for xi in (0.0, 0.7):  # xi only acts in full mode
        cfg = CFG.replace(
            **{"link.bandwidth_mode": "shared", "link.intra_cell_interference_factor": xi}
        )
        res = evaluate_snapshot(maps, ues, np.full(6, 1e12), cfg)
        assert res.serving.tolist() == [0, 0, 0, 1, MBS, MBS]
        counts = {0: 3, 1: 1, MBS: 2}
        for j in range(6):
            i = int(res.serving[j])
            if i == MBS:
                sinr = _lin(_hand_mbs_link(ues[j])[1])
                band = 10e6
            else:
                links = [_hand_map_link(maps[q], ues[j])[1] for q in range(2)]
                sinr = _lin(links[i]) / (_lin(links[1 - i]) + 1.0)
                band = 500e6
            assert res.sinr_db[j] == pytest.approx(10 * math.log10(sinr), abs=1e-9)
            expected = band / counts[i] * math.log2(1 + sinr)
            assert res.rate_bps[j] == pytest.approx(expected, rel=1e-10)


def test_served_is_min_of_demand_and_rate_and_sum_rate_and_load():
    maps = np.array([[50.0, 50.0, 30.0], [150.0, 150.0, 30.0]])
    ues = _ues((50.0, 50.0), (55.0, 50.0), (150.0, 150.0), (180.0, 20.0))
    demand = np.array([1e3, 1e12, 2e9, 0.0])
    res = evaluate_snapshot(maps, ues, demand, CFG)
    np.testing.assert_array_equal(res.served_bps, np.minimum(demand, res.rate_bps))
    assert res.served_bps[0] == 1e3 and res.served_bps[1] == res.rate_bps[1]
    assert res.served_bps[3] == 0.0 and res.rate_bps[3] > 0
    assert res.sum_rate_bps == pytest.approx(res.served_bps.sum(), rel=1e-12)
    np.testing.assert_allclose(res.load, [2 / 4, 1 / 4])


# ---------------------------------------------------------------------------
# degenerate geometry: finite numbers
# ---------------------------------------------------------------------------


def _assert_finite(res):
    for arr in (res.sinr_db, res.rate_bps, res.served_bps, res.load, res.snr_db):
        assert np.all(np.isfinite(arr))
    assert math.isfinite(res.sum_rate_bps)


def test_ue_straight_below_a_map():
    res = evaluate_snapshot([[50.0, 50.0, 10.0]], [[50.0, 50.0]], [1e9], CFG)
    _assert_finite(res)
    assert res.serving[0] == 0
    assert res.snr_db[0, 0] == pytest.approx(_hand_map_link((50, 50, 10), (50, 50, UE_H))[1])


def test_maps_on_the_zone_boundary():
    maps = np.array([[0.0, 0.0, 10.0], [200.0, 200.0, 120.0], [0.0, 200.0, 120.0]])
    ues = _ues((0.0, 0.0), (200.0, 200.0), (100.0, 100.0), (0.0, 200.0))
    res = evaluate_snapshot(maps, ues, np.full(4, 1e9), CFG)
    _assert_finite(res)
    assert res.serving[0] == 0 and res.serving[1] == 1


def test_map_serving_zero_ues():
    maps = np.array([[50.0, 50.0, 30.0], [190.0, 10.0, 10.0]])
    ues = _ues((50.0, 50.0), (60.0, 60.0))
    res = evaluate_snapshot(maps, ues, [1e9, 1e9], CFG)
    _assert_finite(res)
    assert res.load[1] == 0.0 and not np.any(res.serving == 1)


def test_map_at_the_minimal_distance_floor():
    # 0.5 m above the UE with a 1 m floor, and 3 m above with a 5 m floor: the loss is
    # that of the floor distance, straight overhead (main lobe, p(90 deg)).
    res = evaluate_snapshot([[50.0, 50.0, 2.0]], [[50.0, 50.0]], [1e9], CFG)
    _assert_finite(res)
    assert res.snr_db[0, 0] == pytest.approx(
        _hand_map_link((50.0, 50.0, 2.0), (50.0, 50.0, UE_H), min_d=1.0)[1], abs=1e-9
    )
    expected_at_1m = _hand_map_link((50.0, 50.0, 1.0 + UE_H), (50.0, 50.0, UE_H))[1]
    assert res.snr_db[0, 0] == pytest.approx(expected_at_1m, abs=1e-9)
    floor5 = CFG.replace(**{"link.min_distance_m": 5.0})
    res5 = evaluate_snapshot([[50.0, 50.0, 4.5]], [[50.0, 50.0]], [1e9], floor5)
    expected_at_5m = _hand_map_link((50.0, 50.0, 5.0 + UE_H), (50.0, 50.0, UE_H))[1]
    assert res5.snr_db[0, 0] == pytest.approx(expected_at_5m, abs=1e-9)


def test_ue_at_the_mbs_foot():
    res = evaluate_snapshot([[20.0, 20.0, 30.0]], [[100.0, 100.0]], [1e9], CFG)
    _assert_finite(res)
    assert res.snr_db[0, 1] == pytest.approx(_hand_mbs_link((100.0, 100.0, UE_H))[1], abs=1e-9)


def test_zero_ues():
    res = evaluate_snapshot([[50.0, 50.0, 30.0], [90.0, 90.0, 40.0]], np.zeros((0, 3)), [], CFG)
    assert res.serving.shape == (0,) and res.rate_bps.shape == (0,)
    assert res.snr_db.shape == (0, 3)
    assert res.sum_rate_bps == 0.0
    np.testing.assert_array_equal(res.load, [0.0, 0.0])
    res_r = evaluate_snapshot(
        [[50.0, 50.0, 30.0]], np.zeros((0, 2)), [], CFG, rng=np.random.default_rng(0)
    )
    assert res_r.sum_rate_bps == 0.0 and res_r.load.tolist() == [0.0]


# ---------------------------------------------------------------------------
# bad inputs: ValueError naming the field
# ---------------------------------------------------------------------------

GOOD_MAPS = [[50.0, 50.0, 30.0]]
GOOD_UES = [[50.0, 50.0], [60.0, 60.0]]
GOOD_D = [1e9, 1e9]


@pytest.mark.parametrize(
    ("args", "kwargs", "field"),
    [
        (([[50.0, 50.0]], GOOD_UES, GOOD_D), {}, "map_positions_m"),
        (([50.0, 50.0, 30.0], GOOD_UES, GOOD_D), {}, "map_positions_m"),
        ((np.zeros((1, 1, 3)) + 30, GOOD_UES, GOOD_D), {}, "map_positions_m"),
        ((np.zeros((0, 3)), GOOD_UES, GOOD_D), {}, "map_positions_m"),
        (([[50.0, math.nan, 30.0]], GOOD_UES, GOOD_D), {}, "map_positions_m"),
        (([[50.0, 50.0, math.inf]], GOOD_UES, GOOD_D), {}, "map_positions_m"),
        ((GOOD_MAPS, [[50.0, 50.0, 1.5, 0.0]], [1e9]), {}, "ue_positions_m"),
        ((GOOD_MAPS, [50.0, 50.0], [1e9]), {}, "ue_positions_m"),
        ((GOOD_MAPS, [[50.0, -math.inf]], [1e9]), {}, "ue_positions_m"),
        ((GOOD_MAPS, [[math.nan, 50.0, 1.5]], [1e9]), {}, "ue_positions_m"),
        ((GOOD_MAPS, [["a", "b"]], [1e9]), {}, "ue_positions_m"),
        ((GOOD_MAPS, [[50.0, 50.0, 40.0]], [1e9]), {}, "map_positions_m"),  # UE above MAP
        ((GOOD_MAPS, GOOD_UES, [1e9, -1.0]), {}, "demands_bps"),
        ((GOOD_MAPS, GOOD_UES, [1e9]), {}, "demands_bps"),
        ((GOOD_MAPS, GOOD_UES, [1e9, 1e9, 1e9]), {}, "demands_bps"),
        ((GOOD_MAPS, GOOD_UES, [[1e9, 1e9]]), {}, "demands_bps"),
        ((GOOD_MAPS, GOOD_UES, [1e9, math.nan]), {}, "demands_bps"),
        ((GOOD_MAPS, GOOD_UES, [1e9, math.inf]), {}, "demands_bps"),
        ((GOOD_MAPS, GOOD_UES, GOOD_D), {"rng": 0}, "rng"),
        ((GOOD_MAPS, GOOD_UES, GOOD_D), {"rng": np.random.RandomState(0)}, "rng"),
        ((GOOD_MAPS, GOOD_UES, GOOD_D), {"config": {"n_maps": 3}}, "config"),
        ((GOOD_MAPS, GOOD_UES, GOOD_D), {"config": "paper"}, "config"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_field(args, kwargs, field):
    with pytest.raises(ValueError, match=field):
        evaluate_snapshot(*args, **kwargs)


def test_network_model_refuses_non_config():
    with pytest.raises(ValueError, match="config"):
        NetworkModel({"n_maps": 3})  # type: ignore[arg-type]


def test_two_column_ue_positions_sit_at_ue_height():
    a = evaluate_snapshot(GOOD_MAPS, GOOD_UES, GOOD_D, CFG)
    b = evaluate_snapshot(GOOD_MAPS, [[50.0, 50.0, UE_H], [60.0, 60.0, UE_H]], GOOD_D, CFG)
    np.testing.assert_array_equal(a.snr_db, b.snr_db)
    np.testing.assert_array_equal(a.serving, b.serving)


# ---------------------------------------------------------------------------
# batched model, UE mask, channel draws
# ---------------------------------------------------------------------------


def test_batched_evaluate_equals_per_scenario_snapshots():
    rng = np.random.default_rng(11)
    cfg = CFG.replace(**{"map_radio.capacity_ues": 3})
    b, m, k = 5, 3, 12
    maps = np.stack([_random_instance(rng)[0][:1].repeat(m, 0) for _ in range(b)])
    maps[..., :2] = rng.uniform(0, 200, (b, m, 2))
    ues = np.concatenate([rng.uniform(0, 200, (b, k, 2)), np.full((b, k, 1), UE_H)], axis=2)
    demand = rng.uniform(0, 3e9, (b, k))
    state = NetworkModel(cfg).evaluate(maps, ues, demand)
    for i in range(b):
        res = evaluate_snapshot(maps[i], ues[i], demand[i], cfg)
        np.testing.assert_array_equal(state.serving[i], res.serving)
        np.testing.assert_allclose(state.rate_bps[i], res.rate_bps, rtol=1e-12)
        np.testing.assert_allclose(state.sum_rate_bps[i], res.sum_rate_bps, rtol=1e-12)
        np.testing.assert_allclose(state.load[i], res.load, rtol=1e-12)
        counts = np.bincount(res.serving + 1, minlength=m + 1)  # MBS first here
        np.testing.assert_array_equal(state.n_served[i], np.r_[counts[1:], counts[0]])
        np.testing.assert_array_equal(state.in_aperture[i], _inside(maps[i], ues[i]))


def test_inactive_ues_take_no_room_and_count_for_nothing():
    rng = np.random.default_rng(5)
    cfg = CFG.replace(**{"map_radio.capacity_ues": 2})
    maps = np.array([[[50.0, 50.0, 30.0], [140.0, 60.0, 40.0]]])
    xy = np.vstack([rng.normal(50, 8, (6, 2)), rng.normal(140, 10, (4, 2))])
    ues = np.column_stack([xy, np.full(10, UE_H)])[None]
    demand = np.full((1, 10), 1e9)
    mask = np.ones((1, 10), bool)
    mask[0, [0, 2, 7]] = False
    state = NetworkModel(cfg).evaluate(maps, ues, demand, ue_mask=mask)
    assert np.all(state.serving[0, ~mask[0]] == INACTIVE)
    assert np.all(state.rate_bps[0, ~mask[0]] == 0) and np.all(state.served_bps[0, ~mask[0]] == 0)
    assert np.all(np.isneginf(state.sinr_db[0, ~mask[0]]))
    active = evaluate_snapshot(maps[0], ues[0, mask[0]], demand[0, mask[0]], cfg)
    np.testing.assert_array_equal(state.serving[0, mask[0]], active.serving)
    np.testing.assert_allclose(state.rate_bps[0, mask[0]], active.rate_bps, rtol=1e-12)
    np.testing.assert_allclose(state.sum_rate_bps[0], active.sum_rate_bps, rtol=1e-12)
    np.testing.assert_allclose(state.load[0], active.load, rtol=1e-12)


def _geometry():
    maps = np.array([[50.0, 50.0, 30.0], [120.0, 60.0, 45.0]])
    ues = np.array([[55.0, 48.0, UE_H], [118.0, 75.0, UE_H], [180.0, 180.0, UE_H]])
    return maps, ues, np.full(3, 1e9)


def _batched(cfg, maps, ues, demand, n, seed):
    """The same geometry n times, each with its own channel draw (one seeded generator)."""
    k, m = len(ues), len(maps)
    draws = draw_channel(np.random.default_rng(seed), n, k, m, cfg)
    return NetworkModel(cfg).evaluate(
        np.broadcast_to(maps, (n, m, 3)).copy(),
        np.broadcast_to(ues, (n, k, 3)).copy(),
        np.broadcast_to(demand, (n, k)).copy(),
        draws=draws,
    )


def _theta_p(maps, ues):
    delta = maps[None, :, :] - ues[:, None, :]
    theta = np.degrees(np.arctan2(delta[..., 2], np.hypot(delta[..., 0], delta[..., 1])))
    return theta, 1.0 / (1.0 + 9.61 * np.exp(-0.16 * (theta - 9.61)))


# Only shadowing random: no fading, mean LoS state.
SHADOW_ONLY = CFG.replace(**{"link.fading": False})
N_DRAWS = 4000  # the standard error of a standard deviation is then 1.1 %


def test_elevation_dependent_shadowing_statistics():
    # Eq. (2) with independent chi_LoS ~ N(0, sigma_LoS(theta)^2), chi_NLoS ~ N(0,
    # sigma_NLoS(theta)^2): the loss is Gaussian about the mean loss with std
    # sqrt((p sigma_LoS)^2 + ((1 - p) sigma_NLoS)^2); the sigmas from Table I's pairs.
    maps, ues, demand = _geometry()
    state = _batched(SHADOW_ONLY, maps, ues, demand, N_DRAWS, seed=1)
    mean = evaluate_snapshot(maps, ues, demand, CFG).snr_db
    theta, p = _theta_p(maps, ues)
    sig_los = 10.37 * np.exp(-0.05 * theta)
    sig_nlos = 35.85 * np.exp(-0.04 * theta)
    expected_std = np.sqrt((p * sig_los) ** 2 + ((1 - p) * sig_nlos) ** 2)
    shift = state.snr_db[:, :, :2] - mean[None, :, :2]
    np.testing.assert_allclose(shift.std(axis=0), expected_std, rtol=0.05)
    assert np.all(np.abs(shift.mean(axis=0)) < 4 * expected_std / np.sqrt(N_DRAWS))
    # MBS: constant sigma = sqrt(3) dB (Table I 'variance 3 dB').
    mbs_shift = state.snr_db[:, :, 2] - mean[None, :, 2]
    np.testing.assert_allclose(mbs_shift.std(axis=0), math.sqrt(3.0), rtol=0.05)


def test_constant_shadowing_statistics():
    cfg = SHADOW_ONLY.replace(**{"map_radio.shadowing_mode": "constant"})
    maps, ues, demand = _geometry()
    state = _batched(cfg, maps, ues, demand, N_DRAWS, seed=2)
    mean = evaluate_snapshot(maps, ues, demand, CFG).snr_db
    _, p = _theta_p(maps, ues)
    expected_std = math.sqrt(12.0) * np.sqrt(p**2 + (1 - p) ** 2)
    shift = state.snr_db[:, :, :2] - mean[None, :, :2]
    np.testing.assert_allclose(shift.std(axis=0), expected_std, rtol=0.05)


def test_no_shadowing_and_no_fading_is_the_mean_channel():
    cfg = CFG.replace(
        **{"link.fading": False, "map_radio.shadowing_mode": "none", "mbs.shadowing_std_db": 0.0}
    )
    maps, ues, demand = _geometry()
    a = evaluate_snapshot(maps, ues, demand, cfg, rng=np.random.default_rng(1))
    b = evaluate_snapshot(maps, ues, demand, cfg)
    np.testing.assert_allclose(a.snr_db, b.snr_db, rtol=1e-12)
    np.testing.assert_allclose(a.sinr_db, b.sinr_db, rtol=1e-12)


def test_random_los_state_picks_one_row_with_probability_p():
    cfg = CFG.replace(
        **{
            "link.fading": False,
            "link.los_mode": "random",
            "map_radio.shadowing_mode": "none",
            "mbs.shadowing_std_db": 0.0,
        }
    )
    maps, ues, demand = _geometry()
    state = _batched(cfg, maps, ues, demand, N_DRAWS, seed=3)
    mean = evaluate_snapshot(maps, ues, demand, CFG).snr_db
    _, p = _theta_p(maps, ues)
    mean_excess = p * 1.0 + (1 - p) * 20.0
    snr_los = mean[:, :2] + mean_excess - 1.0  # excess eta_LoS = 1 dB
    snr_nlos = mean[:, :2] + mean_excess - 20.0  # excess eta_NLoS = 20 dB
    got = state.snr_db[:, :, :2]
    is_los = np.isclose(got, snr_los[None], atol=1e-9)
    is_nlos = np.isclose(got, snr_nlos[None], atol=1e-9)
    assert np.all(is_los ^ is_nlos)
    np.testing.assert_allclose(is_los.mean(axis=0), p, atol=0.03)  # about 4 standard errors
    # MBS: the LoS or the NLoS ABG row, LoS with the TR 38.901 probability
    for j in range(3):
        d2 = math.hypot(ues[j, 0] - 100.0, ues[j, 1] - 100.0)
        d3 = math.dist(ues[j], (100.0, 100.0, 25.0))
        p_umi = 1.0 if d2 <= 18 else 18 / d2 + math.exp(-d2 / 36) * (1 - 18 / d2)
        los = 60.0 - (20 * math.log10(d3) + 31.4 + 21 * math.log10(2.0)) - _noise_dbm(10e6)
        nlos = 60.0 - (35 * math.log10(d3) + 24.4 + 19 * math.log10(2.0)) - _noise_dbm(10e6)
        col = state.snr_db[:, j, 2]
        hit_los = np.isclose(col, los, atol=1e-9)
        assert np.all(hit_los | np.isclose(col, nlos, atol=1e-9))
        assert hit_los.mean() == pytest.approx(p_umi, abs=0.03)


@pytest.mark.parametrize("m_param", [1.0, 2.0])
def test_nakagami_fading_scales_the_serving_link(m_param):
    # Fading only: the large-scale SNR is the mean channel's; a UE whose AP has no
    # interferer sees SINR = SNR x g with g ~ Gamma(m, 1/m) (mean 1, variance 1/m).
    cfg = CFG.replace(
        **{
            "link.nakagami_m": m_param,
            "map_radio.shadowing_mode": "none",
            "mbs.shadowing_std_db": 0.0,
        }
    )
    maps = np.array([[50.0, 50.0, 30.0]])
    ues = np.array([[52.0, 50.0, UE_H], [170.0, 170.0, UE_H]])
    demand = np.full(2, 1e9)
    state = _batched(cfg, maps, ues, demand, N_DRAWS, seed=4)
    mean = evaluate_snapshot(maps, ues, demand, CFG)
    np.testing.assert_allclose(state.snr_db, np.broadcast_to(mean.snr_db, state.snr_db.shape))
    assert np.all(state.serving == [0, MBS])
    gain = _lin(state.sinr_db - mean.sinr_db[None])
    np.testing.assert_allclose(gain.mean(axis=0), 1.0, atol=0.05)
    np.testing.assert_allclose(gain.var(axis=0), 1.0 / m_param, rtol=0.12)


def test_association_uses_fading_only_when_configured():
    # UE0 midway between two MAPs whose apertures both cover it; UE1/UE2 give both
    # MAPs a user, so the fading changes which MAP serves UE0 only when association
    # looks at the instantaneous SNR.
    cfg = CFG.replace(**{"map_radio.shadowing_mode": "none", "mbs.shadowing_std_db": 0.0})
    maps = np.array([[50.0, 50.0, 30.0], [60.0, 50.0, 30.0]])
    ues = np.array([[54.9, 50.0, UE_H], [45.0, 50.0, UE_H], [65.0, 50.0, UE_H]])
    demand = np.full(3, 1e9)
    large_scale = evaluate_snapshot(maps, ues, demand, cfg)
    assert large_scale.serving.tolist() == [0, 0, 1]
    fixed = _batched(cfg, maps, ues, demand, 500, seed=5)
    assert np.all(fixed.serving[:, 0] == 0)
    inst_cfg = cfg.replace(**{"link.association_uses_fading": True})
    inst = _batched(inst_cfg, maps, ues, demand, 500, seed=5)
    # Rayleigh on two nearly equal links: MAP1 wins about half of the draws.
    assert 0.3 < float(np.mean(inst.serving[:, 0] == 1)) < 0.7


def test_draw_channel_is_reproducible():
    cfg = CFG.replace(**{"link.los_mode": "random"})
    a = draw_channel(np.random.default_rng(0), 4, 6, 3, cfg)
    b = draw_channel(np.random.default_rng(0), 4, 6, 3, cfg)
    assert isinstance(a, ChannelDraws) and a is not b
    names = ("shadow_map", "shadow_mbs", "fading_map", "fading_mbs")
    names += ("los_uniform_map", "los_uniform_mbs")
    other = draw_channel(np.random.default_rng(1), 4, 6, 3, cfg)
    for name in names:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert not np.array_equal(getattr(a, name), getattr(other, name)), name
    assert a.fading_map.shape == (4, 6, 3) and a.fading_mbs.shape == (4, 6)
    off = CFG.replace(**{"link.fading": False})
    assert draw_channel(np.random.default_rng(0), 4, 6, 3, off).fading_map is None


def test_snapshot_rng_is_reproducible_and_random():
    maps, ues, demand = _geometry()
    a = evaluate_snapshot(maps, ues, demand, CFG, rng=np.random.default_rng(42))
    b = evaluate_snapshot(maps, ues, demand, CFG, rng=np.random.default_rng(42))
    c = evaluate_snapshot(maps, ues, demand, CFG, rng=np.random.default_rng(43))
    mean = evaluate_snapshot(maps, ues, demand, CFG)
    np.testing.assert_array_equal(a.sinr_db, b.sinr_db)
    assert not np.allclose(a.sinr_db, c.sinr_db)
    assert not np.allclose(a.sinr_db, mean.sinr_db)


# ---------------------------------------------------------------------------
# The association against round-by-round deferred acceptance; chunked link budgets
# ---------------------------------------------------------------------------
def _deferred_acceptance(snr, pref, allowed, capacity, tie_keys):
    """Textbook deferred acceptance, one scenario (K, M), written from the definition: each
    round every UE proposes to its best allowed MAP by ``pref`` (ties: lower MAP index);
    a MAP keeps its ``capacity`` best proposers by SNR, then ``tie_keys`` larger first,
    then the lower UE index, and rejects the rest."""
    k, m = snr.shape
    allowed = allowed.copy()
    while True:
        choice = [
            max((j for j in range(m) if allowed[u, j]), key=lambda j: (pref[u, j], -j))
            if allowed[u].any()
            else None
            for u in range(k)
        ]
        rejected = False
        for j in range(m):
            props = [u for u in range(k) if choice[u] == j]
            ranked = sorted(props, key=lambda u: (-snr[u, j], *(-key[u] for key in tie_keys), u))
            for u in ranked[capacity:]:
                allowed[u, j] = False
                rejected = True
        if not rejected:
            return [MBS if c is None else c for c in choice]


@pytest.mark.parametrize("with_keys", [True, False])
@pytest.mark.parametrize("rule", ["coverage_max_snr", "max_snr", "max_rate"])
def test_associate_is_deferred_acceptance_with_many_ties(rule, with_keys):
    rng = np.random.default_rng(17)
    for trial in range(60):
        b, k, m = int(rng.integers(1, 4)), int(rng.integers(0, 40)), int(rng.integers(0, 6))
        capacity = int(rng.integers(1, 5))
        model = NetworkModel(
            CFG.replace(**{"map_radio.capacity_ues": capacity, "link.association_rule": rule})
        )
        levels = int(rng.integers(2, 12))
        if trial % 2:  # few distinct SNRs: ties on both sides
            snr_map = rng.integers(0, levels, (b, k, m)) * 3.0 + 0.5
        else:
            snr_map = rng.random((b, k, m)) * 100.0
        snr_mbs = rng.random((b, k)) * 50.0
        inside = rng.random((b, k, m)) < 0.7
        mask = rng.random((b, k)) < 0.9
        keys = (rng.integers(0, 3, (b, k)) * 1.0, rng.integers(0, 2, (b, k)) * 1.0)
        if not with_keys:  # every tie at a capacity cut to the lower UE index
            keys = ()
        got = model.associate(snr_map, snr_mbs, inside, mask, keys or None)
        for s in range(b):
            if rule == "coverage_max_snr":
                allowed, pref = inside[s].copy(), snr_map[s]
            else:
                allowed, pref = np.ones((k, m), bool), snr_map[s]
                if rule == "max_rate":
                    pref = 5e8 * np.log2(1.0 + snr_map[s])
                    allowed &= pref > 1e7 * np.log2(1.0 + snr_mbs[s])[:, None]
                else:
                    allowed &= pref > snr_mbs[s][:, None]
            allowed &= mask[s][:, None]
            want = _deferred_acceptance(
                snr_map[s], pref, allowed, capacity, [key[s] for key in keys]
            )
            want = np.where(mask[s], want, INACTIVE)
            np.testing.assert_array_equal(got[s], want)


def test_link_budgets_in_chunks_equal_one_chunk(monkeypatch):
    import mapopt.network as network

    cfg = CFG.replace(n_maps=4, n_ues=30)
    model = NetworkModel(cfg)
    rng = np.random.default_rng(3)
    b = 7
    maps = np.column_stack([rng.uniform(0, 200, (b * 4, 2)), rng.uniform(20, 60, b * 4)]).reshape(
        b, 4, 3
    )
    ues = np.column_stack([rng.uniform(0, 200, (b * 30, 2)), np.full(b * 30, UE_H)])
    ues = ues.reshape(b, 30, 3)
    demand = rng.uniform(1e8, 1e9, (b, 30))
    draws = draw_channel(np.random.default_rng(4), b, 30, 4, cfg)
    whole = model.evaluate(maps, ues, demand, None, draws)
    monkeypatch.setattr(network, "_CHUNK_LINKS", 3 * 30 * 4)  # chunks of 3 scenarios
    parts = model.evaluate(maps, ues, demand, None, draws)
    for field in ("serving", "snr", "sinr_db", "rate_bps", "sum_rate_bps", "in_aperture"):
        np.testing.assert_array_equal(getattr(parts, field), getattr(whole, field))
