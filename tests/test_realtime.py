"""The receding horizon decides within the slot by default: its deadline, its size rule and the
first slot solved in ``reset``. No timing is asserted here (benchmarks/realtime.py measures it):
the deadlines below are either far below any decision's work or infinite."""

from __future__ import annotations

import math

import numpy as np
import pytest

import baselines.receding_horizon as rh
from baselines.receding_horizon import (
    DEADLINE_SHARE,
    SCALE_OPTIONS,
    SCALE_RULE_MIN_LINKS,
    RecedingHorizonPlanner,
    RecedingHorizonSettings,
)
from mapopt import ScenarioConfig
from mapopt.kinematics import in_zone
from mapopt.planning import PlannerState, rollout

MOVING = {"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": 0.8}

#: MAP positions after slots 1..4 of ``rollout(RecedingHorizonPlanner(), (3, 25) moving, seed=0)``
#: recorded with the planner as it was before the deadline, the size rule and the first slot
#: solved in reset (float.hex, exact).
_RECORDED = (
    (
        ("0x1.3856b61505e22p+7", "0x1.ddbca4a526df2p+5", "0x1.0987a4e9779c4p+5"),
        ("0x1.74b4d973e85cep+7", "0x1.35762e390fbc6p+7", "0x1.76727b25bad5dp+4"),
        ("0x1.2bb6870eb731dp+2", "0x1.1e83736a57becp+7", "0x1.df93ef826f2ffp+6"),
    ),
    (
        ("0x1.3098ff79fc85dp+7", "0x1.dd51ede77c6aap+5", "0x1.22bd55c42eea6p+5"),
        ("0x1.6d5c5c7e740c2p+7", "0x1.34849a2e7c262p+7", "0x1.ac0c477eed2ffp+4"),
        ("0x1.2c718a43474a7p+3", "0x1.1b271514832a4p+7", "0x1.dfbb3ae92296dp+6"),
    ),
    (
        ("0x1.27fb87871b9fbp+7", "0x1.da679d71eec34p+5", "0x1.3676b796d1495p+5"),
        ("0x1.65eed40fcafebp+7", "0x1.33617286ead2ep+7", "0x1.e09867ada9e1ap+4"),
        ("0x1.c37ff9fbd8f16p+3", "0x1.17e437a6ec309p+7", "0x1.dfe353cc9eeddp+6"),
    ),
    (
        ("0x1.1f284ad21ccb4p+7", "0x1.cc3eb931bbe17p+5", "0x1.2d96cdff25387p+5"),
        ("0x1.5e69000e2dafep+7", "0x1.320e531c40c65p+7", "0x1.09f7b733beecfp+5"),
        ("0x1.2d98ae2b5aeb6p+4", "0x1.14c1a234ec0e4p+7", "0x1.dfe7849b532afp+6"),
    ),
)


def _recorded() -> np.ndarray:
    return np.array([[[float.fromhex(v) for v in row] for row in slot] for slot in _RECORDED])


def _check_feasible(run, cfg: ScenarioConfig) -> None:
    assert run.violations.sum() == 0  # C4/C5 as the environment counts them
    assert in_zone(run.map_positions_m, cfg).all()
    steps = np.linalg.norm(np.diff(run.map_positions_m, axis=0), axis=-1)
    assert steps.max() <= cfg.step_m * (1.0 + 1e-9)


# -- the paper scale is unchanged ---------------------------------------------------------------
def test_paper_scale_without_deadline_flies_the_recorded_moves_bit_for_bit():
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(deadline_s=math.inf)
    run = rollout(planner, cfg, seed=0, steps=4)
    np.testing.assert_array_equal(run.map_positions_m[1:], _recorded())
    assert planner.deadline_hits == 0 and planner.stats["deadline"] == [""] * 4


def test_paper_scale_default_flies_the_recorded_moves_when_no_deadline_hit():
    """The default planner (deadline 0.8 s, size rule on) is the old one at (3, 25); a slot the
    deadline changed (possible only on a machine far slower than a decision needs) is counted,
    and then the moves may differ, so the comparison is only meaningful without a hit."""
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner()
    run = rollout(planner, cfg, seed=0, steps=4)
    assert planner.settings == RecedingHorizonSettings()  # the size rule left it alone
    if planner.deadline_hits:
        pytest.skip(f"the machine was too slow: {planner.stats['deadline']}")
    np.testing.assert_array_equal(run.map_positions_m[1:], _recorded())


# -- the deadline ---------------------------------------------------------------------------------
@pytest.mark.parametrize("deadline_s", [1e-3, 1e-6])
def test_a_tiny_deadline_still_flies_feasible_moves_and_counts_every_slot(deadline_s):
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=3, deadline_s=deadline_s)
    run = rollout(planner, cfg, seed=1, steps=6)
    _check_feasible(run, cfg)
    assert planner.deadline_s == deadline_s
    assert planner.deadline_hits == 6 == planner.stats["deadline_hits"]
    assert all("unscored" in e for e in planner.stats["deadline"])
    assert set(planner.stats["choice"]) <= {"target", "hover"}
    assert planner.stats["failures"] == 0  # the deadline is not a solver failure
    assert np.abs(np.diff(run.map_positions_m, axis=0)).max() > 0  # it flies, not only hovers
    assert run.deadline_hits == 6  # the rollout record says so


def test_a_sweep_stores_and_reports_the_deadline_hits(tmp_path):
    """Each run record carries the planner's deadline hits, the scores sum them, and the
    compare table says under its rows which planner's deadline cut how many decisions."""
    from evaluation.harness import run_sweep
    from evaluation.store import read_run

    cfg = ScenarioConfig().replace(**MOVING)
    cut = "receding-horizon:horizon=2,n_random_starts=0,deadline_s=1e-06"
    policies = ["hover", cut, "receding-horizon:horizon=2,n_random_starts=0,deadline_s=inf"]
    kw = dict(runs=2, steps=3, seed=0, jobs=1, progress=False, plots=False, bound_slots=0)
    summary = run_sweep(cfg, policies, out_dir=tmp_path, **kw)
    records = [read_run(tmp_path, cut, r)[0] for r in range(2)]
    assert [r["deadline_hits"] for r in records] == [3, 3]
    assert read_run(tmp_path, "hover", 0)[0]["deadline_hits"] is None  # keeps no such count
    assert summary.policies[cut].deadline_hits == 6
    assert summary.policies[policies[2]].deadline_hits == 0
    lines = [ln for ln in summary.table().splitlines() if "per-slot deadline cut" in ln]
    assert lines == [
        f"{cut}: its per-slot deadline cut 6 of 6 decisions (those moves depend"
        " on the machine's load; deadline_s=inf gives the same moves on any machine)"
    ]


def test_a_tiny_deadline_at_a_grouped_size_keeps_the_constraints():
    cfg = ScenarioConfig(n_maps=4, n_ues=300).replace(**MOVING)
    planner = RecedingHorizonPlanner(deadline_s=1e-3)
    run = rollout(planner, cfg, seed=2, steps=3)
    _check_feasible(run, cfg)
    assert planner.deadline_hits == 3
    assert planner._nlp.grouped and planner._nlp.k == SCALE_OPTIONS["max_ue_groups"]


def test_a_cut_solve_competes_with_its_iterate_made_feasible(monkeypatch):
    """IPOPT stopped by the deadline after two iterations of every solve: the iterate, made
    to meet C4/C5 step by step, is a candidate; the slot counts as a hit, not as a failure."""
    calls = {"n": 0, "cut": 0}
    real_solve = rh.HorizonNLP.solve

    def solve(self, *args, **kwargs):
        calls["n"] = 0
        return real_solve(self, *args, **kwargs)

    def stop_after_one_iteration(self, arg):
        calls["n"] += 1
        calls["cut"] += calls["n"] == 2
        return [int(calls["n"] >= 2)]

    monkeypatch.setattr(rh.HorizonNLP, "solve", solve)
    monkeypatch.setattr(rh._StopAt, "eval", stop_after_one_iteration)
    cfg = ScenarioConfig().replace(**MOVING)
    planner = RecedingHorizonPlanner(horizon=3, n_random_starts=0, deadline_s=math.inf)
    run = rollout(planner, cfg, seed=0, steps=4)
    _check_feasible(run, cfg)
    assert calls["cut"] >= 4
    assert planner.deadline_hits == 4 and planner.stats["failures"] == 0
    assert all(e.startswith("cut") for e in planner.stats["deadline"])
    assert all(s == "deadline:User_Requested_Stop" for s in planner.stats["status"])
    assert set(planner.stats["choice"]) <= {"iterate", "previous", "target", "hover"}


def test_a_cut_iterate_is_made_feasible_step_by_step():
    cfg = ScenarioConfig()
    planner = RecedingHorizonPlanner(horizon=4, deadline_s=math.inf)
    p0 = np.array([[40.0, 40.0, 30.0], [160.0, 40.0, 40.0], [100.0, 160.0, 50.0]])
    planner.reset(_state(cfg, p0), np.random.default_rng(0))
    wild = p0[None] + np.array([30.0, -50.0, 400.0]) * np.arange(1, 5)[:, None, None]
    plan = planner._feasible_plan(p0, wild)
    path = np.concatenate([p0[None], plan])
    assert np.linalg.norm(np.diff(path, axis=0), axis=-1).max() <= cfg.step_m
    assert in_zone(plan, cfg).all()


def test_ipopt_stopped_at_a_past_instant_returns_its_start_as_a_cut_iterate():
    cfg = ScenarioConfig()
    planner = RecedingHorizonPlanner(horizon=2, deadline_s=math.inf)
    p0 = np.array([[40.0, 40.0, 30.0], [160.0, 40.0, 40.0], [100.0, 160.0, 50.0]])
    planner.reset(_state(cfg, p0), np.random.default_rng(0))
    start = np.repeat(p0[None], 2, axis=0)
    plan, lam, info = planner._nlp.solve(start, None, stop_at=-math.inf)
    assert info["cut"] and not info["success"] and info["status"] == "User_Requested_Stop"
    assert lam is None and plan is not None
    np.testing.assert_allclose(plan, start, atol=1e-6)  # stopped at iteration 0
    plan, lam, info = planner._nlp.solve(start, None)  # the next solve is not stopped
    assert info["success"] and not info["cut"] and lam is not None


def test_the_default_deadline_is_a_share_of_the_slot():
    cfg = ScenarioConfig(slot_duration_s=0.5)
    planner = RecedingHorizonPlanner(horizon=1)
    assert planner.deadline_s == DEADLINE_SHARE * 1.0  # before reset: the default slot
    planner.reset(_state(cfg, _spread(cfg)), np.random.default_rng(0))
    assert planner.deadline_s == DEADLINE_SHARE * 0.5
    fixed = RecedingHorizonPlanner(horizon=1, deadline_s=0.3)
    fixed.reset(_state(cfg, _spread(cfg)), np.random.default_rng(0))
    assert fixed.deadline_s == 0.3


@pytest.mark.parametrize("value", [0, 0.0, -1.0, float("nan"), -math.inf, True, "0.5", [0.5]])
def test_bad_deadlines_are_refused_naming_the_field(value):
    with pytest.raises(ValueError, match=r"^deadline_s=.* is invalid: must be None or a number in"):
        RecedingHorizonPlanner(deadline_s=value)


@pytest.mark.parametrize("value", [1, "yes", None, 0.0])
def test_bad_size_rules_are_refused_naming_the_field(value):
    with pytest.raises(ValueError, match=r"^size_rule=.* is invalid"):
        RecedingHorizonSettings(size_rule=value)


def test_a_policy_string_reaches_the_deadline():
    from evaluation.policies import PolicyError, parse_policy

    planner = parse_policy("receding-horizon:deadline_s=0.25,size_rule=false").make()
    assert planner.settings.deadline_s == 0.25 and planner.settings.size_rule is False
    with pytest.raises(PolicyError, match="deadline_s"):
        parse_policy("receding-horizon:deadline_s=0").make()


# -- the size rule --------------------------------------------------------------------------------
_SCALE = tuple(SCALE_OPTIONS[f] for f in ("horizon", "max_ue_groups", "n_random_starts"))
_PAPER = (5, 64, 1)


@pytest.mark.parametrize(
    "kwargs, size, expected",
    [
        ({}, (3, 25), _PAPER),
        ({}, (6, 100), _PAPER),
        ({}, (10, SCALE_RULE_MIN_LINKS // 10 - 1), _PAPER),  # just below the rule
        ({}, (10, SCALE_RULE_MIN_LINKS // 10), _SCALE),  # from the rule on
        ({}, (20, 1000), _SCALE),
        ({"horizon": 5}, (20, 1000), (5, 32, 0)),  # a keyword is kept, even the default value
        ({"settings": RecedingHorizonSettings(max_ue_groups=48)}, (20, 1000), (3, 48, 0)),
        ({"score_steps": 4}, (20, 1000), (4, 32, 0)),  # horizon kept >= score_steps
        ({"size_rule": False}, (20, 1000), _PAPER),
        ({**SCALE_OPTIONS}, (3, 25), _SCALE),
    ],
)
def test_the_size_rule_picks_the_documented_structure(kwargs, size, expected):
    s = RecedingHorizonPlanner(**kwargs).settings_for(*size)
    assert (s.horizon, s.max_ue_groups, s.n_random_starts) == expected
    others = {f: getattr(s, f) for f in RecedingHorizonSettings.__dataclass_fields__}
    for f in ("horizon", "max_ue_groups", "n_random_starts"):
        others.pop(f)
    base = RecedingHorizonPlanner(**kwargs).requested_settings
    assert all(getattr(base, f) == v for f, v in others.items())  # nothing else changes


def test_the_settings_in_effect_follow_each_episodes_size():
    planner = RecedingHorizonPlanner(deadline_s=math.inf)
    big = ScenarioConfig(n_maps=4, n_ues=300).replace(**MOVING)
    rollout(planner, big, seed=0, steps=1)
    assert planner.settings.horizon == 3 and planner._nlp.h == 3
    rollout(planner, ScenarioConfig().replace(**MOVING), seed=0, steps=1)
    assert (
        planner.settings
        == planner.requested_settings
        == RecedingHorizonSettings(deadline_s=math.inf)
    )
    assert planner._nlp.h == 5 and planner.n_builds == 2  # the horizon is part of the build key


@pytest.mark.parametrize("size, field", [((0, 25), "n_maps"), ((3, -1), "n_ue_slots")])
def test_settings_for_refuses_bad_sizes(size, field):
    with pytest.raises(ValueError, match=f"^{field}="):
        RecedingHorizonPlanner().settings_for(*size)


# -- the first slot solved in reset ---------------------------------------------------------------
def test_the_first_slot_is_solved_in_reset_and_used_by_the_first_act():
    cfg = ScenarioConfig()
    planner = RecedingHorizonPlanner(horizon=2, deadline_s=math.inf)
    state = _state(cfg, _spread(cfg))
    planner.reset(state, np.random.default_rng(0))
    assert planner._pending is not None and planner.stats["status"] == []
    planner.act(state)
    assert planner._pending is None and planner.stats["iterations"][0] > 0
    # another state than reset's is planned from scratch: a multi-start again
    again = RecedingHorizonPlanner(horizon=2, deadline_s=math.inf)
    again.reset(state, np.random.default_rng(0))
    moved = _state(cfg, _spread(cfg) + np.array([3.0, 0.0, 0.0]))
    move = again.act(moved)
    assert again._pending is None
    assert np.linalg.norm(move, axis=1).max() <= cfg.step_m


def _spread(cfg: ScenarioConfig) -> np.ndarray:
    return np.array([[50.0, 50.0, 30.0], [100.0, 120.0, 40.0], [150.0, 60.0, 50.0]])[: cfg.n_maps]


def _state(cfg: ScenarioConfig, maps: np.ndarray) -> PlannerState:
    rng = np.random.default_rng(7)
    ues = np.concatenate([rng.uniform(60, 140, (cfg.n_ues, 2)), np.full((cfg.n_ues, 1), 1.5)], 1)
    return PlannerState(
        t=0,
        map_positions_m=np.asarray(maps, float),
        ue_positions_m=ues,
        ue_mask=np.ones(cfg.n_ues, bool),
        observation={},
        config=cfg,
    )
