"""The centralized benchmark (Section IV): lattice paths, tau_c, staleness, validation."""

from __future__ import annotations

import dataclasses
import doctest

import networkx as nx
import numpy as np
import pytest

import baselines.centralized as centralized
from baselines import HoverPlanner
from baselines.centralized import (
    CentralizedPlanner,
    lattice_graph,
    lattice_path,
    lattice_positions,
    lattice_shape,
    path_actions,
    snap_to_lattice,
)
from mapopt import ScenarioConfig
from mapopt.env import VectorEnv
from mapopt.kinematics import HOVER, action_displacements, apply_moves, in_zone, lattice_axes
from mapopt.planning import PlannerState, planner_state, rollout
from mapopt.targets import assign_targets, centroid_targets, kmeans_sklearn

# fast runs: UEs move at 3 m/s so 200 slots of stale clustering show clearly
MOVING_FAST = {"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": 3.0}
# the multi-seed runs use A* and the batched KMeans: equally short paths and the same
# clustering law as the defaults (Dijkstra in closed form, scikit-learn), so that the
# options are exercised too; the batched KMeans saves test CPU
FAST = {"search": "astar", "kmeans_backend": "batched"}


def _first_state(cfg: ScenarioConfig, seed: int) -> tuple[VectorEnv, dict, PlannerState]:
    env = VectorEnv(cfg, num_envs=1, auto_reset=False)
    obs = env.reset(seed=seed)
    return env, obs, planner_state(env, 0, obs)


def test_doctests_pass():
    result = doctest.testmod(centralized, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 4 and result.failed == 0


# -- the lattice graph and its paths ------------------------------------------------
def test_lattice_graph_is_the_zone_lattice_and_cached():
    cfg = ScenarioConfig()
    shape = lattice_shape(cfg)
    assert shape == (41, 41, 23)
    g = lattice_graph(shape)
    nx_, ny_, nz_ = shape
    assert g.number_of_nodes() == nx_ * ny_ * nz_
    edges = (nx_ - 1) * ny_ * nz_ + nx_ * (ny_ - 1) * nz_ + nx_ * ny_ * (nz_ - 1)
    assert g.number_of_edges() == edges
    assert lattice_graph(shape) is g  # built once per shape


@pytest.mark.parametrize("search", ["dijkstra", "astar"])
@pytest.mark.parametrize(
    "changes",
    [{}, {"area_size_m": 63.0, "min_altitude_m": 12.0, "max_altitude_m": 31.0, "step_m": 4.0}],
)
def test_lattice_path_is_a_shortest_axis_path_inside_the_zone(search, changes):
    cfg = ScenarioConfig().replace(**changes)
    shape = lattice_shape(cfg)
    rng = np.random.default_rng(3)
    pairs = [(np.zeros(3, int), np.asarray(shape) - 1)]  # corner to corner, the longest
    pairs += [(rng.integers(0, shape), rng.integers(0, shape)) for _ in range(6)]
    for start, goal in pairs:
        path = lattice_path(start, goal, shape, search)
        assert path[0].tolist() == list(start) and path[-1].tolist() == list(goal)
        # a shortest path on the lattice: as many moves as the L1 distance in steps
        assert len(path) - 1 == int(np.abs(np.asarray(goal) - start).sum())
        assert np.all(np.abs(np.diff(path, axis=0)).sum(axis=1) == 1)  # one axis step each
        pos = lattice_positions(path, cfg)
        assert np.all(in_zone(pos, cfg, atol=0.0))
        actions = path_actions(path)
        assert actions.dtype == np.int64 and set(actions.tolist()) <= set(range(7))
        # flying the actions from the start reproduces the path
        flown = pos[0] + np.cumsum(action_displacements(actions, cfg.step_m), axis=0)
        np.testing.assert_allclose(flown, pos[1:], atol=1e-9)


def _networkx_path(start, goal, shape, search="dijkstra"):
    """The lattice path networkx itself finds on :func:`lattice_graph`, as (P + 1, 3) indices."""
    graph = lattice_graph(shape)
    s, g = (int(np.ravel_multi_index(tuple(int(c) for c in n), shape)) for n in (start, goal))
    if search == "dijkstra":
        nodes = nx.dijkstra_path(graph, s, g, weight="weight")
    else:
        nodes = nx.astar_path(graph, s, g, heuristic=centralized._l1_heuristic(shape))
    return np.stack(np.unravel_index(np.asarray(nodes), shape), axis=-1)


def _random_pairs(shape, n, seed):
    rng = np.random.default_rng(seed)
    corner = np.asarray(shape) - 1
    pairs = [(np.zeros(3, np.int64), corner), (corner, np.zeros(3, np.int64))]
    pairs += [(corner // 2, corner // 2)]  # start = goal: the one-node path
    pairs += [(rng.integers(0, shape), rng.integers(0, shape)) for _ in range(n)]
    # short hops, the common case of a re-plan every slot
    for _ in range(n):
        a = rng.integers(0, shape)
        pairs.append((a, np.clip(a + rng.integers(-2, 3, size=3), 0, corner)))
    return pairs


@pytest.mark.parametrize("shape", [(41, 41, 23), (13, 13, 5), (3, 5, 2), (1, 6, 1), (7, 1, 4)])
def test_dijkstra_closed_form_is_networkx_dijkstra_node_for_node(shape):
    # the default search must fly the paths networkx's Dijkstra flew (docs/results.md)
    n = 40 if shape == (41, 41, 23) else 120
    for start, goal in _random_pairs(shape, n, seed=sum(shape)):
        got = lattice_path(start, goal, shape)
        np.testing.assert_array_equal(got, _networkx_path(start, goal, shape), err_msg=f"{start}")
        assert got.dtype == np.int64
        # the closed form: one axis per step, x moves, then y, then z
        steps = np.diff(got, axis=0)
        assert np.all(np.abs(steps).sum(axis=1) == 1)
        moved = np.nonzero(steps)[1]  # the axis each step moves along
        assert np.all(np.diff(moved) >= 0)


@pytest.mark.parametrize("shape", [(41, 41, 23), (6, 4, 3)])
def test_astar_paths_are_as_short_as_networkx_dijkstra(shape):
    for start, goal in _random_pairs(shape, 25, seed=7):
        ref = _networkx_path(start, goal, shape)
        got = lattice_path(start, goal, shape, "astar")
        assert len(got) == len(ref)
        np.testing.assert_array_equal(got, _networkx_path(start, goal, shape, "astar"))
        assert np.all(np.abs(np.diff(got, axis=0)).sum(axis=1) == 1)


@pytest.mark.parametrize(
    ("start", "goal", "field"),
    [
        ([0, 0, 3], [0, 0, 0], "start_index"),
        ([0, 0, 0], [-1, 0, 0], "goal_index"),
        ([0, 0], [0, 0, 0], "start_index"),
        ([0.0, 0.0, 0.0], [0, 0, 0], "start_index"),
    ],
)
@pytest.mark.parametrize("search", ["dijkstra", "astar"])
def test_lattice_path_rejects_nodes_outside_the_lattice(start, goal, field, search):
    with pytest.raises(ValueError, match=rf"{field}=.* is invalid: must be 3 integers i, j, k"):
        lattice_path(start, goal, (3, 3, 3), search)


def test_reset_builds_no_graph_for_dijkstra_and_leaves_the_rng_alone():
    cfg = ScenarioConfig()
    _, _, state = _first_state(cfg, seed=0)
    lattice_graph.cache_clear()
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    CentralizedPlanner(tau_c=1).reset(state, rng)
    # the closed form needs no graph; the scikit-learn warm-up draws nothing from the rng
    assert lattice_graph.cache_info().currsize == 0
    assert rng.bit_generator.state == before
    CentralizedPlanner(tau_c=1, search="astar").reset(state, rng)
    assert lattice_graph.cache_info().currsize == 1


def test_path_actions_follow_the_action_names_and_reject_non_axis_steps():
    # forward +x, backward -x, up +z, down -z, left +y, right -y
    path = np.array([[1, 1, 1], [2, 1, 1], [1, 1, 1], [1, 1, 2], [1, 1, 1], [1, 2, 1], [1, 1, 1]])
    assert path_actions(path).tolist() == [0, 1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="one axis move"):
        path_actions(np.array([[0, 0, 0], [1, 1, 0]]))
    with pytest.raises(ValueError, match="one axis move"):
        path_actions(np.array([[0, 0, 0], [0, 0, 0]]))


def test_snap_to_lattice_is_nearest_and_clipped():
    cfg = ScenarioConfig()
    pts = np.array([[2.4, 2.6, 12.4], [-3.0, 250.0, 500.0], [200.0, 0.0, 10.0]])
    assert snap_to_lattice(pts, cfg).tolist() == [[0, 1, 0], [0, 40, 22], [40, 0, 0]]


# -- tau_c = 1 on static UEs ---------------------------------------------------------
@pytest.mark.parametrize(("seed", "options"), [(1, {}), (0, FAST)])
def test_static_tau1_reaches_targets_then_hovers(seed, options):
    cfg = ScenarioConfig()  # static UEs
    planner = CentralizedPlanner(tau_c=1, **options)  # {}: the paper's Dijkstra
    run = rollout(planner, cfg, seed=seed, steps=70)
    assert run.violations.sum() == 0
    assert planner.stats["replans"] == 70 and len(planner.stats["decision_s"]) == 70
    pos = run.map_positions_m
    final = pos[-1]
    np.testing.assert_array_equal(final, planner.targets_m[planner.assignment])
    # once a MAP reaches its final node it never leaves it
    for i in range(cfg.n_maps):
        at = np.flatnonzero(np.all(pos[:, i] == final[i], axis=1))
        assert at.size and np.all(pos[at[0] :, i] == final[i])
        assert at[0] < 60  # it arrived well before the end: the hover phase is real
    # the final nodes are the snapped KMeans targets of the UEs, computed independently
    env, _, state = _first_state(cfg, seed)
    xy = state.ue_positions_m[state.ue_mask, :2]
    cent, lab = kmeans_sklearn(xy, cfg.clusters, seed=123)
    exact = centroid_targets(cent[None], lab[None], xy[None], cfg)[0]
    nodes = snap_to_lattice(exact, cfg)
    # altitude rounded up to the next lattice level: never below the covering altitude
    levels = lattice_axes(cfg)[2]
    nodes[:, 2] = np.searchsorted(levels, exact[:, 2] - 1e-9)
    targets = lattice_positions(nodes, cfg)
    assert sorted(map(tuple, final)) == sorted(map(tuple, targets))
    assert np.all(targets[:, 2] >= exact[:, 2] - 1e-9)
    # the covering altitude, not the zone floor: each target covers its cluster
    assert np.all(final[:, 2] > cfg.min_altitude_m)


def test_static_tau1_beats_hover_on_the_same_seeds():
    cfg = ScenarioConfig()
    ratios = []
    for seed in range(4):
        cen = rollout(CentralizedPlanner(tau_c=1, **FAST), cfg, seed=seed, steps=80)
        hov = rollout(HoverPlanner(), cfg, seed=seed, steps=80)
        assert cen.violations.sum() == 0
        ratios.append(cen.mean_sum_rate_bps / hov.mean_sum_rate_bps)
    # observed: 2.43, 2.14, 1.60, 1.22 (seed 3: hovering already serves a good share)
    assert min(ratios) > 1.15, ratios
    assert np.mean(ratios) > 1.6, ratios


def test_dijkstra_and_astar_plans_are_equally_short():
    cfg = ScenarioConfig()
    runs = {
        s: rollout(CentralizedPlanner(tau_c=100, search=s), cfg, seed=2, steps=60)
        for s in ("dijkstra", "astar")
    }
    a, b = runs["dijkstra"].map_positions_m, runs["astar"].map_positions_m
    np.testing.assert_array_equal(a[-1], b[-1])  # same targets, same arrival slot
    arrive = [np.flatnonzero(np.all(r == r[-1], axis=(1, 2)))[0] for r in (a, b)]
    assert arrive[0] == arrive[1]


# -- stale clustering with moving UEs ------------------------------------------------
def _mean_distance_to_current_targets(seed: int, tau_c: int, steps: int):
    """Per slot: MAP-to-current-centroid and stale-target-to-current-centroid mean distances."""
    cfg = ScenarioConfig().replace(**MOVING_FAST, episode_length_slots=steps)
    env, obs, state = _first_state(cfg, seed)
    planner = CentralizedPlanner(tau_c=tau_c, **FAST)
    planner.reset(state, np.random.default_rng(seed))
    to_maps, to_plan = [], []
    for _ in range(steps):
        obs, _, _, _, info = env.step(planner.act(planner_state(env, 0, obs))[None])
        assert not info["violations"].any()
        current = info["state"]["targets_m"]  # the env's KMeans of the UEs as they are now
        for ref, out in ((env.map_positions_m, to_maps), (planner.targets_m[None], to_plan)):
            k = assign_targets(ref, current)
            nearest = np.take_along_axis(current, k[..., None], axis=1)
            out.append(float(np.linalg.norm(ref - nearest, axis=-1).mean()))
    return planner, np.asarray(to_maps), np.asarray(to_plan)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_large_tau_plans_once_and_its_targets_go_stale(seed):
    planner, to_maps, to_plan = _mean_distance_to_current_targets(seed, tau_c=200, steps=200)
    assert planner.stats["replans"] == 1
    # fresh at the plan (snapping and KMeans differences only), far off later;
    # observed: 2-4 m at slot 0, 44-71 m over the last 50 slots
    assert to_plan[0] < 8.0
    assert to_plan[-50:].mean() > 35.0
    assert to_maps[-50:].mean() > 35.0  # the MAPs sit at those stale targets
    _, fresh_maps, _ = _mean_distance_to_current_targets(seed, tau_c=1, steps=200)
    assert fresh_maps[-50:].mean() < 12.0  # tau_c = 1 keeps up (observed 5-8 m)


@pytest.mark.slow
def test_tau1_beats_tau200_with_moving_ues():
    cfg = ScenarioConfig().replace(**MOVING_FAST)
    for seed in range(3):
        fresh = rollout(CentralizedPlanner(tau_c=1, **FAST), cfg, seed=seed, steps=300)
        stale = rollout(CentralizedPlanner(tau_c=200, **FAST), cfg, seed=seed, steps=300)
        assert fresh.violations.sum() == 0 and stale.violations.sum() == 0
        # observed ratios 2.10, 1.92, 1.96 (seeds 3, 4: 1.69, 2.30)
        assert fresh.mean_sum_rate_bps > 1.6 * stale.mean_sum_rate_bps, seed


def test_replans_every_tau_slots_counted_from_reset():
    cfg = ScenarioConfig().replace(**MOVING_FAST)
    planner = CentralizedPlanner(tau_c=7, **FAST)
    rollout(planner, cfg, seed=0, steps=30)
    assert planner.stats["replans"] == 5  # slots 0, 7, 14, 21, 28
    assert planner.name == "centralized:tau=7"


# -- determinism, back-ends, off-lattice starts ------------------------------------
def test_same_seed_same_trajectory():
    cfg = ScenarioConfig().replace(**MOVING_FAST)
    runs = [rollout(CentralizedPlanner(tau_c=5), cfg, seed=4, steps=40) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].map_positions_m, runs[1].map_positions_m)
    np.testing.assert_array_equal(runs[0].sum_rate_bps, runs[1].sum_rate_bps)


@pytest.mark.parametrize(
    "changes", [{}, {"n_clusters": 2}, {"n_ues": 2}, {"n_maps": 6, "n_ues": 100}]
)
def test_batched_backend_and_other_shapes_never_violate(changes):
    cfg = ScenarioConfig().replace(**MOVING_FAST, **changes)
    planner = CentralizedPlanner(tau_c=3, n_init=4, **FAST)  # FAST: batched KMeans
    run = rollout(planner, cfg, seed=1, steps=40)
    assert run.violations.sum() == 0
    assert planner.stats["replans"] == 14
    assert planner.targets_m.shape == (cfg.clusters, 3)


def test_off_lattice_maps_snap_first_then_fly_int_moves():
    cfg = ScenarioConfig()
    env, obs, state = _first_state(cfg, seed=0)
    # push the MAPs off the lattice, one of them against the zone's corner
    off = env.map_positions_m + np.array([[1.3, -2.2, 2.4]])
    env.map_positions_m = np.clip(off, cfg.zone_low_m, cfg.zone_high_m)
    env.map_positions_m[0, 0] = [199.0, 0.4, 119.6]
    planner = CentralizedPlanner(tau_c=4)
    planner.reset(planner_state(env, 0, obs), np.random.default_rng(0))
    kinds = []
    for _ in range(12):
        state = planner_state(env, 0, obs)
        moves = planner.act(state)
        kinds.append(moves.shape)
        batch = moves[None]
        if moves.ndim == 2:  # the snap: at most step_m long (C5) and onto a lattice node
            assert np.all(np.linalg.norm(moves, axis=1) <= cfg.step_m)
            new, _ = apply_moves(state.map_positions_m[None], batch, cfg)
            np.testing.assert_array_equal(
                new[0], lattice_positions(snap_to_lattice(new, cfg), cfg)[0]
            )
        obs, _, _, _, info = env.step(batch)
        assert not info["violations"].any()
    assert kinds[0] == (3, 3) and all(k == (3,) for k in kinds[1:])


def test_hovers_when_no_ue_is_active():
    cfg = ScenarioConfig()
    _, _, state = _first_state(cfg, seed=0)
    empty = dataclasses.replace(state, ue_mask=np.zeros_like(state.ue_mask))
    planner = CentralizedPlanner(tau_c=3)
    planner.reset(empty, np.random.default_rng(0))
    assert planner.act(empty).tolist() == [HOVER] * cfg.n_maps
    assert planner.stats["replans"] == 0
    planner.act(state)  # the due re-plan runs at the first slot with UEs
    assert planner.stats["replans"] == 1


# -- bad input -----------------------------------------------------------------------
@pytest.mark.parametrize("tau", [0, -3, 1.5, 2.0, True, "2", None])
def test_bad_tau_c_is_rejected(tau):
    with pytest.raises(ValueError, match="tau_c"):
        CentralizedPlanner(tau_c=tau)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"kmeans_backend": "faiss"}, "kmeans_backend"),
        ({"n_init": 0}, "n_init"),
        ({"search": "bfs"}, "search"),
    ],
)
def test_bad_options_are_rejected(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CentralizedPlanner(**kwargs)


def test_numpy_integers_are_integers_and_messages_say_what_is_allowed():
    planner = CentralizedPlanner(tau_c=np.int64(200), n_init=np.int32(3))
    assert planner.settings.tau_c == 200 and type(planner.settings.tau_c) is int
    assert planner.name == "centralized:tau=200" and planner.settings.n_init == 3
    with pytest.raises(ValueError, match=r"tau_c='2' is invalid: must be an integer in \[1, inf\]"):
        CentralizedPlanner(tau_c="2")
    with pytest.raises(ValueError, match="kmeans_backend='faiss' is invalid: must be one of"):
        CentralizedPlanner(kmeans_backend="faiss")


def test_nan_positions_are_rejected_naming_the_field():
    cfg = ScenarioConfig()
    _, _, state = _first_state(cfg, seed=0)
    planner = CentralizedPlanner()
    maps = state.map_positions_m.copy()
    maps[1, 2] = np.nan
    with pytest.raises(ValueError, match="map_positions_m"):
        planner.reset(dataclasses.replace(state, map_positions_m=maps), np.random.default_rng(0))
    planner.reset(state, np.random.default_rng(0))
    ues = state.ue_positions_m.copy()
    ues[4, 0] = np.nan
    with pytest.raises(ValueError, match="ue_positions_m"):
        planner.act(dataclasses.replace(state, ue_positions_m=ues))
    with pytest.raises(ValueError, match="map_positions_m"):
        planner.act(dataclasses.replace(state, map_positions_m=maps))
    # an inactive UE slot is a placeholder: its value is ignored
    mask = state.ue_mask.copy()
    mask[4] = False
    planner.act(dataclasses.replace(state, ue_positions_m=ues, ue_mask=mask))
