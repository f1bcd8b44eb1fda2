"""The receding horizon's energy weight: a joule is worth ``energy_weight_bits_per_j`` bits."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from baselines.receding_horizon import (
    CLIMB_SMOOTHING_MPS,
    HorizonNLP,
    RecedingHorizonPlanner,
    RecedingHorizonSettings,
    _line,
)
from evaluation.policies import parse_policy
from mapopt import ScenarioConfig, energy
from mapopt.energy import (
    RotaryWingConfig,
    level_flight_power_w,
    slot_energy_j,
    vertical_power_w,
)
from mapopt.planning import PlannerState, rollout

MOVING = ScenarioConfig().replace(**{"mobility.model": "group_random_waypoint"})
CFG = ScenarioConfig(n_maps=2, n_ues=6)
_IPOPT = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}
P0 = np.array([[60.0, 60.0, 40.0], [140.0, 120.0, 60.0]])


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


def _hand_slot_energy_j(path: np.ndarray, dt: float, cfg: RotaryWingConfig) -> np.ndarray:
    """(T, M) energy of a path (T+1, M, 3) from the public power laws (Eq. (12) + W v_z)."""
    step = np.diff(path, axis=0)
    v = np.hypot(step[..., 0], step[..., 1]) / dt
    return (level_flight_power_w(v, cfg) + vertical_power_w(step[..., 2] / dt, cfg)) * dt


# -- weight 0 is today's planner --------------------------------------------------------------
def test_weight_zero_flies_todays_plans_bit_for_bit():
    runs = []
    for planner in (
        # no wall-clock deadline: a loaded machine must not change a plan (bit-for-bit claim)
        RecedingHorizonPlanner(horizon=2, deadline_s=float("inf")),
        parse_policy(
            "receding-horizon:horizon=2,energy_weight_bits_per_j=0.0,deadline_s=inf"
        ).make(),
    ):
        runs.append(rollout(planner, MOVING, seed=4, steps=5).map_positions_m)
        assert planner._nlp.energy_weight is None and planner._nlp.power_w == []
    assert np.array_equal(runs[0], runs[1])


# -- the NLP's energy term is the numpy law -----------------------------------------------------
def _energy_nlp(
    horizon: int = 2, model: RotaryWingConfig | None = None
) -> tuple[HorizonNLP, float]:
    model = RotaryWingConfig() if model is None else model
    nlp = HorizonNLP(CFG, 2, 6, horizon, _IPOPT, move_weight=1e-4, energy_model=model)
    state = _state(CFG, P0)
    ue_pred = np.repeat(state.ue_positions_m[None], horizon, axis=0)
    demand = np.full(6, CFG.traffic.demand_mean_bps)
    snr, se, served = nlp.surrogate.mbs_terms(ue_pred, demand)
    sep = np.zeros((len(nlp.pairs), horizon))
    nlp.set_parameters(P0, ue_pred, np.ones(6), demand, snr, se, served, sep, _SURR)
    return nlp, float(demand.sum())


_SURR = RecedingHorizonSettings().surrogate
# (2 steps, 2 MAPs, 3) displacements: level flight, a fast climb, a descent, a mixed move
_SMOOTH_STEPS = np.array(
    [
        [[4.0, 0.0, 0.0], [1.0, 1.0, 4.5]],
        [[-2.0, 3.0, -2.0], [2.0, -2.0, 3.0]],
    ]
)


def _at(nlp: HorizonNLP, plan: np.ndarray) -> list:
    """Opti value assignments: the plan (H, M, 3) as the decision, P0 as the start."""
    return [x == p.T for x, p in zip(nlp.X, plan, strict=True)] + [nlp.P0 == P0.T]


def _objective(nlp: HorizonNLP, plan: np.ndarray, weight: float) -> float:
    nlp.opti.set_value(nlp.energy_weight, weight)
    return float(nlp.opti.value(nlp.opti.f, _at(nlp, plan)))


def test_nlp_energy_term_equals_the_numpy_law_at_smooth_points():
    nlp, norm = _energy_nlp()
    plan = P0[None] + np.cumsum(_SMOOTH_STEPS, axis=0)  # (H, M, 3)
    path = np.concatenate([P0[None], plan])
    dt = CFG.slot_duration_s
    want_w = slot_energy_j(path, dt) / dt  # (H, M), exact law
    o = nlp.opti
    got_w = np.stack([np.asarray(o.value(p, _at(nlp, plan))).ravel() for p in nlp.power_w])
    # the smooth climb term lies above W max(v_z, 0) by W (sqrt(v_z^2 + w^2) - |v_z|) / 2: W w / 2
    # in level flight, under 0.02 W at |v_z| >= 2 m/s; the horizontal floor moves it 1.4e-4 W
    vz = np.diff(path, axis=0)[..., 2] / dt
    w2 = CLIMB_SMOOTHING_MPS**2
    smoothing_w = RotaryWingConfig().weight_n * (np.sqrt(vz * vz + w2) - np.abs(vz)) / 2
    assert smoothing_w[0, 0] == pytest.approx(0.5) and np.sort(smoothing_w.ravel())[-2] < 0.02
    np.testing.assert_allclose(got_w, want_w + smoothing_w, rtol=0, atol=2e-4)
    # in the objective: weight x (sum over steps and MAPs of E) / (norm x dt), over H
    w = 3e7
    diff = _objective(nlp, plan, w) - _objective(nlp, plan, 0.0)
    energy_j = got_w.sum() * dt
    assert diff == pytest.approx(w * energy_j / (norm * dt) / nlp.h, rel=1e-9)


@pytest.mark.parametrize("vertical_model", ["signed", "none"])
def test_nlp_energy_term_of_the_smooth_vertical_models_is_the_law(vertical_model):
    """``signed`` and ``none`` need no smoothing: only the horizontal floor remains."""
    model = RotaryWingConfig(vertical_model=vertical_model)
    nlp, _ = _energy_nlp(model=model)
    plan = P0[None] + np.cumsum(_SMOOTH_STEPS, axis=0)
    path = np.concatenate([P0[None], plan])
    got_w = np.stack([np.asarray(nlp.opti.value(p, _at(nlp, plan))).ravel() for p in nlp.power_w])
    dt = CFG.slot_duration_s
    np.testing.assert_allclose(got_w, slot_energy_j(path, dt, model) / dt, rtol=0, atol=2e-4)


def test_nlp_energy_term_is_differentiable_at_hover():
    nlp, _ = _energy_nlp()
    o = nlp.opti
    o.set_value(nlp.energy_weight, 1e8)
    at = _at(nlp, np.repeat(P0[None], nlp.h, axis=0))
    grad = ca.DM(o.value(ca.gradient(o.f, o.x), at)).full()
    hess = ca.DM(o.value(ca.hessian(o.f, o.x)[0], at)).full()  # IPOPT's exact Hessian, M <= 3
    assert np.all(np.isfinite(grad)) and np.all(np.isfinite(hess))
    # hover power in the NLP: the exact one plus W w / 2 of the smooth climb term (v_z = 0)
    power = np.asarray(o.value(nlp.power_w[0], at)).ravel()
    cfg = RotaryWingConfig()
    want = cfg.hover_power_w + cfg.weight_n * CLIMB_SMOOTHING_MPS / 2
    np.testing.assert_allclose(power, want, rtol=0, atol=2e-4)


def test_the_weight_is_a_parameter_and_weight_zero_builds_no_term():
    nlp, _ = _energy_nlp()
    assert nlp.energy_weight is not None and len(nlp.power_w) == nlp.h
    plain = HorizonNLP(CFG, 2, 6, 2, _IPOPT, move_weight=1e-4)
    assert plain.energy_weight is None
    state = _state(CFG, P0)
    ue_pred = np.repeat(state.ue_positions_m[None], 2, axis=0)
    demand = np.full(6, 1e9)
    snr, se, served = plain.surrogate.mbs_terms(ue_pred, demand)
    args = (P0, ue_pred, np.ones(6), demand, snr, se, served, np.zeros((1, 2)), _SURR)
    with pytest.raises(ValueError, match="^energy_weight_bits_per_j=1.0 is invalid"):
        plain.set_parameters(*args, energy_weight_bits_per_j=1.0)
    # a planner whose weight changes keeps its NLP; from 0 to a weight it rebuilds
    planner = RecedingHorizonPlanner(horizon=2, energy_weight_bits_per_j=1e7)
    planner.reset(state, np.random.default_rng(0))
    planner.settings = dataclasses.replace(planner.settings, energy_weight_bits_per_j=3e7)
    planner.reset(state, np.random.default_rng(0))
    assert planner.n_builds == 1
    planner.settings = dataclasses.replace(planner.settings, energy_weight_bits_per_j=0.0)
    planner.reset(state, np.random.default_rng(0))
    assert planner.n_builds == 2 and planner._nlp.energy_weight is None


# -- the exact scores ---------------------------------------------------------------------------
def _planner_and_plans(weight: float, continuation: int):
    cfg = ScenarioConfig(n_maps=3, n_ues=25)
    p0 = np.array([[40.0, 40.0, 30.0], [160.0, 40.0, 40.0], [100.0, 160.0, 50.0]])
    planner = RecedingHorizonPlanner(
        horizon=3, continuation_slots=continuation, energy_weight_bits_per_j=weight
    )
    state = _state(cfg, p0)
    planner.reset(state, np.random.default_rng(0))
    ue_pred = planner._predict(state)
    rng = np.random.default_rng(3)
    plans = [np.repeat(p0[None], 3, axis=0)]  # hover
    for _ in range(3):  # random walks of at most step_m per slot, climbs and descents
        d = rng.normal(0, 1, (3, 3, 3))
        d *= cfg.step_m * rng.uniform(0.3, 1.0, (3, 3, 1)) / np.linalg.norm(d, axis=-1)[..., None]
        plans.append(np.clip(p0 + np.cumsum(d, axis=0), 15, 110))
    goal = p0 + np.array([[30.0, 0.0, 20.0], [0.0, -30.0, -5.0], [12.0, 16.0, 0.0]])
    return planner, plans, ue_pred, state, goal, p0


@pytest.mark.parametrize("weight", [1e6, 3e7])
def test_exact_scores_subtract_the_weight_times_the_energy(weight):
    base, plans, ue_pred, state, goal, p0 = _planner_and_plans(0.0, 0)
    priced, *_ = _planner_and_plans(weight, 0)
    without = base._exact_scores(plans, ue_pred, state.ue_mask, goal, p0)
    with_w = priced._exact_scores(plans, ue_pred, state.ue_mask, goal, p0)
    gamma, dt = priced.settings.discount, state.config.slot_duration_s
    for i, plan in enumerate(plans):
        e = _hand_slot_energy_j(np.concatenate([p0[None], plan]), dt, RotaryWingConfig())
        charge = weight * (e.sum(axis=1) @ gamma ** np.arange(3)) / dt
        assert with_w[i] == pytest.approx(without[i] - charge, rel=1e-12, abs=1e-3)
    assert without[1] != with_w[1]


def test_exact_scores_charge_each_continuation_its_own_energy():
    """With the continuation the better base policy is chosen net of its energy."""
    weight, big_l = 3e7, 20
    planner, plans, ue_pred, state, goal, p0 = _planner_and_plans(weight, big_l)
    got = planner._exact_scores(plans, ue_pred, state.ue_mask, goal, p0)
    cfg, s = state.config, planner.settings
    gamma, dt, model = s.discount, cfg.slot_duration_s, RotaryWingConfig()
    demand = np.full((1, 25), cfg.traffic.demand_mean_bps)

    def rate(maps, ues):
        return planner._model.evaluate(maps[None], ues[None], demand, state.ue_mask[None])

    def net(path, ues_per_slot, first):  # sum of gamma^t (R_t - weight E_t / dt)
        e = _hand_slot_energy_j(path, dt, model).sum(axis=1)
        r = np.array(
            [rate(m, u).sum_rate_bps[0] for m, u in zip(path[1:], ues_per_slot, strict=True)]
        )
        return float((r - weight * e / dt) @ gamma ** np.arange(first, first + len(r)))

    for i, plan in enumerate(plans):
        value = net(np.concatenate([p0[None], plan]), ue_pred, 0)
        end, ues_end = plan[-1], [ue_pred[-1]] * big_l
        hover = net(np.repeat(end[None], big_l + 1, axis=0), ues_end, 3)
        fly = net(np.concatenate([end[None], _line(end, goal, cfg.step_m, big_l)]), ues_end, 3)
        assert got[i] == pytest.approx(value + max(hover, fly), rel=1e-9)


def test_scores_need_the_start_to_charge_energy():
    planner, plans, ue_pred, state, goal, _ = _planner_and_plans(1e7, 0)
    with pytest.raises(ValueError, match="p0"):
        planner._exact_scores(plans, ue_pred, state.ue_mask, goal)


# -- what the weight does -----------------------------------------------------------------------
@pytest.mark.slow
def test_a_large_weight_spends_less_energy_on_a_seeded_rollout():
    spent = {}
    for weight in (0.0, 1e8):
        planner = RecedingHorizonPlanner(horizon=3, energy_weight_bits_per_j=weight)
        run = rollout(planner, MOVING, seed=2, steps=20)
        spent[weight] = float(slot_energy_j(run.map_positions_m, 1.0).sum())
        assert run.violations.sum() == 0
    assert spent[1e8] < spent[0.0]


def test_one_law_drives_the_nlp_and_the_scores(monkeypatch):
    """Doubling mapopt.energy.slot_power_w doubles the NLP's power and the scores' charge."""
    nlp, _ = _energy_nlp()
    plan = P0[None] + np.cumsum(_SMOOTH_STEPS, axis=0)
    at = _at(nlp, plan)
    before = float(nlp.opti.value(nlp.power_w[0], at)[0])
    base, plans, ue_pred, state, goal, p0 = _planner_and_plans(0.0, 0)
    priced, *_ = _planner_and_plans(1e7, 0)
    charge = base._exact_scores(plans, ue_pred, state.ue_mask, goal, p0) - priced._exact_scores(
        plans, ue_pred, state.ue_mask, goal, p0
    )
    law = energy.slot_power_w
    monkeypatch.setattr(energy, "slot_power_w", lambda *a, **k: 2.0 * law(*a, **k))
    doubled, _ = _energy_nlp()
    again = float(doubled.opti.value(doubled.power_w[0], _at(doubled, plan))[0])
    assert again == pytest.approx(2 * before)
    charge2 = base._exact_scores(plans, ue_pred, state.ue_mask, goal, p0) - priced._exact_scores(
        plans, ue_pred, state.ue_mask, goal, p0
    )
    np.testing.assert_allclose(charge2, 2 * charge, rtol=1e-9)


# -- settings and policy strings ----------------------------------------------------------------
@pytest.mark.parametrize("bad", [-1.0, -1e-9, math.nan, math.inf, -math.inf, True, "1e7"])
def test_bad_weights_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match="^energy_weight_bits_per_j="):
        RecedingHorizonSettings(energy_weight_bits_per_j=bad)
    with pytest.raises(ValueError, match="^energy_weight_bits_per_j="):
        RecedingHorizonPlanner(energy_weight_bits_per_j=bad)


@pytest.mark.parametrize("bad", [None, "climb_only", {"weight_n": 20.0}])
def test_bad_energy_models_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match="^energy_model="):
        RecedingHorizonSettings(energy_model=bad)


def test_the_policy_string_reaches_the_setting():
    planner = parse_policy("receding-horizon:energy_weight_bits_per_j=1e7,horizon=2").make()
    assert planner.settings.energy_weight_bits_per_j == 1e7
    assert planner.settings.energy_model == RotaryWingConfig()
    planner.reset(_state(CFG, P0), np.random.default_rng(0))
    assert planner._nlp.energy_weight is not None
    flat = RotaryWingConfig(vertical_model="none")
    assert RecedingHorizonPlanner(energy_model=flat).settings.energy_model is flat
