"""UE scenario (deployment, mobility, arrivals, traffic), kinematics and clustering targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from threadpoolctl import threadpool_limits  # a scikit-learn dependency

from mapopt import ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.kinematics import (
    ACTION_NAMES,
    action_displacements,
    apply_moves,
    lattice_axes,
    random_deployment,
)
from mapopt.scenario import deploy_ues, draw_demands, step_ues
from mapopt.targets import (
    assign_targets,
    centroid_targets,
    cluster_ues,
    inertia,
    kmeans_batched,
    kmeans_sklearn,
    lloyd,
    restarts_for,
    warm_targets,
)

CFG = ScenarioConfig()
UE_H = CFG.link.ue_height_m


# ---------------------------------------------------------------------------
# deployment
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("split", ["even", "random"])
def test_deploy_ues_inside_area_and_cluster_discs(split):
    cfg = CFG.replace(**{"mobility.cluster_split": split})
    pop = deploy_ues(np.random.default_rng(0), 300, cfg)
    pos = pop.positions_m(UE_H)
    assert pos.shape == (300, 25, 3)
    assert np.all(pos[..., 2] == UE_H)
    assert np.all((pos[..., :2] >= 0) & (pos[..., :2] <= 200))
    r = cfg.cluster_radius_m
    assert pop.centres_m.shape == (300, 3, 2)
    assert np.all((pop.centres_m >= r) & (pop.centres_m <= 200 - r))
    centre = np.take_along_axis(pop.centres_m, pop.cluster[..., None], axis=1)
    dist = np.linalg.norm(pos[..., :2] - centre, axis=-1)
    assert np.all(dist <= r * (1 + 1e-12))
    assert np.all(pop.active.sum(axis=1) == 25)
    assert np.all((pop.cluster >= 0) & (pop.cluster < 3))
    if split == "even":  # 25 UEs over 3 clusters as equal as possible: 9, 8, 8
        counts = np.sort([np.bincount(row, minlength=3) for row in pop.cluster], axis=1)
        assert np.all(counts == [8, 8, 9])
    # uniform in the disc: E[rho] = 2 r / 3, E[rho^2] = r^2 / 2
    assert dist.mean() == pytest.approx(2 * r / 3, abs=0.3)
    assert (dist**2).mean() == pytest.approx(r**2 / 2, rel=0.02)


def test_deploy_ues_with_room_for_joins_and_more_clusters():
    cfg = CFG.replace(n_clusters=5, **{"mobility.max_ues": 40})
    pop = deploy_ues(np.random.default_rng(1), 4, cfg)
    assert pop.positions_m(UE_H).shape == (4, 40, 3)
    assert np.all(pop.active[:, :25]) and not np.any(pop.active[:, 25:])
    assert pop.centres_m.shape == (4, 5, 2) and pop.cluster.max() == 4


def test_deploy_is_reproducible():
    a = deploy_ues(np.random.default_rng(9), 3, CFG)
    b = deploy_ues(np.random.default_rng(9), 3, CFG)
    np.testing.assert_array_equal(a.positions_m(UE_H), b.positions_m(UE_H))


# ---------------------------------------------------------------------------
# group random waypoint mobility
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(("speed", "slot"), [(0.8, 1.0), (3.0, 2.0), (40.0, 1.0)])
def test_group_random_waypoint_moves_centres_by_speed_times_slot(speed, slot):
    cfg = CFG.replace(
        slot_duration_s=slot,
        **{"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": speed},
    )
    stride = speed * slot
    rng = np.random.default_rng(2)
    pop = deploy_ues(rng, 20, cfg)
    offsets0 = pop.offsets_m.copy()
    cluster0 = pop.cluster.copy()
    arrivals = 0
    for _ in range(150):
        before = pop.centres_m.copy()
        waypoint = pop.waypoints_m.copy()
        step_ues(rng, pop, cfg)
        to_go = np.linalg.norm(waypoint - before, axis=-1)
        arrive = to_go <= stride
        arrivals += int(arrive.sum())
        # arrived: exactly at the old waypoint
        np.testing.assert_array_equal(pop.centres_m[arrive], waypoint[arrive])
        # walking: exactly one stride towards the waypoint
        moved = pop.centres_m - before
        walk = ~arrive
        np.testing.assert_allclose(np.linalg.norm(moved[walk], axis=-1), stride, rtol=1e-9)
        direction = (waypoint - before)[walk] / to_go[walk][:, None]
        np.testing.assert_allclose(moved[walk], stride * direction, rtol=0, atol=1e-9)
        # the UEs ride along with their centres, offsets and clusters unchanged
        np.testing.assert_array_equal(pop.offsets_m, offsets0)
        np.testing.assert_array_equal(pop.cluster, cluster0)
        pos = pop.positions_m(UE_H)
        centre = np.take_along_axis(pop.centres_m, pop.cluster[..., None], axis=1)
        np.testing.assert_allclose(pos[..., :2] - centre, offsets0, atol=1e-9)
        assert np.all((pos[..., :2] >= 0) & (pos[..., :2] <= cfg.area_size_m))
        # fresh waypoints are drawn inside the reachable area
        r = cfg.cluster_radius_m
        assert np.all((pop.waypoints_m >= r) & (pop.waypoints_m <= cfg.area_size_m - r))
    assert arrivals > 0  # the arrival branch ran


def test_group_random_waypoint_pauses_at_waypoints():
    pause = 3
    cfg = CFG.replace(
        **{
            "mobility.model": "group_random_waypoint",
            "mobility.ue_speed_mps": 30.0,
            "mobility.pause_slots": pause,
        }
    )
    rng = np.random.default_rng(3)
    pop = deploy_ues(rng, 10, cfg)
    history = [pop.centres_m.copy()]
    arrived_at = []
    for t in range(120):
        waypoint = pop.waypoints_m.copy()
        step_ues(rng, pop, cfg)
        history.append(pop.centres_m.copy())
        hit = np.all(pop.centres_m == waypoint, axis=-1) & np.any(history[-2] != waypoint, axis=-1)
        arrived_at += [(t + 1, b, c) for b, c in zip(*np.nonzero(hit), strict=True)]
    checked = 0
    for t, b, c in arrived_at:
        if t + pause + 1 < len(history):
            for dt in range(1, pause + 1):  # waits exactly `pause` slots
                np.testing.assert_array_equal(history[t + dt][b, c], history[t][b, c])
            assert np.any(history[t + pause + 1][b, c] != history[t][b, c])
            checked += 1
    assert checked > 10


def test_static_model_does_not_move():
    rng = np.random.default_rng(4)
    pop = deploy_ues(rng, 5, CFG)
    before = pop.positions_m(UE_H).copy()
    for _ in range(10):
        step_ues(rng, pop, CFG)
    np.testing.assert_array_equal(pop.positions_m(UE_H), before)
    assert np.all(pop.active.sum(axis=1) == 25)


# ---------------------------------------------------------------------------
# UEs joining and leaving
# ---------------------------------------------------------------------------


def test_join_and_leave_rates_match_configured_probabilities():
    join, leave = 0.3, 0.1
    cfg = CFG.replace(
        n_ues=20,
        **{
            "mobility.max_ues": 40,
            "mobility.join_probability": join,
            "mobility.leave_probability": leave,
        },
    )
    rng = np.random.default_rng(5)
    pop = deploy_ues(rng, 100, cfg)
    assert np.all(pop.active.sum(axis=1) == 20)
    n_left = n_active = n_joined = n_vacant = 0
    for _ in range(60):
        was = pop.active.copy()
        step_ues(rng, pop, cfg)
        n_left += int((was & ~pop.active).sum())
        n_active += int(was.sum())
        n_joined += int((~was & pop.active).sum())
        n_vacant += int((~was).sum())
        # joiners get a real cluster and an offset inside its disc
        assert np.all((pop.cluster >= 0) & (pop.cluster < cfg.clusters))
        assert np.all(np.linalg.norm(pop.offsets_m, axis=-1) <= cfg.cluster_radius_m * (1 + 1e-12))
    # about 10^5 Bernoulli trials each: standard errors near 0.001 and 0.002
    assert n_left / n_active == pytest.approx(leave, abs=0.01)
    assert n_joined / n_vacant == pytest.approx(join, abs=0.02)
    # stationary share of occupied slots: join / (join + leave) = 0.75
    assert pop.active.mean() == pytest.approx(join / (join + leave), abs=0.03)


def test_no_join_or_leave_by_default():
    cfg = CFG.replace(**{"mobility.model": "group_random_waypoint"})
    rng = np.random.default_rng(6)
    pop = deploy_ues(rng, 10, cfg)
    for _ in range(20):
        step_ues(rng, pop, cfg)
    assert np.all(pop.active.sum(axis=1) == 25)


# ---------------------------------------------------------------------------
# traffic
# ---------------------------------------------------------------------------


def test_poisson_demands_mean_and_variance():
    # D = 1e6 * Poisson(1000): mean 1e9, std sqrt(1000) * 1e6 = 31.6 Mbps (Section IV).
    d = draw_demands(np.random.default_rng(7), (200, 500), CFG)
    assert d.shape == (200, 500)
    assert d.mean() == pytest.approx(1e9, abs=5e5)  # about 5 standard errors (1e5)
    assert d.std() == pytest.approx(math.sqrt(1000.0) * 1e6, rel=0.03)
    np.testing.assert_array_equal(d % 1e6, 0.0)  # whole Mbps
    assert np.all(d >= 0)


def test_demands_other_units_and_constant():
    cfg = CFG.replace(**{"traffic.demand_mean_bps": 5e8, "traffic.demand_unit_bps": 1e5})
    d = draw_demands(np.random.default_rng(8), (100_000,), cfg)
    assert d.mean() == pytest.approx(5e8, rel=1e-3)
    assert d.std() == pytest.approx(math.sqrt(5000.0) * 1e5, rel=0.03)
    const = CFG.replace(**{"traffic.distribution": "constant"})
    np.testing.assert_array_equal(draw_demands(np.random.default_rng(0), (3, 4), const), 1e9)


# ---------------------------------------------------------------------------
# kinematics
# ---------------------------------------------------------------------------


def test_action_set_and_displacements():
    assert ACTION_NAMES == ("forward", "backward", "up", "down", "left", "right", "hover")
    disp = action_displacements(np.arange(7), 5.0)
    expected = [[5, 0, 0], [-5, 0, 0], [0, 0, 5], [0, 0, -5], [0, 5, 0], [0, -5, 0], [0, 0, 0]]
    np.testing.assert_array_equal(disp, expected)


def test_apply_moves_each_action_from_the_interior_and_at_the_border():
    centre = np.full((1, 7, 3), [100.0, 100.0, 65.0])
    new, modified = apply_moves(centre, action_displacements(np.arange(7)[None], 5.0), CFG)
    np.testing.assert_array_equal(new[0] - centre[0], action_displacements(np.arange(7), 5.0))
    assert not modified.any()
    corner = np.array([[[200.0, 0.0, 120.0], [0.0, 200.0, 10.0]]])
    push = np.array([[[5.0, -5.0, 0.0], [0.0, 0.0, -5.0]]])
    new, modified = apply_moves(corner, push, CFG)
    np.testing.assert_array_equal(new, corner)
    assert modified.all()


def test_apply_moves_scales_long_moves_onto_the_step_sphere():
    pos = np.array([[[100.0, 100.0, 65.0]]])
    new, modified = apply_moves(pos, np.array([[[30.0, 40.0, 0.0]]]), CFG)
    np.testing.assert_allclose(new, [[[103.0, 104.0, 65.0]]], atol=1e-12)
    assert modified.all()


@pytest.mark.parametrize(
    "disp",
    [[1e200, 0.0, 0.0], [1e308, 1e308, 0.0], [-1.7976931348623157e308, 0.0, 1e300]],
)
def test_apply_moves_huge_displacement_keeps_its_direction(disp):
    # The docstring: "a displacement longer than step_m is scaled back onto the step
    # sphere"; a huge finite displacement must give a full step in its direction,
    # not a hover.
    pos = np.array([[[100.0, 100.0, 65.0]]])
    d = np.array([[disp]])
    unit = d / np.linalg.norm(d / 1e300, axis=-1, keepdims=True) / 1e300
    new, _ = apply_moves(pos, d, CFG)
    np.testing.assert_allclose(new, pos + 5.0 * unit, atol=1e-9)


def test_lattice_and_random_deployment():
    xs, ys, zs = lattice_axes(CFG)
    np.testing.assert_allclose(xs, np.arange(0.0, 200.1, 5.0))
    np.testing.assert_allclose(ys, xs)
    np.testing.assert_allclose(zs, np.arange(10.0, 120.1, 5.0))
    dep = random_deployment(np.random.default_rng(0), 50, 3, CFG)
    assert dep.shape == (50, 3, 3)
    assert np.all(np.isin(dep[..., 0], xs)) and np.all(np.isin(dep[..., 2], zs))
    lo, hi = np.asarray(CFG.zone_low_m), np.asarray(CFG.zone_high_m)
    assert np.all((dep >= lo) & (dep <= hi))


# ---------------------------------------------------------------------------
# k-means
# ---------------------------------------------------------------------------


def _inertia(points, centroids):
    d2 = ((points[:, None, :] - centroids[None, :, :]) ** 2).sum(-1)
    return float(d2.min(axis=1).sum())


def test_kmeans_batched_inertia_within_one_percent_of_sklearn():
    # 100 seeded point sets of the paper scenario (25 UEs, 3 clusters of radius 25 m).
    pop = deploy_ues(np.random.default_rng(10), 100, CFG)
    xy = pop.positions_m(UE_H)[..., :2]
    cent, lab = kmeans_batched(xy, None, 3, np.random.default_rng(11), restarts=10)
    assert cent.shape == (100, 3, 2) and lab.shape == (100, 25)
    ours, theirs = [], []
    for b in range(100):
        ours.append(_inertia(xy[b], cent[b]))
        with threadpool_limits(1):  # tiny fits: OpenMP threads only cost time on a busy CI box
            c_sk, _ = kmeans_sklearn(xy[b], 3, seed=b, n_init=10)
        theirs.append(_inertia(xy[b], c_sk))
        # a Lloyd fixed point: labels are the nearest centroid, centroids the member means
        d2 = ((xy[b][:, None, :] - cent[b][None]) ** 2).sum(-1)
        np.testing.assert_array_equal(lab[b], d2.argmin(axis=1))
        for c in np.unique(lab[b]):
            np.testing.assert_allclose(cent[b, c], xy[b][lab[b] == c].mean(axis=0), atol=1e-9)
    assert np.mean(ours) <= 1.01 * np.mean(theirs)


def test_kmeans_batched_with_mask():
    rng = np.random.default_rng(12)
    pop = deploy_ues(rng, 30, CFG)
    xy = pop.positions_m(UE_H)[..., :2]
    mask = rng.random((30, 25)) < 0.7
    mask[0] = False  # no active point at all
    mask[1] = False
    mask[1, :2] = True  # fewer active points than clusters
    cent, lab = kmeans_batched(xy, mask, 3, np.random.default_rng(13), restarts=10)
    assert np.all(lab[~mask] == -1) and np.all(lab[mask] >= 0)
    np.testing.assert_array_equal(cent[0], 0.0)
    assert _inertia(xy[1, :2], cent[1]) == pytest.approx(0.0, abs=1e-12)
    ours, theirs = [], []
    for b in range(2, 30):
        pts = xy[b][mask[b]]
        ours.append(_inertia(pts, cent[b]))
        with threadpool_limits(1):
            theirs.append(_inertia(pts, kmeans_sklearn(pts, 3, seed=b)[0]))
    assert np.mean(ours) <= 1.01 * np.mean(theirs)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_kmeans_sklearn_small_inputs():
    # fewer points than clusters: padded by repetition, sklearn warns about duplicates
    c, lab = kmeans_sklearn(np.zeros((0, 2)), 3)
    assert c.shape == (3, 2) and lab.shape == (0,)
    pts = np.array([[1.0, 2.0], [5.0, 5.0]])
    c, lab = kmeans_sklearn(pts, 3)
    assert lab.shape == (2,) and _inertia(pts, c) == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------
# centroid targets and assignment
# ---------------------------------------------------------------------------


def test_centroid_targets_altitude_is_clipped_covering_altitude():
    centroids = np.array([[[50.0, 50.0], [150.0, 150.0], [100.0, 20.0]]])
    ue_xy = np.array([[[70.0, 50.0], [50.0, 38.0], [152.0, 150.0], [150.0, 151.0]]])
    labels = np.array([[0, 0, 1, 1]])  # cluster 2 is empty
    out = centroid_targets(centroids, labels, ue_xy, CFG)
    np.testing.assert_array_equal(out[..., :2], centroids)
    # cluster 0: r = 20 -> 20 / tan 45 + 1.5 = 21.5 m; cluster 1: r = 2 -> 3.5, clipped
    # to the 10 m floor; empty cluster 2: r = 0 -> 1.5, clipped to 10 m.
    np.testing.assert_allclose(out[0, :, 2], [21.5, 10.0, 10.0], atol=1e-12)
    narrow = CFG.replace(**{"map_radio.aperture_deg": 20.0})
    out_n = centroid_targets(centroids, labels, ue_xy, narrow)
    # 20 / tan 10 deg + 1.5 = 114.93 m; 2 / tan 10 deg + 1.5 = 12.84 m
    expected = [20 / math.tan(math.radians(10)) + 1.5, 2 / math.tan(math.radians(10)) + 1.5, 10.0]
    np.testing.assert_allclose(out_n[0, :, 2], expected, atol=1e-9)
    wide_r = np.array([[[50.0, 50.0]]])
    far = np.array([[[50.0, 75.0]]])
    out_c = centroid_targets(wide_r, np.array([[0]]), far, narrow)
    # 25 / tan 10 deg + 1.5 = 143.3 m, above the 120 m ceiling
    assert out_c[0, 0, 2] == 120.0


def test_cluster_ues_finds_separated_clusters():
    rng = np.random.default_rng(14)
    true_centres = np.array([[40.0, 40.0], [160.0, 60.0], [90.0, 170.0]])
    offsets = rng.uniform(-8, 8, (3, 6, 2))
    xy = (true_centres[:, None, :] + offsets).reshape(1, 18, 2)
    ues = np.concatenate([xy, np.full((1, 18, 1), UE_H)], axis=2)
    targets = cluster_ues(ues, None, CFG, np.random.default_rng(15))
    assert targets.shape == (1, 3, 3)
    means = true_centres + offsets.mean(axis=1)
    found = targets[0, :, :2]
    cost = np.linalg.norm(found[:, None] - means[None], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    np.testing.assert_allclose(found[rows], means[cols], atol=1e-9)
    radius = [np.linalg.norm(xy[0, 6 * c : 6 * c + 6] - means[c], axis=-1).max() for c in cols]
    expected_z = np.clip(np.array(radius) + UE_H, 10.0, 120.0)  # tan 45 = 1
    np.testing.assert_allclose(targets[0, rows, 2], expected_z, atol=1e-9)


@pytest.mark.parametrize("n", [3, 5])
def test_assign_targets_equals_linear_sum_assignment_square(n):
    rng = np.random.default_rng(100 + n)
    maps = rng.uniform(0, 200, (300, n, 3))
    targets = rng.uniform(0, 200, (300, n, 3))
    out = assign_targets(maps, targets)
    assert out.shape == (300, n)
    for b in range(300):
        dist = np.linalg.norm(maps[b][:, None] - targets[b][None], axis=-1)
        rows, cols = linear_sum_assignment(dist)
        np.testing.assert_array_equal(out[b][rows], cols)


@pytest.mark.parametrize(("m", "c"), [(5, 3), (2, 4), (8, 8), (4, 1)])
def test_assign_targets_rectangular(m, c):
    rng = np.random.default_rng(m * 10 + c)
    maps = rng.uniform(0, 200, (100, m, 3))
    targets = rng.uniform(0, 200, (100, c, 3))
    out = assign_targets(maps, targets)
    assert out.shape == (100, m)
    for b in range(100):
        dist = np.linalg.norm(maps[b][:, None] - targets[b][None], axis=-1)
        rows, cols = linear_sum_assignment(dist)
        np.testing.assert_array_equal(out[b][rows], cols)  # the optimal one-to-one part
        surplus = np.setdiff1d(np.arange(m), rows)
        np.testing.assert_array_equal(out[b][surplus], dist[surplus].argmin(axis=1))
        if m >= c:
            assert set(out[b].tolist()) == set(range(c))  # every target has a MAP
        else:
            assert len(set(out[b].tolist())) == m  # distinct targets


# ---------------------------------------------------------------------------
# warm-started target refresh (reward.target_refresh = "warm")
# ---------------------------------------------------------------------------


def _moving(m, k, **reward):
    return ScenarioConfig(n_maps=m, n_ues=k).replace(
        **{"mobility.model": "group_random_waypoint"},
        **{f"reward.{name}": value for name, value in reward.items()},
    )


def _warm_against_full(m, k, seed, slots=150, envs=8):
    """Per slot and env: inertia ratio warm / full re-clustering, mean matched centroid distance."""
    env = VectorEnv(_moving(m, k), envs)
    env.reset(seed=seed)
    rng = np.random.default_rng(1000 + seed)
    ratios, dists = [], []
    for _ in range(slots):
        env.step(np.full((envs, m), 6))
        xy, mask = env.ue_positions_m()[..., :2], env.ues.active
        full, _ = kmeans_batched(xy, mask, m, rng, restarts=10)
        warm = env.targets_m[..., :2]
        ratios.append(inertia(xy, mask, warm) / inertia(xy, mask, full))
        for b in range(envs):
            d = np.linalg.norm(warm[b][:, None] - full[b][None], axis=-1)
            rows, cols = linear_sum_assignment(d)
            dists.append(d[rows, cols].mean())
    return np.concatenate(ratios), np.asarray(dists)


@pytest.mark.parametrize(("m", "k"), [(3, 25), (6, 100)])
def test_warm_targets_stay_within_tolerance_of_a_full_reclustering(m, k):
    # 2 seeds x 8 envs x 150 slots of group random waypoint: the warm targets'
    # inertia is within 5 % of a fresh 10-restart KMeans at the 95th percentile
    # (the full re-clustering every 10 slots bounds the drift into a local optimum),
    # and the matched centroids (Hungarian, mean over clusters) are a few metres apart
    # in the median slot (clusters of radius 25 m in a 200 m zone).
    ratios, dists = zip(*(_warm_against_full(m, k, seed) for seed in (3, 4)), strict=True)
    ratios, dists = np.concatenate(ratios), np.concatenate(dists)
    assert np.quantile(ratios, 0.95) <= 1.05
    assert np.median(ratios) <= 1.005
    # measured: median 0.0 m / 2.3 m, 95th percentile 6.2 m / 14.4 m at (3, 25) / (6, 100)
    assert np.median(dists) <= 3.0
    assert np.quantile(dists, 0.95) <= 20.0


def test_warm_targets_drift_without_the_periodic_full_refresh():
    # the failure the period guards against: with no full refresh the warm
    # Lloyd keeps a local optimum once clusters have crossed
    env = VectorEnv(_moving(6, 100, target_full_refresh_period_slots=None), 8)
    env.reset(seed=3)
    rng = np.random.default_rng(7)
    ratios = []
    for _ in range(150):
        env.step(np.full((8, 6), 6))
        xy, mask = env.ue_positions_m()[..., :2], env.ues.active
        full, _ = kmeans_batched(xy, mask, 6, rng, restarts=10)
        ratios.append(inertia(xy, mask, env.targets_m[..., :2]) / inertia(xy, mask, full))
    assert np.quantile(np.concatenate(ratios), 0.95) > 1.05


def test_warm_targets_is_a_lloyd_step_from_the_previous_centroids():
    pop = deploy_ues(np.random.default_rng(20), 12, CFG)
    ues = pop.positions_m(UE_H)
    full = cluster_ues(ues, None, CFG, np.random.default_rng(21))
    # at a Lloyd fixed point nothing moves
    same, stale = warm_targets(ues, np.ones((12, 25), bool), full, CFG)
    assert not stale.any()
    np.testing.assert_allclose(same, full, atol=1e-9)
    # moved UEs: the result is the fixed point reached from the previous centroids
    shifted = ues + np.array([3.0, -2.0, 0.0])
    out, stale = warm_targets(shifted, np.ones((12, 25), bool), full, CFG)
    assert not stale.any()
    cent, lab, _ = lloyd(shifted[..., :2], np.ones((12, 25), bool), full[..., :2])
    np.testing.assert_array_equal(out, centroid_targets(cent, lab, shifted[..., :2], CFG))
    # and a fixed point of the moved UEs: each UE's nearest centroid is its own
    d2 = ((shifted[:, :, None, :2] - out[:, None, :, :2]) ** 2).sum(-1)
    np.testing.assert_array_equal(lab, d2.argmin(axis=2))


def test_warm_targets_flags_an_emptied_cluster():
    ues = np.concatenate([np.zeros((1, 4, 2)), np.full((1, 4, 1), UE_H)], axis=2)
    ues[0, :, 0] = [10.0, 11.0, 50.0, 51.0]
    previous = np.array([[[10.5, 0.0, 10.0], [50.5, 0.0, 10.0], [190.0, 190.0, 10.0]]])
    out, stale = warm_targets(ues, np.ones((1, 4), bool), previous, CFG)
    assert stale.tolist() == [True]
    np.testing.assert_array_equal(out, previous)  # left for the caller's full re-clustering


def _clustering_twin(env):
    """A generator in the state of ``env``'s clustering stream (to replay a full re-clustering)."""
    twin = np.random.default_rng()
    twin.bit_generator.state = env._rngs["clustering"].bit_generator.state
    return twin


def test_warm_refresh_reclusters_fully_when_a_ue_joins_or_leaves():
    cfg = _moving(3, 25, target_full_refresh_period_slots=None).replace(
        **{"mobility.join_probability": 0.05, "mobility.leave_probability": 0.05}
    )
    env = VectorEnv(cfg, 1)
    env.reset(seed=5)
    kinds = set()
    for _ in range(40):
        twin, before = _clustering_twin(env), env.ues.active.copy()
        env.step(np.full((1, 3), 6))
        changed = bool((env.ues.active != before).any())
        full = cluster_ues(env.ue_positions_m(), env.ues.active, cfg, twin)
        if changed:
            np.testing.assert_array_equal(env.targets_m, full)
        kinds.add(changed)
    assert kinds == {True, False}


def test_full_refresh_reclusters_every_slot():
    cfg = _moving(3, 25, target_refresh="full")
    env = VectorEnv(cfg, 4)
    env.reset(seed=6)
    for _ in range(5):
        twin = _clustering_twin(env)
        env.step(np.full((4, 3), 6))
        full = cluster_ues(env.ue_positions_m(), env.ues.active, cfg, twin)
        np.testing.assert_array_equal(env.targets_m, full)


def test_warm_refresh_period_reclusters_fully_on_its_slots():
    cfg = _moving(3, 25, target_full_refresh_period_slots=4)
    env = VectorEnv(cfg, 4)
    env.reset(seed=7)
    for t in range(8):
        twin = _clustering_twin(env)
        env.step(np.full((4, 3), 6))
        if (t + 1) % 4 == 0:
            full = cluster_ues(env.ue_positions_m(), env.ues.active, cfg, twin)
            np.testing.assert_array_equal(env.targets_m, full)
        else:  # no randomness drawn by a warm refresh
            assert env._rngs["clustering"].bit_generator.state == twin.bit_generator.state


@pytest.mark.parametrize(
    ("m", "k", "budget", "expected"),
    [(3, 25, 50_000, 10), (6, 100, 50_000, 10), (20, 1000, 50_000, 2), (20, 1000, None, 10)],
)
def test_restarts_for_caps_the_restarts_of_large_scenarios(m, k, budget, expected):
    cfg = ScenarioConfig(n_maps=m, n_ues=k).replace(
        **{"reward.kmeans_restart_budget_pairs": budget}
    )
    assert restarts_for(cfg, k, m) == expected


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("target_refresh", "lazy"),
        ("target_warm_iterations", 0),
        ("target_full_refresh_period_slots", 0),
        ("kmeans_restart_budget_pairs", 0),
    ],
)
def test_target_refresh_settings_are_validated(field, value):
    with pytest.raises(ValueError, match=f"reward.{field}"):
        ScenarioConfig().replace(**{f"reward.{field}": value})


def test_kmeans_batched_large_k_labels_are_the_nearest_centroid():
    # the matrix-product label rule gives the exact nearest centroid at (20, 1000)
    cfg = ScenarioConfig(n_maps=20, n_ues=1000)
    xy = deploy_ues(np.random.default_rng(30), 2, cfg).positions_m(UE_H)[..., :2]
    cent, lab = kmeans_batched(xy, None, 20, np.random.default_rng(31), restarts=2)
    d2 = ((xy[:, :, None, :] - cent[:, None]) ** 2).sum(-1)
    np.testing.assert_array_equal(lab, d2.argmin(axis=2))


def test_scale_benchmark_measures_here_and_in_a_child_process():
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("scale", root / "benchmarks" / "scale.py")
    scale = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scale)
    assert scale.env_rate(3, 25, True, 2, 2, 1) > 0
    assert scale._measure(root, "reset_seconds", 3, 25, 2, 1) > 0  # the --against path


def test_scale_benchmark_planner_quality_tables_and_figure(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("scale", root / "benchmarks" / "scale.py")
    scale = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scale)
    here = {"this": None}
    planners = ("hover", "centralized")
    times = scale.planner_table(here, True, [(2, 10)], planners)
    quality = scale.quality_table(here, True, [(2, 10)], planners, seeds=(0, 1))
    r = times[("this", 2, 10, "centralized")]
    assert r["slots"] == scale.QUICK_SLOTS and 0 < r["median_wall_s"] <= r["max_wall_s"]
    assert quality[("this", 2, 10, "centralized")]["ratio"] == 1.0
    assert 0 < quality[("this", 2, 10, "hover")]["ratio"] < 10
    child = scale._measure(root, "planner_episode", "hover", 2, 10, 3, 1)  # --against path
    assert child == scale.planner_episode("hover", 2, 10, 3, 1) | {
        k: child[k] for k in child if k.endswith("_s")
    }  # same sum-rate in a fresh process (times differ)
    png = scale.cost_figure(tmp_path / "cost.png", {("this", 2, 10): (1e4, 5e3)}, times)
    assert png.read_bytes()[:4] == b"\x89PNG" and (tmp_path / "cost.csv").is_file()
    with pytest.raises(ValueError, match="slots=1"):
        scale.planner_episode("hover", 2, 10, 1, 0)
