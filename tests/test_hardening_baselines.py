"""Hardening of the model-based planners (issue 22): bad calls fail clearly, sizes are bounded.

Each case of the issue has its own test: a state with a MAP far outside the zone, a state of
another M than at ``reset``, ``act`` before ``reset`` or on ``None``, absurd sizes of
``solve_snapshot`` and of the planners' settings, seeds beyond scikit-learn's range, and the
public helpers of :mod:`baselines` fed NaN, huge, wrong-typed and wrong-shaped values.
"""

from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest

from baselines import (
    CentralizedPlanner,
    HoverPlanner,
    RandomPlanner,
    RecedingHorizonPlanner,
    solve_snapshot,
)
from baselines.centralized import (
    CentralizedSettings,
    lattice_graph,
    lattice_path,
    lattice_positions,
    lattice_shape,
    path_actions,
    snap_to_lattice,
)
from baselines.checks import Episode, check_act
from baselines.receding_horizon import (
    HorizonNLP,
    RecedingHorizonSettings,
    StepProjector,
    safe_displacement,
)
from baselines.snapshot import SnapshotNLP, grid_points, kmeans_placement
from baselines.surrogate import SurrogateModel, SurrogateSettings
from mapopt import ScenarioConfig
from mapopt.env.core import VectorEnv
from mapopt.kinematics import apply_moves, as_displacements
from mapopt.planning import PlannerNotReset, PlannerState, planner_state

PLANNERS = {
    "hover": HoverPlanner,
    "random": RandomPlanner,
    "centralized": lambda: CentralizedPlanner(tau_c=5),
    "receding-horizon": lambda: RecedingHorizonPlanner(horizon=1, n_random_starts=0),
}
UES = np.array([[40.0, 40.0], [45.0, 50.0], [150.0, 160.0], [160.0, 150.0]])
DEMANDS = np.full(4, 1e9)


def _state(cfg: ScenarioConfig | None = None, seed: int = 0) -> PlannerState:
    env = VectorEnv(cfg or ScenarioConfig(), num_envs=1, auto_reset=False)
    return planner_state(env, 0, env.reset(seed=seed))


def _rng() -> np.random.Generator:
    return np.random.default_rng(0)


# -- case 1: a MAP far outside the zone ------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_a_map_far_outside_the_zone_is_refused_naming_it(name):
    state = _state()
    far = state.map_positions_m.copy()
    far[0] = (1e5, 1e5, 31.0)  # inside the API's coordinate bound, 100 km off the zone
    planner = PLANNERS[name]()
    planner.reset(state, _rng())
    with pytest.raises(ValueError, match=r"map_positions_m\[0\]=\(100000.0.*operating zone"):
        planner.act(dataclasses.replace(state, map_positions_m=far))
    with pytest.raises(ValueError, match=r"map_positions_m\[0\]=.*operating zone"):
        planner.reset(dataclasses.replace(state, map_positions_m=far), _rng())


def test_centralized_snap_move_stays_within_a_step_on_an_uneven_zone():
    # 200 m is not a multiple of 7 m: the last node lies 4 m below the upper faces, so the
    # nearest node of the upper corner was 7.55 m away (a C5 violation the env had to fix)
    cfg = ScenarioConfig(step_m=7.0)
    state = _state(cfg)
    corner = np.tile(np.asarray(cfg.zone_high_m, float), (cfg.n_maps, 1))
    state = dataclasses.replace(state, map_positions_m=corner)
    planner = CentralizedPlanner()
    planner.reset(state, _rng())
    pos = corner
    for _ in range(3):
        disp = as_displacements(planner.act(dataclasses.replace(state, map_positions_m=pos)), 3, 7)
        assert np.all(np.linalg.norm(disp, axis=1) <= cfg.step_m)
        new, modified = apply_moves(pos[None], disp[None], cfg)
        assert not modified.any()
        pos = new[0]


# -- case 2: another M than at reset, act before reset, act(None) ---------------------------
@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_another_m_than_at_reset_is_refused_naming_both(name):
    state = _state()
    planner = PLANNERS[name]()
    planner.reset(state, _rng())
    two = dataclasses.replace(state, map_positions_m=state.map_positions_m[:2])
    with pytest.raises(ValueError, match=r"map_positions_m.shape=\(2, 3\).*reset with M=3.*M=2"):
        planner.act(two)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_act_before_reset_says_reset_first(name):
    # one exception type for every planner (the learned one too): a ValueError and a
    # RuntimeError
    with pytest.raises(
        PlannerNotReset, match=r"act before reset: call reset\(initial_state, rng\)"
    ):
        PLANNERS[name]().act(_state())
    assert issubclass(PlannerNotReset, ValueError) and issubclass(PlannerNotReset, RuntimeError)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_act_on_none_is_a_type_error_naming_state(name):
    planner = PLANNERS[name]()
    planner.reset(_state(), _rng())
    with pytest.raises(TypeError, match="state=None is invalid: must be a PlannerState"):
        planner.act(None)


@pytest.mark.parametrize("name", sorted(PLANNERS))
@pytest.mark.parametrize(
    ("args", "field"), [((None, "rng"), "initial_state"), (("state", None), "rng")]
)
def test_reset_on_a_wrong_type_is_a_type_error_naming_it(name, args, field):
    state = _state()
    initial, rng = (state if a == "state" else a for a in args)
    with pytest.raises(TypeError, match=f"{field}=None is invalid"):
        PLANNERS[name]().reset(initial, _rng() if rng == "rng" else rng)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_a_state_of_another_config_is_refused_naming_the_field(name):
    state = _state()
    planner = PLANNERS[name]()
    planner.reset(state, _rng())
    other = dataclasses.replace(state, config=state.config.replace(step_m=4.0))
    with pytest.raises(ValueError, match=r"config.step_m=4.0 is invalid: must be 5.0"):
        planner.act(other)


def test_receding_horizon_refuses_another_count_of_ue_slots():
    state = _state()
    planner = PLANNERS["receding-horizon"]()
    planner.reset(state, _rng())
    fewer = dataclasses.replace(
        state, ue_positions_m=state.ue_positions_m[:10], ue_mask=state.ue_mask[:10]
    )
    with pytest.raises(ValueError, match=r"ue_positions_m.shape=\(10, 3\).*K=25"):
        planner.act(fewer)


def test_a_failed_reset_keeps_the_planner_usable():
    state = _state()
    planner = CentralizedPlanner(tau_c=5)
    planner.reset(state, _rng())
    with pytest.raises(TypeError):
        planner.reset(state, None)
    assert planner.act(state).shape == (3,)


# -- case 3: sizes of solve_snapshot and the planner settings --------------------------------
def test_grid_spacing_of_a_millimetre_is_refused_with_the_size():
    with pytest.raises(ValueError, match=r"grid_spacing_m=0.001 is invalid: .*= 2.8e\+11 points"):
        solve_snapshot(UES, DEMANDS, n_maps=1, method="grid", grid_spacing_m=1e-3)


def test_grid_points_refuses_a_lattice_beyond_its_bound():
    with pytest.raises(ValueError, match="grid_spacing_m=1e-300 is invalid: .*MAX_GRID_POINTS"):
        grid_points(ScenarioConfig(), 1e-300)


def test_grid_search_refuses_too_many_pairs():
    # 2 m: 10 201 x 7 points, 2.5e9 pairs of two MAPs: more than can be held or scored
    with pytest.raises(ValueError, match="grid_spacing_m=2.0 is invalid: .*placements"):
        solve_snapshot(UES, DEMANDS, n_maps=2, method="grid", grid_spacing_m=2.0)


def test_grid_search_at_the_default_spacing_still_runs():
    pos, res = solve_snapshot(UES, DEMANDS, n_maps=1, method="grid")
    assert pos.shape == (1, 3) and np.isfinite(res.sum_rate_bps)


def test_a_billion_random_starts_are_refused():
    with pytest.raises(ValueError, match=r"n_random_starts=1000000000 is invalid: .*\[0, 1000\]"):
        solve_snapshot(UES, DEMANDS, n_maps=2, method="nlp", n_random_starts=10**9)


@pytest.mark.parametrize("method", ["kmeans", "nlp"])
def test_a_huge_count_of_maps_is_refused_before_any_allocation(method):
    with pytest.raises(ValueError, match="n_maps=1000000000 is invalid"):
        solve_snapshot(UES, DEMANDS, n_maps=10**9, method=method)


def test_the_nlp_refuses_a_surrogate_too_large_to_build():
    ues = np.random.default_rng(0).uniform(0, 200, (20_000, 2))
    with pytest.raises(ValueError, match="n_maps=100 is invalid: .*MAX_NLP_TERMS"):
        solve_snapshot(ues, np.full(20_000, 1e9), n_maps=100, method="nlp")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon", 10**6),
        ("n_random_starts", 10**9),
        ("max_iter", 10**12),
        ("continuation_slots", 10**12),
        ("score_draws", 10**9),
        ("move_weight", 1e308),
        ("energy_weight_bits_per_j", 1e308),
    ],
)
def test_receding_horizon_settings_refuse_absurd_sizes(field, value):
    with pytest.raises(ValueError, match=re.escape(f"{field}={value!r} is invalid")):
        RecedingHorizonSettings(**{field: value})


def test_receding_horizon_reset_refuses_an_absurd_exact_scoring():
    planner = RecedingHorizonPlanner(score_draws=10**4, continuation_slots=10**4)
    with pytest.raises(ValueError, match="score_draws=10000 is invalid: .*MAX_SCORE_ELEMENTS"):
        planner.reset(_state(), _rng())
    assert planner.n_builds == 0  # refused before any NLP was built


@pytest.mark.parametrize(
    "options", [{"ipopt.bogus_option": 1}, {"ipopt.max_iter": "abc"}, {"no_such_option": 1}]
)
def test_ipopt_options_that_ipopt_refuses_are_refused_when_built(options):
    with pytest.raises(ValueError, match="ipopt_options=.* is invalid: must be options"):
        RecedingHorizonPlanner(ipopt_options=options)


def test_ipopt_options_that_ipopt_accepts_are_kept():
    planner = RecedingHorizonPlanner(ipopt_options={"ipopt.tol": 1e-3})
    assert planner.settings.ipopt_options == (("ipopt.tol", 1e-3),)


def test_kmeans_restarts_are_bounded():
    with pytest.raises(ValueError, match=r"n_init=1000000000 is invalid: .*\[1, 1000\]"):
        CentralizedSettings(n_init=10**9)


def test_astar_refuses_a_lattice_too_large_for_a_graph():
    cfg = ScenarioConfig(step_m=1.0)  # 201 x 201 x 111 = 4.5e6 nodes
    planner = CentralizedPlanner(search="astar")
    with pytest.raises(ValueError, match="search='astar' is invalid: .*MAX_ASTAR_NODES"):
        planner.reset(_state(cfg), _rng())
    with pytest.raises(ValueError, match=r"shape=\(1000, 1000, 1000\) is invalid"):
        lattice_graph((1000, 1000, 1000))


# -- case 4: seeds ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [2**32, -1])
@pytest.mark.parametrize("method", ["kmeans", "nlp"])
def test_solve_snapshot_refuses_a_seed_outside_sklearns_range(seed, method):
    with pytest.raises(ValueError, match=rf"seed={seed} is invalid: .*4294967295"):
        solve_snapshot(UES, DEMANDS, n_maps=2, method=method, seed=seed)


@pytest.mark.parametrize("seed", [2**32, -1, 1.5])
def test_kmeans_placement_refuses_a_bad_seed(seed):
    with pytest.raises(ValueError, match="seed="):
        kmeans_placement(np.c_[UES, np.full(4, 1.5)], 2, ScenarioConfig(), seed)


def test_the_largest_seed_is_accepted():
    pos, _ = solve_snapshot(UES, DEMANDS, n_maps=2, method="kmeans", seed=2**32 - 1)
    assert pos.shape == (2, 3)


# -- case 5: the public helpers --------------------------------------------------------------
def test_snap_to_lattice_refuses_nan_and_snaps_any_finite_point():
    cfg = ScenarioConfig()
    with pytest.raises(ValueError, match="points_m contains NaN"):
        snap_to_lattice(np.array([[np.nan, 0.0, 30.0]]), cfg)
    far = snap_to_lattice(np.array([[1e300, -1e300, 30.0]]), cfg)
    assert far.tolist() == [[40, 0, 4]]  # nearest node: clipped, not an int64 overflow


@pytest.mark.parametrize(
    "indices", [np.array([[0.5, 0.0, 0.0]]), np.array([[41, 0, 0]]), np.array([[-1, 0, 0]])]
)
def test_lattice_positions_refuses_non_nodes(indices):
    with pytest.raises(ValueError, match="indices=.* is invalid"):
        lattice_positions(indices, ScenarioConfig())


def test_path_actions_refuses_float_nodes():
    with pytest.raises(ValueError, match="path_indices=.* is invalid: must be an integer array"):
        path_actions(np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0]]))


def test_lattice_shape_refuses_a_non_config():
    with pytest.raises(ValueError, match="config=None is invalid"):
        lattice_shape(None)


@pytest.mark.parametrize("value", [True, 0.0, float("nan"), float("inf"), "1"])
def test_surrogate_settings_refuse_non_positive_finite_numbers(value):
    with pytest.raises(ValueError, match="aperture_width_deg=.* is invalid"):
        SurrogateSettings(aperture_width_deg=value)


def test_surrogate_sum_rate_refuses_nan_positions():
    sur = SurrogateModel()
    maps = np.array([[[50.0, 50.0, np.nan]]])
    ues = np.array([[[50.0, 50.0, 1.5]]])
    with pytest.raises(ValueError, match="map_pos contains NaN"):
        sur.sum_rate(maps, ues, np.full((1, 1), 1e9))


def test_surrogate_sum_rate_refuses_mismatched_batches():
    sur = SurrogateModel()
    maps = np.full((2, 1, 3), 50.0)
    ues = np.full((1, 1, 3), 1.5)
    with pytest.raises(ValueError, match=r"ue_pos must have shape \(2, N, 3\)"):
        sur.sum_rate(maps, ues, np.full((2, 1), 1e9))


@pytest.mark.parametrize(("m", "k"), [(2.5, 1), (0, 1), (10**4, 10**4)])
def test_surrogate_function_refuses_bad_or_absurd_sizes(m, k):
    with pytest.raises(ValueError, match="n_maps="):
        SurrogateModel().casadi_function(m, k)


def test_safe_displacement_refuses_nan_positions():
    p0 = np.array([[np.nan, 50.0, 30.0]])
    with pytest.raises(ValueError, match="p0 contains NaN"):
        safe_displacement(p0, np.zeros((1, 3)), ScenarioConfig())


def test_step_projector_refuses_a_wrong_shape():
    proj = StepProjector(ScenarioConfig(), 2)
    with pytest.raises(ValueError, match=r"target must have shape \(2, 3\)"):
        proj.project(np.full((2, 3), 50.0), np.zeros((3, 3)))


# -- wave 2: the sweep's cases of baselines ---------------------------------------------------
@pytest.mark.parametrize("name", ["start_index", "goal_index"])
def test_lattice_path_refuses_a_ragged_node_naming_it(name):
    args = {"start_index": np.array([0, 0, 0]), "goal_index": np.array([1, 0, 0])}
    args[name] = [[1, 2], [3]]
    with pytest.raises(ValueError, match=rf"{name}=\[\[1, 2\], \[3\]\] is invalid"):
        lattice_path(args["start_index"], args["goal_index"], (3, 3, 3))


def test_lattice_positions_refuses_a_ragged_array_naming_indices():
    with pytest.raises(ValueError, match=r"indices=\[\[1, 2\], \[3\]\] is invalid"):
        lattice_positions([[1, 2], [3]], ScenarioConfig())


@pytest.mark.parametrize(
    "path", [[[1, 2], [3]], np.full((3, 3), 2**62, dtype=np.int64), np.full((3, 3), -7)]
)
def test_path_actions_names_path_indices(path):
    with pytest.raises(ValueError, match=r"path_indices=.* is invalid: must be"):
        path_actions(path)


@pytest.mark.parametrize(
    ("sizes", "name"),
    [((2, 10**12, 6), "n_maps"), ((2, 2, 10**12), "n_ues"), ((1000, 40, 40), "horizon")],
)
def test_horizon_nlp_names_the_size_that_makes_it_absurd(sizes, name):
    horizon, m, k = sizes
    with pytest.raises(ValueError, match=rf"^{name}=\d+ is invalid: .*horizon x n_maps x n_ues"):
        HorizonNLP(ScenarioConfig(), m, k, horizon, {}, 0.0)


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("ipopt_options", None, TypeError),
        ("ipopt_options", "abc", TypeError),
        ("move_weight", None, ValueError),
        ("move_weight", 1 + 1j, ValueError),
        ("move_weight", 1e308, ValueError),
        ("energy_model", "abc", (TypeError, ValueError)),
        ("fading", 2, ValueError),
    ],
)
def test_horizon_nlp_checks_its_arguments(field, value, error):
    args = {"ipopt_options": {}, "move_weight": 0.0, "fading": False, "energy_model": None}
    args[field] = value
    with pytest.raises(error, match=rf"{field}=.* is invalid"):
        HorizonNLP(ScenarioConfig(), 2, 3, 2, **args)


def test_snapshot_nlp_names_n_ues_when_it_is_absurd():
    with pytest.raises(ValueError, match=r"^n_ues=1000000000000 is invalid: .*n_maps x n_ues"):
        SnapshotNLP(ScenarioConfig(), 2, 10**12)


def test_safe_displacement_shrinks_a_huge_move_along_its_direction():
    p0 = np.array([[100.0, 100.0, 50.0], [60.0, 60.0, 30.0]])
    d = np.array([[1e300, 0.0, 0.0], [1.7e308, 1.7e308, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = safe_displacement(p0, d, ScenarioConfig())
    step = ScenarioConfig().step_m
    assert np.all(np.isfinite(out)) and np.all(np.linalg.norm(out, axis=1) <= step)
    np.testing.assert_allclose(out[0], [step, 0.0, 0.0], rtol=1e-8)
    np.testing.assert_allclose(out[1], [step / 2**0.5, step / 2**0.5, 0.0], rtol=1e-8)


@pytest.mark.parametrize(
    ("p0", "d"),
    [(np.full((2, 3), 50.0), [[1.0, 2.0], [3.0]]), (np.zeros((0, 3)), np.zeros((2, 3)))],
)
def test_safe_displacement_refuses_a_bad_d_naming_it_and_p0s_shape(p0, d):
    with pytest.raises(ValueError, match=r"^d=.* is invalid: must be .* of p0's shape"):
        safe_displacement(p0, d, ScenarioConfig())


def test_kmeans_placement_takes_xy_at_the_ue_height_as_solve_snapshot():
    cfg = ScenarioConfig()
    xy = UES[:, :2]
    got = kmeans_placement(xy, 2, cfg, 0)
    pos, _ = solve_snapshot(xy, np.full(xy.shape[0], 1e9), cfg, n_maps=2, method="kmeans")
    np.testing.assert_array_equal(got, pos)


def test_check_act_refuses_a_non_episode_naming_it():
    with pytest.raises(TypeError, match="episode='abc' is invalid: must be an Episode"):
        check_act(_state(), "abc")


def test_episode_checks_its_fields():
    with pytest.raises(ValueError, match="n_maps=nan is invalid"):
        Episode(float("nan"), 6, ScenarioConfig())
