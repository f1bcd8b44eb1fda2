"""A certified upper bound on the sum-rate of one snapshot, beside :func:`solve_snapshot`.

:func:`bound_snapshot` bounds ``max`` over MAP placements in a region of the sum-rate
:func:`mapopt.evaluate_snapshot` computes (mean channel) for fixed UEs and demands, or,
given the slot's channel draws, of the realised sum-rate
:meth:`mapopt.network.NetworkModel.evaluate` computes with them, by a chain of
relaxations, each an inequality proved in ``docs/optimality.md``:

1. interference dropped (SINR <= SNR: inter-cell, intra-cell leakage, idle MAPs);
2. any association that respects capacity (and, under ``coverage_max_snr``, the
   aperture) instead of deferred acceptance, fractional shares allowed;
3. the region cut into boxes (cells), each UE-cell link budget bounded by its best
   point (distance and elevation intervals; the LoS mixture is monotone in elevation;
   the cell can cover a UE if any of its points can; under the TR 36.777 laws, step 9
   of the doc, each state's least loss and the LoS probability's range over the box of
   distances and heights, from the laws' monotonicity);
4. a mixed-integer programme over the cells (``scipy.optimize.milp``, HiGHS), whose dual
   bound is the certificate;
5. optionally (``interference_rows``, boxes of one MAP each), rows that give back part of
   step 1: per UE a lower bound on the other MAPs' interference (each cell's least
   received power), and the rate capped by the concave envelope of its Shannon rate in it;
6. with a city and ``link.los_mode='geometry'`` (step 8 of the doc), each MAP link over a
   cell in the better of the LoS and NLoS states, unless one building provably blocks
   every segment from the UE to the cell (then NLoS): sound for every placement in the
   region, those inside buildings included, so for the feasible ones.

Before any programme the certificate is the assignment bound (step 0 of the doc: each
MAP's box as one cell, capacity as a b-matching), which holds at any scale. The cells
the programme's optimum uses are then split (branch and bound) and the programme solved
again until the gap to the best placement found (evaluated exactly, and with a city
outside its buildings; improved by a local search on the exact model) is below
``gap_target`` or the time budget ends.

:func:`bound_episode` bounds every (or a stated subsample of the) slot(s) of a seeded
episode: the slot's UEs, demands and draws, and per MAP the box it can have reached from
its start under C4 and C5 (:func:`reachable_region`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, linear_sum_assignment, milp

from baselines.checks import MAX_SEED
from baselines.simple import HoverPlanner
from baselines.snapshot import kmeans_placement, network_model, solve_snapshot
from mapopt import channel
from mapopt.city import inside_buildings, scenario_city
from mapopt.config import MAX_SLOTS, TR36777_MAX_HEIGHT_M, TR36777_MIN_HEIGHT_M, ScenarioConfig
from mapopt.network import ChannelDraws, spectral_efficiency
from mapopt.planning import rollout, rollout_bytes
from mapopt.snapshot import evaluate_snapshot
from mapopt.units import db_to_linear, thermal_noise_dbm
from mapopt.validation import (
    MAX_COORDINATE_M,
    AnyOf,
    Boolean,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Real,
    Vector,
    as_demands,
    as_float_array,
    as_positions,
    check_memory,
    invalid,
    invalid_type,
    validate,
)

__all__ = [
    "BOUND_CONSTRAINTS",
    "EPISODE_CONSTRAINTS",
    "BoundResult",
    "EpisodeBound",
    "bound_episode",
    "bound_snapshot",
    "episode_slots",
    "reachable_region",
    "unsupported",
]

#: Most programmes of one call with ``max_programmes`` (its deterministic work limit), and
#: the branch-and-bound nodes HiGHS may explore in each of them.
MAX_PROGRAMMES = 1000
NODE_LIMIT = 200
#: Edge (m) of the first cells the region is cut into (fewer where the box is thin).
INITIAL_CELL_M = 25.0
#: Cells of one box at the start, at most (the edge grows to keep within it).
MAX_INITIAL_CELLS = 4096
#: Largest partition: cells x UEs link bounds (8 bytes each, a few copies).
MAX_CELL_LINKS = 2 * 10**6
#: Largest first partition that is solved at all (cells x UEs): at (20, 1000) a first
#: programme of 1.93e6 links (1930 cells of reachable boxes at slot 12) ran for over 40
#: minutes inside HiGHS under the harness's work limit, which counts nodes and has no
#: clock; the largest the studies solve is (6, 100)'s 1.92e5 (about 95 s for a slot).
#: A size, not a time: the bound stays the same on any machine.
MAX_FIRST_PROGRAMME_LINKS = 5 * 10**5
#: A cell whose longest edge is below this is not split again (m).
MIN_CELL_M = 0.05
#: Safety margins of the certificate, on the safe side of floating-point rounding: a
#: link budget is raised by this many dB, an elevation widened by this many degrees,
#: and the programme's dual bound raised by this relative amount (HiGHS's tolerances).
SLACK_DB = 1e-6
SLACK_DEG = 1e-7
SLACK_REL = 1e-6
#: Interference lower bounds below this (in units of the MAP band's noise) are dropped from
#: the interference rows (step 7): dropping a term only lowers the interference counted.
INTERFERENCE_FLOOR = 1e-2
#: A move may be this much longer than ``step_m`` (``mapopt.kinematics``' tolerance on C5,
#: 1e-9, and rounding): the reachable boxes are widened by it.
REACH_SLACK_REL = 1e-6
#: With draws the MAPs differ: the KMeans and NLP incumbents are tried in every order of
#: the MAPs up to this many MAPs (M! orders), beyond it in one order (nearest boxes).
MAX_PERMUTED_MAPS = 5
#: The local search on the exact model (:meth:`_Problem.local_search`): first step, least
#: step (m) and most rounds (each one batch of moves scored by the exact model).
SEARCH_STEP_M = 8.0
SEARCH_MIN_STEP_M = 0.25
SEARCH_ROUNDS = 40
#: Joint random moves of every MAP per round, beside the single-MAP axis moves.
SEARCH_JOINT_MOVES = 8
#: Most placement x UE x MAP link evaluations of one search (fewer rounds at scale: at
#: (20, 1000) one round scores 128 placements, about 1.5 s).
SEARCH_MAX_LINKS = 10**7

#: A TR 36.777 LoS probability range is widened by this much on each side (rounding of the
#: law at the cell's corners against its value at a point inside).
TR_PROBABILITY_SLACK = 1e-12

#: Depth (m) a point must lie inside a building's prism (and inside the area) for the
#: geometric NLoS proof of step 8 to count it: far above the rounding of ``los_mask``.
GEOMETRY_SLACK_M = 1e-6
#: Lattice points per axis of a MAP's box where a placement inside a building that cannot
#: be lifted onto the roof within the box is moved to (the nearest one outside).
FREE_LATTICE_POINTS = 9

#: The fields of :class:`ChannelDraws` that are (K, M) (one per MAP link); the rest (K,).
_MAP_DRAWS = ("shadow_map", "los_uniform_map", "fading_map")

#: The checks of :func:`bound_snapshot`'s scalar arguments.
BOUND_CONSTRAINTS: dict[str, Constraint] = {
    "config": Optional(InstanceOf(ScenarioConfig)),
    "n_maps": Integer(1, 10**4),
    "time_budget_s": Real(0, 86_400, closed="right"),
    "gap_target": Real(0, 1e6),
    "seed": Integer(0, MAX_SEED),
    "max_programmes": Optional(Integer(1, MAX_PROGRAMMES)),
    "interference_rows": Boolean(),
}

#: The checks of :func:`bound_episode`'s scalar arguments (``slots`` is checked against
#: ``steps``).
EPISODE_CONSTRAINTS: dict[str, Constraint] = {
    "config": Optional(InstanceOf(ScenarioConfig)),
    "seed": Integer(0),
    "steps": Integer(1, MAX_SLOTS),
    "time_budget_s": Real(0, 86_400, closed="right"),
    "gap_target": Real(0, 1e6),
    "max_programmes": Optional(Integer(1, MAX_PROGRAMMES)),
    "interference_rows": Boolean(),
}


@dataclass(frozen=True)
class BoundResult:
    """A certified upper bound on one snapshot's sum-rate and the best placement found."""

    bound_bps: float
    """Upper bound on the sum-rate of every placement in the region (mean channel, or
    realised with the draws given)."""
    best_placement_m: np.ndarray
    """(M, 3) the best placement found, inside the region."""
    best_sum_rate_bps: float
    """``evaluate_snapshot`` of ``best_placement_m`` (with draws: ``NetworkModel.evaluate``
    with them): a feasible value, <= ``bound_bps``."""
    gap: float
    """``bound_bps / best_sum_rate_bps - 1`` (0 when both are 0, inf when only best is)."""
    cells: int
    """Cells of the final partition of the region."""
    iterations: int
    """Mixed-integer programmes solved."""
    proven: bool
    """Whether ``gap <= gap_target``."""
    elapsed_s: float
    """Wall time of the call."""


def bound_snapshot(
    ue_positions_m: Any,
    demands_bps: Any,
    n_maps: int,
    config: ScenarioConfig | None = None,
    *,
    region: Any = None,
    time_budget_s: float = 10.0,
    gap_target: float = 0.01,
    seed: int = 0,
    start_m: Any = None,
    draws: ChannelDraws | None = None,
    max_programmes: int | None = None,
    interference_rows: bool = False,
) -> BoundResult:
    """Certified upper bound on ``max`` over placements of ``evaluate_snapshot``'s sum-rate.

    ``ue_positions_m`` (K, 3), or (K, 2) at the config's UE height; ``demands_bps`` (K,);
    ``n_maps`` M >= 1. ``region``: None (every MAP anywhere in the config's zone), a box
    (2, 3) ``[low, high]`` shared by all MAPs, or (M, 2, 3) one box per MAP (a reachable
    set); every box above every UE. ``start_m``: None, or placements (M, 3) or (P, M, 3)
    inside the region evaluated as incumbents (e.g. ``solve_snapshot``'s). ``seed`` drives
    the KMeans incumbent. Stops when ``gap <= gap_target`` or after ``time_budget_s``
    (one programme may overrun it by its own time limit's slack). ``max_programmes``: a
    work limit instead of the time budget (which is then not read): at most that many
    programmes, each of at most :data:`NODE_LIMIT` branch-and-bound nodes, so the same call
    gives the same bound on any machine under any load (the time budget's bound depends on
    how far the search got). ``interference_rows``: add the rows that count a lower bound
    on the interference of the other MAPs (``docs/optimality.md``, step 7): sound, and they
    lower the bound of a programme solved to the end, but they make each programme slower
    and, at the zone's cells, lower nothing (measured there), so they are off by default;
    they apply where each box holds one MAP (with draws, or a region of one box per MAP),
    not to a box shared by several MAPs. Both air-to-ground models are bounded; under
    the TR 36.777 laws (``map_radio.air_to_ground_model`` ``tr36777_*``, step 9 of
    ``docs/optimality.md``) a region with heights outside their domain (22.5, 300] m is
    refused.
    With a city (``config.city``) every placement scored, ``best_placement_m`` included,
    lies outside its buildings (one inside is lifted onto the roof, or moved to a free
    point of its box; a region with no free point found is refused), and with
    ``link.los_mode='geometry'`` the exact model decides each link's LoS by the buildings;
    the bound covers every placement of the region (step 8 of ``docs/optimality.md``).

    ``draws``: None bounds the mean channel (``evaluate_snapshot``, ``rng=None``); a
    :class:`mapopt.network.ChannelDraws` of ONE scenario (arrays (K, M) for the MAP links
    and (K,) for the MBS links, or with the batch axis of 1 that ``draw_channel`` gives)
    bounds the realised sum-rate ``NetworkModel(config).evaluate(X, ues, demands, None,
    draws)``, what ``VectorEnv.step`` reports for a slot with these draws. The MAPs then
    differ (MAP i has the draws of column i): each gets its own copy of the cells, and
    ``link.shadowing_correlation='distance'`` (draws that depend on the MAP's path) is
    refused. A ``draws.los_map`` (the LoS states of the slot's own placement) is ignored:
    every other placement gets its states from the city.

    >>> import numpy as np
    >>> ues = np.array([[40.0, 40.0], [45.0, 50.0], [150.0, 160.0], [160.0, 150.0]])
    >>> res = bound_snapshot(ues, np.full(4, 1e9), n_maps=2)
    >>> res.best_sum_rate_bps <= res.bound_bps <= 4e9 * (1 + 1e-6), res.best_placement_m.shape
    (True, (2, 3))
    """
    t0 = time.perf_counter()
    given = dict(config=config, n_maps=n_maps, time_budget_s=time_budget_s,
                 gap_target=gap_target, seed=seed, max_programmes=max_programmes,
                 interference_rows=interference_rows)  # fmt: skip
    args = {name: validate(name, given[name], c) for name, c in BOUND_CONSTRAINTS.items()}
    cfg = ScenarioConfig() if args["config"] is None else args["config"]
    m, budget, target = args["n_maps"], args["time_budget_s"], args["gap_target"]
    work = args["max_programmes"]
    _check_supported(cfg, draws is not None)
    ues = as_positions("ue_positions_m", ue_positions_m, default_height_m=cfg.link.ue_height_m)
    demand = as_demands("demands_bps", demands_bps, ues.shape[0])
    boxes = _as_region(region, m, cfg, ues)
    slot_draws = _as_draws(draws, ues.shape[0], m)
    starts = _as_starts(start_m, m, boxes)
    if slot_draws is not None:  # the MAPs differ by their draws: one box (cells) per MAP
        boxes = np.repeat(boxes, m // boxes.shape[0], axis=0)
    # the interference rows count each MAP apart: boxes of one MAP (a shared box's MAPs
    # are counted per cell, step 4, and go without them)
    prob = _Problem(cfg, ues, demand, boxes, m, slot_draws, args["interference_rows"])
    incumbents = list(starts)
    # KMeans, and with a city the map-aware target rule too (each outside the buildings)
    aware = (False, True) if prob.city is not None else (False,)
    kms = [kmeans_placement(ues, m, cfg, args["seed"], map_aware=a) for a in aware]
    for km in kms if ues.shape[0] else []:  # (no UE: no clusters to place)
        if boxes.shape[0] == 1:
            incumbents.append(np.clip(km, boxes[0, 0], boxes[0, 1]))
        elif slot_draws is not None:
            incumbents.extend(_orders(km, boxes))
    incumbents.append(np.broadcast_to(boxes[:, 0], (m, 3)).copy())  # the lowest corner
    best_pos, best = prob.best_of(np.stack(incumbents))  # moved out of the buildings
    if not math.isfinite(best):
        raise invalid(
            "region",
            boxes.tolist(),
            "boxes with room outside the buildings of the config's city (no placement "
            "found outside them: the MAPs cannot be anywhere in it)",
        )

    lo, hi, grp = prob.initial_cells()
    bound = min(prob.demand_cap(), prob.assignment_bound())
    deadline = t0 + budget if work is None else math.inf
    if _gap(bound, best) > target:  # a local search on the exact model from the best start
        best_pos, best = prob.local_search(best_pos, best, args["seed"], deadline)
    # a first partition past MAX_FIRST_PROGRAMME_LINKS (the (20, 1000) scale: 20 boxes x
    # 320 cells x 1000 UEs) is not solved (its programme alone overruns any budget): the
    # certificate stays the assignment bound and the budget goes to the search
    programme = lo.shape[0] * max(prob.k, 1) <= MAX_FIRST_PROGRAMME_LINKS
    iterations = 0
    while True:
        gap = _gap(bound, best)
        left = budget - (time.perf_counter() - t0) if work is None else math.inf
        if gap <= target or left <= 0 or (work is not None and iterations >= work):
            break
        if not programme:
            iterations += 1
            cand = prob.local_search(best_pos, best, args["seed"] + iterations, deadline)
            if cand[1] <= best:
                break
            best_pos, best = cand
            continue
        sol = prob.solve(lo, hi, grp, left)
        iterations += 1
        if sol is None:  # timed out without a dual bound: keep the last certificate
            break
        bound = min(bound, sol.bound_bps)
        cand = prob.primal(sol, lo, hi, grp, best_pos)
        if _gap(bound, max(best, cand[1])) > target:  # the programme's point, searched
            cand = prob.local_search(*cand, args["seed"] + iterations, deadline)
        if cand[1] > best:
            best_pos, best = cand
        nlp_applies = _nlp_applies(boxes, ues, cfg) or (
            slot_draws is not None and _nlp_applies(boxes[:1], ues, cfg)
        )
        if iterations == 1 and nlp_applies and _gap(bound, best) > target:
            # not proven at once: the snapshot solver's NLP (no random start) as an incumbent
            nlp, _ = solve_snapshot(ues, demand, cfg, n_maps=m, seed=args["seed"],
                                    n_random_starts=0)  # fmt: skip
            if slot_draws is None:
                cand = prob.best_of(np.clip(nlp, boxes[0, 0], boxes[0, 1])[None])
            else:  # the mean-channel optimum, in every order of the MAPs
                cand = prob.best_of(np.stack(_orders(nlp, boxes)))
            if _gap(bound, max(best, cand[1])) > target:
                cand = prob.local_search(*cand, args["seed"], deadline)
            if cand[1] > best:
                best_pos, best = cand
        used = np.flatnonzero(sol.counts > 0.5)
        edge = np.max(hi[used] - lo[used], axis=1) if used.size else np.zeros(0)
        split = used[edge > MIN_CELL_M]
        if _gap(bound, best) <= target or split.size == 0:
            break
        if (lo.shape[0] + split.size) * max(prob.k, 1) > MAX_CELL_LINKS:
            break
        lo, hi, grp = _split(lo, hi, grp, split)
    if slot_draws is None:
        best = evaluate_snapshot(best_pos, ues, demand, cfg).sum_rate_bps
    else:
        best = prob.best_of(best_pos[None])[1]
    bound = max(bound, best)  # rounding only: the certificate never lies below a feasible value
    gap = _gap(bound, best)
    return BoundResult(
        bound_bps=float(bound),
        best_placement_m=best_pos,
        best_sum_rate_bps=float(best),
        gap=float(gap),
        cells=int(lo.shape[0]),
        iterations=iterations,
        proven=bool(gap <= target),
        elapsed_s=time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class EpisodeBound:
    """Certified bounds U(t) on the slots of one seeded episode (S bounded slots)."""

    seed: int
    """The episode's seed (``rollout``'s ``seed``): its UEs, demands and draws."""
    steps: int
    """The episode's length in slots."""
    slots: np.ndarray
    """(S,) int64, increasing: the bounded slots t, 0-based as ``Rollout.sum_rate_bps[t]``."""
    bound_bps: np.ndarray
    """(S,) U(t): no planner's realised sum-rate of slot t exceeds it (see
    :func:`bound_episode`)."""
    best_bps: np.ndarray
    """(S,) the best realised sum-rate found in slot t's reachable boxes, <= ``bound_bps``
    (each slot alone: the best placements of two slots need not be one flyable path)."""
    gap: np.ndarray
    """(S,) ``bound_bps / best_bps - 1``, the gap each certificate proves."""
    proven: np.ndarray
    """(S,) bool: ``gap <= gap_target``."""
    elapsed_s: np.ndarray
    """(S,) wall time of each slot's bound (the replay of the episode not included)."""

    def arrays(self) -> dict[str, np.ndarray]:
        """The (S,) arrays by field name (``slots`` .. ``elapsed_s``), as a sweep stores them."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), np.ndarray)}  # fmt: skip


def reachable_region(config: ScenarioConfig, start_m: Any, slot: int) -> np.ndarray:
    """(M, 2, 3) per-MAP boxes ``[low, high]`` holding every position MAP i can have when
    slot ``slot`` (0-based) is evaluated, from ``start_m`` (M, 3) in the zone under C4 and
    C5: ``VectorEnv.step`` moves before it evaluates, so slot t follows t + 1 moves, each
    at most ``step_m`` long (so at most ``step_m`` per axis), and every position is in the
    zone: ``start +- (t + 1) step_m`` per axis (widened by :data:`REACH_SLACK_REL`),
    intersected with the zone.

    >>> cfg = ScenarioConfig()
    >>> reachable_region(cfg, [[0.0, 100.0, 10.0]], 1)[0].tolist()
    [[0.0, 89.99999, 10.0], [10.00001, 110.00001, 20.00001]]
    """
    cfg = validate("config", config, InstanceOf(ScenarioConfig))
    slot = validate("slot", slot, Integer(0, MAX_SLOTS))
    start = as_positions("start_m", start_m)
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(hi))))
    if start.shape[0] < 1 or np.any(start < lo - tol) or np.any(start > hi + tol):
        raise invalid("start_m", start.tolist(), "(M, 3) positions inside the zone, M >= 1")
    reach = (slot + 1) * cfg.step_m * (1.0 + REACH_SLACK_REL)
    return np.stack([np.clip(start - reach, lo, hi), np.clip(start + reach, lo, hi)], axis=1)


def episode_slots(steps: int, slots: Any = None) -> np.ndarray:
    """The slots :func:`bound_episode` bounds, (S,) int64 increasing.

    ``None``: every slot ``0 .. steps - 1``; an int n in [1, steps]: the midpoints of n
    equal blocks of the episode, ``floor((2 i + 1) steps / (2 n))`` for i = 0 .. n - 1
    (so their mean estimates the episode's time average); a sequence of distinct slots
    in [0, steps - 1]: those, sorted.

    >>> episode_slots(1000, 4).tolist()
    [125, 375, 625, 875]
    """
    steps = validate("steps", steps, EPISODE_CONSTRAINTS["steps"])
    rule = AnyOf(Integer(1, steps), Vector(None, Integer(0, steps - 1)))
    value = validate("slots", slots, Optional(rule))
    count = steps if value is None else value if isinstance(value, int) else len(value)
    what = f"episode_slots(steps={steps}, slots={'None' if value is None else count})"
    check_memory(what, 8 * count, "bound fewer slots (slots=n)")
    if value is None:
        return np.arange(steps, dtype=np.int64)
    if isinstance(value, int):
        i = np.arange(value, dtype=np.int64)
        return (2 * i + 1) * steps // (2 * value)
    out = np.array(sorted(value), dtype=np.int64)
    if out.size == 0 or np.any(np.diff(out) == 0):
        raise invalid(
            "slots", list(value), f"a non-empty set of distinct slots in [0, {steps - 1}]"
        )
    return out


def bound_episode(
    config: ScenarioConfig | None,
    seed: int,
    steps: int,
    *,
    slots: Any = None,
    time_budget_s: float = 2.0,
    gap_target: float = 0.01,
    max_programmes: int | None = None,
    interference_rows: bool = False,
) -> EpisodeBound:
    """Certified upper bounds U(t) on the realised sum-rate of the slots of one episode.

    The episode is ``rollout(planner, config, seed, steps)``'s: its UEs, demands and
    channel draws depend on ``seed`` alone, whatever the planner does, so one replay with
    every MAP hovering gives them (``link.shadowing_correlation='distance'``, whose draws
    depend on the paths flown, is refused). ``slots``: which to bound
    (:func:`episode_slots`: None every slot, an int n the midpoints of n equal blocks, a
    sequence those); each is bounded by :func:`bound_snapshot` with the slot's active UEs,
    demands and draws, the per-MAP reachable boxes of :func:`reachable_region` from the
    env's start positions, ``time_budget_s`` per slot and ``gap_target``; the hover
    placement and the previous bounded slot's best are incumbents. ``max_programmes``: a
    deterministic work limit per slot instead of the time budget, ``interference_rows``
    the rows of step 7 (both as in :func:`bound_snapshot`).

    U(t) bounds ``Rollout.sum_rate_bps[t]`` of ANY planner, causal or not, whose MAPs start
    at the env's start positions and obey C4 and C5 (every planner ``rollout`` drives: the
    env enforces them), on this seed and config.

    >>> cfg = ScenarioConfig().replace(**{"mobility.model": "group_random_waypoint"})
    >>> ep = bound_episode(cfg, seed=0, steps=10, slots=2, time_budget_s=0.5)
    >>> ep.slots.tolist(), bool(np.all(ep.best_bps <= ep.bound_bps))
    ([2, 7], True)
    """
    given = dict(config=config, seed=seed, steps=steps, time_budget_s=time_budget_s,
                 gap_target=gap_target, max_programmes=max_programmes,
                 interference_rows=interference_rows)  # fmt: skip
    args = {name: validate(name, given[name], c) for name, c in EPISODE_CONSTRAINTS.items()}
    cfg = ScenarioConfig() if args["config"] is None else args["config"]
    check_memory(  # the replay keeps every slot, and slots=None lists them all
        f"bound_episode(steps={args['steps']}) with n_maps={cfg.n_maps}",
        rollout_bytes(cfg, args["steps"]) + 8 * args["steps"],
        "use fewer steps",
    )
    wanted = episode_slots(args["steps"], slots)
    _check_supported(cfg, with_draws=True)  # before the replay: the refusal costs nothing
    records: dict[int, tuple[np.ndarray, np.ndarray, ChannelDraws]] = {}
    keep = set(wanted.tolist())

    def record(t: int, env: Any, info: dict[str, Any]) -> None:
        if t not in keep:
            return
        mask = info["state"]["ue_mask"][0]
        ues = info["state"]["ue_positions_m"][0][mask]
        demand = info["demand_bps"][0][mask]
        draws = info["draws"]
        fields = {
            f.name: None if a is None else np.array(a[0][mask])
            for f in dataclasses.fields(ChannelDraws)
            for a in [getattr(draws, f.name)]
        }
        records[t] = (ues.copy(), demand.copy(), ChannelDraws(**fields))

    # the slots after the last bounded one change nothing before it: replay up to it
    run = rollout(HoverPlanner(), cfg, args["seed"], int(wanted[-1]) + 1, on_step=record)
    start = run.map_positions_m[0]
    m = start.shape[0]
    out: dict[str, list[Any]] = {k: [] for k in ("bound", "best", "gap", "proven", "time")}
    previous = start
    for t in wanted.tolist():
        ues, demand, draws = records[t]
        region = reachable_region(cfg, start, t)
        incumbents = np.stack([start, np.clip(previous, region[:, 0], region[:, 1])])
        res = bound_snapshot(
            ues, demand, m, cfg, region=region, draws=draws, start_m=incumbents,
            time_budget_s=args["time_budget_s"], gap_target=args["gap_target"],
            max_programmes=args["max_programmes"], interference_rows=args["interference_rows"],
        )  # fmt: skip
        previous = res.best_placement_m
        values = (res.bound_bps, res.best_sum_rate_bps, res.gap, res.proven, res.elapsed_s)
        for key, value in zip(out, values, strict=True):
            out[key].append(value)
    return EpisodeBound(
        seed=args["seed"],
        steps=args["steps"],
        slots=wanted,
        bound_bps=np.array(out["bound"], dtype=float),
        best_bps=np.array(out["best"], dtype=float),
        gap=np.array(out["gap"], dtype=float),
        proven=np.array(out["proven"], dtype=bool),
        elapsed_s=np.array(out["time"], dtype=float),
    )


def _nlp_applies(boxes: np.ndarray, ues: np.ndarray, cfg: ScenarioConfig) -> bool:
    """Whether solve_snapshot takes this snapshot: one shared box, UEs below the zone."""
    return boxes.shape[0] == 1 and ues.shape[0] > 0 and np.max(ues[:, 2]) < cfg.min_altitude_m


def _gap(bound: float, best: float) -> float:
    if best > 0:
        return max(bound / best - 1.0, 0.0)
    return 0.0 if bound <= 0 else math.inf


def unsupported(config: ScenarioConfig, with_draws: bool = True) -> str | None:
    """Why :func:`bound_snapshot` (``with_draws``: :func:`bound_episode`) refuses ``config``,
    the refusal's message; None where it bounds it. A caller that must not fail on such a
    config (the harness) asks first.

    >>> unsupported(ScenarioConfig()) is None
    True
    """
    cfg = validate("config", config, InstanceOf(ScenarioConfig))
    try:
        _check_supported(cfg, validate("with_draws", with_draws, Boolean()))
    except ValueError as err:
        return str(err)
    return None


def _check_supported(cfg: ScenarioConfig, with_draws: bool) -> None:
    """Refuse what the relaxation cannot bound soundly yet."""
    correlation = cfg.link.shadowing_correlation
    if with_draws and correlation != "independent":
        raise invalid(
            "config.link.shadowing_correlation",
            correlation,
            "'independent' for bound_snapshot with draws (with 'distance' a slot's shadowing "
            "depends on the path each MAP flew, so no draws hold for every placement)",
        )


def _as_draws(draws: Any, k: int, m: int) -> ChannelDraws | None:
    """``draws`` of one scenario with the batch axis of 1: (1, K, M) and (1, K) arrays."""
    if draws is None:
        return None
    if not isinstance(draws, ChannelDraws):
        raise invalid_type("draws", draws, "a mapopt.network.ChannelDraws or None")
    out: dict[str, np.ndarray] = {}
    for f in dataclasses.fields(ChannelDraws):
        value = getattr(draws, f.name)
        if value is None or f.name == "los_map":
            # the slot's geometric LoS holds for the slot's own placement only: every other
            # placement gets its state from the city (NetworkModel.evaluate computes it)
            continue
        name = f"draws.{f.name}"
        arr = as_float_array(name, value)
        shape = (k, m) if f.name in _MAP_DRAWS else (k,)
        if arr.shape == shape:
            arr = arr[None]
        if arr.shape != (1, *shape):
            raise ValueError(
                f"{name} must have shape {shape} or {(1, *shape)} (one scenario: K={k} UEs, "
                f"n_maps={m}), got {arr.shape}"
            )
        if f.name.startswith("fading"):
            bad = arr[arr < 0]
            if bad.size:
                raise invalid(name, float(bad[0]), "power gains >= 0 (an entry is negative)")
        if f.name.startswith("los_uniform"):
            bad = arr[(arr < 0) | (arr > 1)]
            if bad.size:
                raise invalid(name, float(bad[0]), "uniforms in [0, 1] (an entry is outside)")
        out[f.name] = arr
    return ChannelDraws(**out)


def _broadcast_draws(draws: ChannelDraws, batch: int) -> ChannelDraws:
    """(1, ...) draws as read-only (B, ...) views, for ``batch`` candidate placements."""
    return ChannelDraws(
        **{
            f.name: None if a is None else np.broadcast_to(a, (batch, *a.shape[1:]))
            for f in dataclasses.fields(ChannelDraws)
            for a in [getattr(draws, f.name)]
        }
    )


def _orders(placement: np.ndarray, boxes: np.ndarray) -> list[np.ndarray]:
    """``placement`` (M, 3) with its rows handed to the MAPs (boxes (M, 2, 3)) in every
    order (M <= :data:`MAX_PERMUTED_MAPS`; else the order of least distance to the boxes),
    each row clipped into its MAP's box."""
    m = placement.shape[0]
    lo, hi = boxes[:, 0], boxes[:, 1]
    if m <= MAX_PERMUTED_MAPS:
        orders = [list(p) for p in itertools.permutations(range(m))]
    else:  # distance of row r to box i, the assignment of least total
        gap = np.maximum(lo[None] - placement[:, None], placement[:, None] - hi[None])
        cost = np.linalg.norm(np.maximum(gap, 0.0), axis=2)  # (rows, MAPs)
        rows, maps = linear_sum_assignment(cost)
        order = np.empty(m, int)
        order[maps] = rows
        orders = [list(order)]
    return [np.clip(placement[o], lo, hi) for o in orders]


def _as_region(region: Any, m: int, cfg: ScenarioConfig, ues: np.ndarray) -> np.ndarray:
    """(G, 2, 3) boxes: one shared by every MAP (G = 1) or one per MAP (G = M)."""
    if region is None:
        arr = np.array([[cfg.zone_low_m, cfg.zone_high_m]], dtype=float)
    else:
        arr = as_float_array("region", region)
        if arr.shape == (2, 3):
            arr = arr[None]
        elif arr.shape != (m, 2, 3):
            raise ValueError(f"region must have shape (2, 3) or (n_maps, 2, 3), got {arr.shape}")
    if np.any(np.abs(arr) > MAX_COORDINATE_M):
        raise invalid("region", arr.tolist(), f"within +-{MAX_COORDINATE_M:g} m on every axis")
    if np.any(arr[:, 0] > arr[:, 1]):
        raise invalid("region", arr.tolist(), "boxes [low, high] with low <= high on every axis")
    model = cfg.map_radio.air_to_ground_model
    if model != "al_hourani" and (
        np.min(arr[:, 0, 2]) <= TR36777_MIN_HEIGHT_M or np.max(arr[:, 1, 2]) > TR36777_MAX_HEIGHT_M
    ):
        raise invalid(
            "region",
            arr.tolist(),
            f"heights in ({TR36777_MIN_HEIGHT_M:g}, {TR36777_MAX_HEIGHT_M:g}] m with "
            f"map_radio.air_to_ground_model={model!r} (the TR 36.777 laws' domain, where "
            "their interval bounds are proven)",
        )
    if ues.shape[0] and np.min(arr[:, 0, 2]) <= np.max(ues[:, 2]):
        raise invalid(
            "region",
            arr.tolist(),
            f"above every UE (lowest z > {float(np.max(ues[:, 2]))}: MAPs fly above the UEs)",
        )
    return arr


def _as_starts(start: Any, m: int, boxes: np.ndarray) -> list[np.ndarray]:
    if start is None:
        return []
    arr = as_float_array("start_m", start)
    if arr.shape == (m, 3):
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (m, 3):
        raise ValueError(f"start_m must have shape (n_maps, 3) or (P, n_maps, 3), got {arr.shape}")
    lo = np.broadcast_to(boxes[:, 0], (m, 3))
    hi = np.broadcast_to(boxes[:, 1], (m, 3))
    tol = 1e-9 * np.maximum(1.0, np.abs(boxes).max())
    if np.any(arr < lo - tol) or np.any(arr > hi + tol):
        raise invalid("start_m", arr.tolist(), "placements inside the region")
    return list(np.clip(arr, lo, hi))


@dataclass(frozen=True)
class _Interference:
    """The data of step 7's rows over the live cells (see :meth:`_Problem.solve`)."""

    jg: np.ndarray  # (n_i, 2) (UE, box) of each interference variable I_jg
    i_max: np.ndarray  # (n_i,) its upper bound (noise units)
    pairs: np.ndarray  # (Q,) the kept pairs (indices into ku, cu) with an envelope row
    which: np.ndarray  # (Q,) each row's I_jg
    rate_top: np.ndarray  # (Q,) the envelope at I_max (scaled rate, with a margin)
    slope: np.ndarray  # (Q,) its slope: scaled rate per noise unit
    top: np.ndarray  # (Q,) I_max of the row
    member: np.ndarray  # (P,) per kept pair, its I_jg (-1: none)
    inr: np.ndarray  # (K, C) interference lower bounds of the live cells (noise units)
    grp: np.ndarray  # (C,) box of each live cell
    cu: np.ndarray  # (P,) cell of each kept pair

    def add_rows(self, add, rhs: list, eq_rows: list, r: int, iw: int, iy: int, ii: int,
                 ix: int, it: int, c: int) -> int:  # fmt: skip
        """Append the rows of step 7; returns the next row index. ``it``: the first of the
        C transmit indicators t (idle MAPs silent), or 0: the counts n (idle MAPs transmit)."""
        n_i, q, p = self.jg.shape[0], self.pairs.size, self.cu.size
        # I_jg >= sum over the other boxes' cells c' of inr[j, c'] t_c'
        for t, (j, g) in enumerate(self.jg):
            cells = np.flatnonzero((self.grp != g) & (self.inr[j] > 0))
            add(np.full(cells.size, r + t), it + cells, self.inr[j, cells])
        add(r + np.arange(n_i), ii + np.arange(n_i), -np.ones(n_i))
        rhs.append(np.zeros(n_i))
        r += n_i
        # y - g(I_max) w + slope I <= slope I_max (the envelope, McCormick in w)
        rr = r + np.arange(q)
        add(rr, iy + self.pairs, np.ones(q))
        add(rr, iw + self.pairs, -self.rate_top)
        add(rr, ii + self.which, self.slope)
        rhs.append(self.slope * self.top)
        r += q
        # w_jc <= t_c (a MAP that serves transmits), t_c <= n_c
        add(r + np.arange(p), iw + np.arange(p), np.ones(p))
        add(r + np.arange(p), it + self.cu, -np.ones(p))
        rhs.append(np.zeros(p))
        r += p
        if it:
            add(r + np.arange(c), it + np.arange(c), np.ones(c))
            add(r + np.arange(c), np.arange(c), -np.ones(c))
            rhs.append(np.zeros(c))
            r += c
        # x_jg = the shares of UE j from box g's cells (binary: one MAP, all or nothing)
        hit = np.flatnonzero(self.member >= 0)
        add(r + self.member[hit], iw + hit, np.ones(hit.size))
        add(r + np.arange(n_i), ix + np.arange(n_i), -np.ones(n_i))
        eq_rows.append(r + np.arange(n_i))
        rhs.append(np.zeros(n_i))
        return r + n_i


@dataclass(frozen=True)
class _CellGeometry:
    """Intervals (K, C) over the points of each cell, per UE (step 3; the MAP's height for
    the TR 36.777 laws of step 9)."""

    h_min: np.ndarray  # horizontal distance (m): least
    h_max: np.ndarray  # and largest
    d_min: np.ndarray  # 3D distance (m), clipped at min_distance_m as the model does
    d_max: np.ndarray
    elev_lo: np.ndarray  # elevation (deg), widened by SLACK_DEG
    elev_hi: np.ndarray
    z_lo: np.ndarray  # the MAP's height above the ground (m): the TR's h
    z_hi: np.ndarray


def _tr_los_range(
    d2_lo: np.ndarray, d2_hi: np.ndarray, h_lo: np.ndarray, h_hi: np.ndarray, scenario: str
) -> tuple[np.ndarray, np.ndarray]:
    """The least and the largest TR 36.777 Table B-1 LoS probability over the box
    ``[d2_lo, d2_hi] x [h_lo, h_hi]`` (horizontal distance, height; 22.5 < h <= 300 m):
    ``P = 1 - (1 - r)(1 - e)``, ``r = min(d1(h) / d2, 1)``, ``e = exp(-d2 / p1(h))``, is
    non-increasing in d2 and non-decreasing in h (the UMa-AV step to 1 above 100 m too;
    ``docs/optimality.md``, step 9), so the two corners; widened by
    :data:`TR_PROBABILITY_SLACK` against rounding."""
    p_min = channel.aerial_los_probability(d2_hi, h_lo, scenario)
    p_max = channel.aerial_los_probability(d2_lo, h_hi, scenario)
    return (
        np.clip(p_min - TR_PROBABILITY_SLACK, 0.0, 1.0),
        np.clip(p_max + TR_PROBABILITY_SLACK, 0.0, 1.0),
    )


def _tr_loss_range(
    d3_lo: np.ndarray,
    d3_hi: np.ndarray,
    h_lo: np.ndarray,
    h_hi: np.ndarray,
    carrier_hz: float,
    scenario: str,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """((least, most) LoS, (least, most) NLoS) TR 36.777 Table B-2 path loss (dB) over the
    box ``[d3_lo, d3_hi] x [h_lo, h_hi]`` (3D distance, height; 22.5 < h <= 300 m): each
    row is non-decreasing in d3 at every such h and, at every d3, monotone in h (the
    direction the sign of log10 d3 sets, the same for every row of a ``max``), so the least
    lies at ``(d3_lo, h_lo)`` or ``(d3_lo, h_hi)``, the most at ``d3_hi`` (step 9)."""
    lo = [channel.aerial_path_loss_db(d3_lo, h, carrier_hz, scenario) for h in (h_lo, h_hi)]
    hi = [channel.aerial_path_loss_db(d3_hi, h, carrier_hz, scenario) for h in (h_lo, h_hi)]
    los = (np.minimum(lo[0][0], lo[1][0]), np.maximum(hi[0][0], hi[1][0]))
    nlos = (np.minimum(lo[0][1], lo[1][1]), np.maximum(hi[0][1], hi[1][1]))
    return los, nlos


def _tr_sigma_range(
    h_lo: np.ndarray, h_hi: np.ndarray, scenario: str
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """((min, max) LoS, (min, max) NLoS) TR 36.777 Table B-3 shadowing sigma (dB) over the
    heights ``[h_lo, h_hi]``: the LoS law (``max(5 exp(-0.01 h), 2)``, ``4.64 exp(-0.0066
    h)``) is non-increasing in h, so at the ends; the NLoS one is a constant."""
    los = [channel.aerial_los_shadowing_std_db(h, scenario) for h in (h_lo, h_hi)]
    nlos = [channel.aerial_nlos_shadowing_std_db(h, scenario) for h in (h_lo, h_hi)]
    return (np.minimum(*los), np.maximum(*los)), (np.minimum(*nlos), np.maximum(*nlos))


@dataclass(frozen=True)
class _Solution:
    bound_bps: float
    counts: np.ndarray  # (C,) MAPs per cell
    shares: dict[tuple[int, int], float]  # (UE, cell) -> association share


class _Problem:
    """The relaxation's data for one snapshot: link budgets, the programme, the primal."""

    def __init__(
        self,
        cfg: ScenarioConfig,
        ues: np.ndarray,
        demand: np.ndarray,
        boxes: np.ndarray,
        m: int,
        draws: ChannelDraws | None = None,
        interference: bool = False,
    ) -> None:
        self.cfg, self.ues, self.demand, self.boxes = cfg, ues, demand, boxes
        #: the slot's draws (1, K, M) / (1, K), or None (mean channel); with draws the
        #: boxes are one per MAP (G = M), so the group of a cell is its MAP
        self.draws = draws
        #: the stability rows of deferred acceptance (step 5); off only to test the others
        self.stability = True
        #: the interference rows (step 7), for boxes of one MAP each
        self.interference = interference
        self.k = ues.shape[0]
        shared_box = boxes.shape[0] == 1
        #: MAPs per box, and the MAP indices of each box (its MAPs are interchangeable)
        self.sizes = np.array([m]) if shared_box else np.ones(m, int)
        self.members = [list(range(m))] if shared_box else [[i] for i in range(m)]
        radio, link = cfg.map_radio, cfg.link
        self.a, self.b, self.eta_los, self.eta_nlos = radio.s_curve()
        #: the TR 36.777 scenario of the MAP links ("uma_av", "umi_av"), None: Al-Hourani
        model = radio.air_to_ground_model
        self.tr = None if model == "al_hourani" else model.removeprefix("tr36777_")
        self.main_dbi, self.side_dbi = radio.mainlobe_gain(), radio.sidelobe_gain_dbi
        self.noise_dbm = thermal_noise_dbm(
            radio.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db
        )
        self.coverage_rule = link.association_rule == "coverage_max_snr"
        #: the config's buildings (None without): every placement scored is outside them,
        #: and with ``los_mode='geometry'`` they set each MAP link's state (step 8)
        self.city = scenario_city(cfg)
        self.geometric = link.los_mode == "geometry" and self.city is not None
        #: (M, 2, 3) the box of each MAP
        self.map_boxes = np.broadcast_to(boxes, (m, 2, 3)) if shared_box else boxes
        self.map_shared, self.mbs_shared = (mode == "shared" for mode in cfg.bandwidth_modes)
        # the MBS tier does not depend on the placement: its SNR from any valid one
        top = np.broadcast_to(boxes[:, 1], (m, 3))
        if self.k and draws is not None:  # exact given the draws: rx * fading / noise
            mbs_noise_dbm = thermal_noise_dbm(
                cfg.mbs.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db
            )
            rx_dbm = network_model(cfg).mbs_links(ues[None], draws)[0]
            snr = db_to_linear(rx_dbm - mbs_noise_dbm + SLACK_DB)
            if draws.fading_mbs is not None:
                snr = snr * draws.fading_mbs[0]
            self.mbs_se = spectral_efficiency(snr)
        elif self.k:
            snr_db = evaluate_snapshot(top, ues, demand, cfg).snr_db[:, -1]
            self.mbs_se = spectral_efficiency(db_to_linear(snr_db + SLACK_DB))
        else:
            self.mbs_se = np.zeros(0)
        # per-UE cap of the MBS tier: the whole band, no leakage (shared: at most that)
        self.mbs_cap = np.minimum(demand, cfg.mbs.bandwidth_hz * self.mbs_se)

    # -- link budgets over a cell ---------------------------------------------------
    def link_bounds(
        self, lo: np.ndarray, hi: np.ndarray, grp: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Upper bounds on the spectral efficiency (K, C) of each UE-cell link at any point
        of the cell (interference dropped), whether the cell may serve the UE (K, C), and
        whether every point of the cell has the UE inside its aperture (K, C).

        ``grp`` (C,): each cell's box, with draws its MAP, whose draws the link takes
        (needed then; ignored for the mean channel)."""
        se, allowed, certain, _ = self._link_budget(lo, hi, grp)
        return se, allowed, certain

    def _link_budget(
        self, lo: np.ndarray, hi: np.ndarray, grp: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`link_bounds` and the SNR bound (K, C, linear, 0 where not allowed)."""
        geo = self.geometry(lo, hi)
        # geometry: the states each link can take somewhere in the cell (step 8)
        states = self.link_states(lo, hi) if self.geometric else None
        if self.draws is None and states is not None:  # the better possible state
            excess = self.state_excess_db(geo, *states)
        elif self.draws is None:
            # the mixture is linear in p and p lies in its range: the least at one end
            excess = self.mixture_db(geo)
        else:
            if grp is None:
                raise ValueError("link_bounds needs grp (each cell's MAP) with draws")
            excess = self.draw_excess_lb(geo, grp, states=states)
        aperture = self.cfg.map_radio.aperture_deg
        can_in = channel.in_aperture(geo.elev_hi, aperture)
        can_out = ~channel.in_aperture(geo.elev_lo, aperture)
        if self.coverage_rule:  # served only from inside the cone, at the main-lobe gain
            allowed = can_in
            gain = np.full(can_in.shape, self.main_dbi)
        else:
            allowed = np.ones(can_in.shape, bool)
            gain = np.where(
                can_in & can_out,
                max(self.main_dbi, self.side_dbi),
                np.where(can_in, self.main_dbi, self.side_dbi),
            )
        rx_dbm = self.cfg.map_radio.tx_power_dbm + gain - self.spreading_db(geo.d_min)
        rx_dbm = rx_dbm - excess + SLACK_DB
        snr = db_to_linear(rx_dbm - self.noise_dbm)
        if self.draws is not None and self.draws.fading_map is not None:
            snr = snr * self.draws.fading_map[0][:, grp]  # fading: the link's own gain
        snr = np.where(allowed, snr, 0.0)
        return spectral_efficiency(snr), allowed, ~can_out, snr

    def geometry(self, lo: np.ndarray, hi: np.ndarray) -> _CellGeometry:
        """The intervals of step 3 over each UE-cell pair: horizontal distance, height above
        the UE, 3D distance (clipped at ``min_distance_m``, as the model does), elevation
        (widened by :data:`SLACK_DEG`) and the MAP's own height (the TR's ``h``)."""
        u = self.ues[:, None, :]  # (K, 1, 3)
        gap_lo, gap_hi = lo[None] - u, u - hi[None]  # (K, C, 3)
        near = np.maximum(np.maximum(gap_lo, gap_hi), 0.0)
        far = np.maximum(np.abs(lo[None] - u), np.abs(hi[None] - u))
        h_min = np.hypot(near[..., 0], near[..., 1])
        h_max = np.hypot(far[..., 0], far[..., 1])
        v_lo, v_hi = lo[None, :, 2] - u[..., 2], hi[None, :, 2] - u[..., 2]
        d_floor = self.cfg.link.min_distance_m
        shape = h_min.shape
        return _CellGeometry(
            h_min=h_min,
            h_max=h_max,
            d_min=np.maximum(np.hypot(h_min, v_lo), d_floor),
            d_max=np.maximum(np.hypot(h_max, v_hi), d_floor),
            elev_lo=channel.elevation_deg(h_max, v_lo) - SLACK_DEG,
            elev_hi=channel.elevation_deg(h_min, v_hi) + SLACK_DEG,
            z_lo=np.broadcast_to(lo[None, :, 2], shape),
            z_hi=np.broadcast_to(hi[None, :, 2], shape),
        )

    def spreading_db(self, distance_m: np.ndarray) -> np.ndarray | float:
        """The loss the state losses of :meth:`state_losses` leave out: Al-Hourani's FSPL
        (increasing in the distance); none under TR 36.777 (its rows are the whole loss)."""
        if self.tr is not None:
            return 0.0
        return channel.free_space_path_loss_db(distance_m, self.cfg.map_radio.carrier_hz)

    def los_range(self, geo: _CellGeometry) -> tuple[np.ndarray, np.ndarray]:
        """(K, C) each: the least and the largest LoS probability of a point of the cell.
        Al-Hourani: the S-curve is monotone in the elevation, so at the interval's ends;
        TR 36.777: :func:`_tr_los_range` (step 9)."""
        if self.tr is not None:
            return _tr_los_range(geo.h_min, geo.h_max, geo.z_lo, geo.z_hi, self.tr)
        ends = [channel.los_probability(e, self.a, self.b) for e in (geo.elev_lo, geo.elev_hi)]
        return np.minimum(*ends), np.maximum(*ends)

    def state_losses(
        self, geo: _CellGeometry, worst: bool = False
    ) -> tuple[np.ndarray | float, np.ndarray | float]:
        """(LoS, NLoS) loss beside :meth:`spreading_db` of a point of the cell: at most
        (``worst``: at least) the value at every point. Al-Hourani: the constants eta;
        TR 36.777: each state's whole path loss, least (most) over the cell
        (:func:`_tr_loss_range`, step 9)."""
        if self.tr is None:
            return self.eta_los, self.eta_nlos
        carrier = self.cfg.map_radio.carrier_hz
        los, nlos = _tr_loss_range(geo.d_min, geo.d_max, geo.z_lo, geo.z_hi, carrier,
                                       self.tr)  # fmt: skip
        return (los[1], nlos[1]) if worst else (los[0], nlos[0])

    def mixture_db(self, geo: _CellGeometry, worst: bool = False) -> np.ndarray:
        """(K, C) the least (``worst``: the most) mean-mode loss ``p L + (1 - p) N`` beside
        :meth:`spreading_db` over the cell: with L, N at their bounds (the weights p and
        1 - p are >= 0) the mixture is linear in p, so its extreme over p's range is at an
        end."""
        los, nlos = self.state_losses(geo, worst)
        p_lo, p_hi = self.los_range(geo)
        pick = np.maximum if worst else np.minimum
        return pick(*(channel.los_mixture_db(p, los, nlos) for p in (p_hi, p_lo)))

    def interference_lb(self, lo: np.ndarray, hi: np.ndarray, grp: np.ndarray) -> np.ndarray:
        """(K, C) lower bound on the power a MAP anywhere in the cell delivers to each UE, in
        units of the MAP band's noise (the step 3 interval arithmetic at the opposite ends:
        the farthest point, the worst lobe any point can have, the worst LoS mixture end and
        shadowing; with draws times the fading of the cell's MAP), minus :data:`SLACK_DB`."""
        geo = self.geometry(lo, hi)
        elev_lo, elev_hi = geo.elev_lo, geo.elev_hi
        # geometry: no LoS proof, so either state (step 8); the worse of the two
        either = (np.ones(elev_lo.shape, bool),) * 2 if self.geometric else None
        if self.draws is None and either is not None:
            excess = self.state_excess_db(geo, *either, worst=True)
        elif self.draws is None:
            excess = self.mixture_db(geo, worst=True)
        else:
            excess = self.draw_excess_lb(geo, grp, worst=True, states=either)
        aperture = self.cfg.map_radio.aperture_deg
        can_in = channel.in_aperture(elev_hi, aperture)
        can_out = ~channel.in_aperture(elev_lo, aperture)
        # the gain at a point is the main lobe inside the cone, the side lobe outside
        low_gain = min(self.main_dbi, self.side_dbi)
        gain = np.where(can_out, np.where(can_in, low_gain, self.side_dbi), self.main_dbi)
        rx_dbm = self.cfg.map_radio.tx_power_dbm + gain - self.spreading_db(geo.d_max)
        rx_dbm = rx_dbm - excess - SLACK_DB
        inr = db_to_linear(rx_dbm - self.noise_dbm)
        if self.draws is not None and self.draws.fading_map is not None:
            inr = inr * self.draws.fading_map[0][:, grp]
        return inr

    def draw_excess_lb(
        self,
        geo: _CellGeometry,
        grp: np.ndarray,
        worst: bool = False,
        states: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """(K, C) lower bound on the loss beside :meth:`spreading_db`, shadowing included,
        of each link at any point of the cell (``geo``), with the draws of the cell's MAP
        (``worst``: an upper bound instead, each least replaced by the most).

        Mean LoS mode: least mixture at an end of p's range (:meth:`mixture_db`) plus the
        least ``sigma z`` over sigma's range; random LoS mode: the better of the states the
        link can be in somewhere in the cell (LoS iff ``u < p`` at some point, i.e.
        ``u < p_max``; NLoS iff ``u >= p_min``), each with its own loss and sigma range;
        geometry (``states``, the (can be LoS, can be NLoS) of :meth:`link_states`): the
        same over those states."""
        draws = self.draws
        assert draws is not None
        p_min, p_max = self.los_range(geo)
        z = None if draws.shadow_map is None else draws.shadow_map[0][:, grp]
        if z is not None:
            (sl_min, sl_max), (sn_min, sn_max) = self._sigma_ranges(geo)

        def least(sig_min: np.ndarray, sig_max: np.ndarray) -> np.ndarray | float:
            """min (``worst``: max) over sigma in [sig_min, sig_max] of sigma z (0 without
            shadowing): linear in sigma, so at one end."""
            if z is None:
                return 0.0
            if worst:
                return np.where(z >= 0, sig_max * z, sig_min * z)
            return np.where(z >= 0, sig_min * z, sig_max * z)

        pick, never = (np.maximum, -np.inf) if worst else (np.minimum, np.inf)
        if states is None and draws.los_uniform_map is not None:
            u = draws.los_uniform_map[0][:, grp]
            states = (u < p_max, u >= p_min)
        if states is not None:  # one state per link: the best (worst) of those possible
            los_db, nlos_db = self.state_losses(geo, worst)
            los = np.where(states[0], los_db + least(sl_min, sl_max), never)
            nlos = np.where(states[1], nlos_db + least(sn_min, sn_max), never)
            return pick(los, nlos)
        excess = self.mixture_db(geo, worst)
        if z is None:
            return excess
        # sigma = sqrt((p s_LoS)^2 + ((1 - p) s_NLoS)^2), non-decreasing in each (>= 0) term
        sig_min = np.hypot(p_min * sl_min, (1.0 - p_max) * sn_min)
        sig_max = np.hypot(p_max * sl_max, (1.0 - p_min) * sn_max)
        return excess + least(sig_min, sig_max)

    def state_excess_db(
        self, geo: _CellGeometry, can_los: np.ndarray, can_nlos: np.ndarray, worst: bool = False
    ) -> np.ndarray:
        """(K, C) the least (``worst``: the most) loss beside :meth:`spreading_db` of the
        states each link can be in (mean channel, geometry: the state's loss, no
        shadowing)."""
        pick, never = (np.maximum, -np.inf) if worst else (np.minimum, np.inf)
        los_db, nlos_db = self.state_losses(geo, worst)
        los = np.where(can_los, los_db, never)
        return pick(los, np.where(can_nlos, nlos_db, never))

    def link_states(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, C) bool each, ``los_mode='geometry'``: whether the link of each UE to a MAP
        somewhere in each cell can be LoS, and whether it can be NLoS (step 8). Both,
        unless every segment from the UE to the cell is proven blocked
        (:meth:`nlos_proven`): then NLoS only. No LoS proof is made (the LoS state is the
        better one wherever shadowing does not reverse them, so one would rarely lower U)."""
        nlos = self.nlos_proven(lo, hi)
        return ~nlos, np.ones(nlos.shape, bool)

    def nlos_proven(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(K, C) bool: True where one convex piece of a building blocks the segment from UE
        k to EVERY point of cell c, by a proof (step 8): for some t in (0, 1] the box
        ``u + t (cell - u)`` (the points at fraction t of all those segments) lies inside
        the piece's open prism and the area, :data:`GEOMETRY_SLACK_M` deep. Each corner of
        that box and each face of the prism is a linear condition on t, so the t that work
        are an interval, computed exactly; False where no piece gives one (not proven)."""
        k, c = self.k, lo.shape[0]
        out = np.zeros((k, c), bool)
        city = self.city
        if not self.geometric or city is None or k == 0 or c == 0:
            return out
        n_pc = city.piece_building.size
        if n_pc == 0:
            return out
        area, slack = city.area_size_m, GEOMETRY_SLACK_M
        # each piece's half-planes n . x < off, and the area's four (0 < x, y < L)
        ax = np.broadcast_to([1.0, -1.0, 0.0, 0.0], (n_pc, 4))
        ay = np.broadcast_to([0.0, 0.0, 1.0, -1.0], (n_pc, 4))
        aoff = np.broadcast_to([area, 0.0, area, 0.0], (n_pc, 4))
        nx = np.concatenate([city.piece_normal_x, ax], axis=1)  # (P, V + 4)
        ny = np.concatenate([city.piece_normal_y, ay], axis=1)
        off = np.concatenate([city.piece_offset_m, aoff], axis=1)
        roof = city.piece_height_m
        # a prefilter (it only skips proofs): the footprint's box must overlap the box of
        # the segments' ground tracks, and the roof must be above the UE
        fp = [city.footprints_m[b] for b in city.piece_building]
        p_lo = np.array([f.min(axis=0) for f in fp])  # (P, 2)
        p_hi = np.array([f.max(axis=0) for f in fp])
        u = self.ues
        step = max(1, 2**16 // max(k * n_pc, 1))  # (UE, cell, piece) triples per chunk
        for c0 in range(0, c, step):
            cl, ch = lo[c0 : c0 + step], hi[c0 : c0 + step]
            track_lo = np.minimum(u[:, None, :2], cl[None, :, :2])  # (K, Cc, 2)
            track_hi = np.maximum(u[:, None, :2], ch[None, :, :2])
            overlap = (track_lo[:, :, None] < p_hi) & (track_hi[:, :, None] > p_lo)
            near = np.all(overlap, axis=3)  # (K, Cc, P)
            near &= roof[None, None] > u[:, None, None, 2] + slack
            kk, cc, pp = np.nonzero(near)
            if kk.size == 0:
                continue
            uu, bl, bh = u[kk], cl[cc], ch[cc]  # (T, 3)
            # the four ground corners of the cell, (T, 4, 2)
            corners = np.stack(
                [np.stack([bl[:, 0], bl[:, 1]], -1), np.stack([bh[:, 0], bl[:, 1]], -1),
                 np.stack([bl[:, 0], bh[:, 1]], -1), np.stack([bh[:, 0], bh[:, 1]], -1)],
                axis=1,
            )  # fmt: skip
            n_x, n_y, o = nx[pp], ny[pp], off[pp]  # (T, V + 4)
            # n . (u + t (r - u)) < off - slack: s + t d < 0
            s_xy = n_x * uu[:, :1] + n_y * uu[:, 1:2] - o + slack  # (T, V + 4)
            rel = corners - uu[:, None, :2]  # (T, 4, 2)
            d_xy = n_x[:, None] * rel[..., :1] + n_y[:, None] * rel[..., 1:2]  # (T, 4, V + 4)
            s_all = np.concatenate(
                [np.broadcast_to(s_xy[:, None], d_xy.shape).reshape(kk.size, -1),
                 # below the roof at the box's top, above the ground at its bottom
                 (uu[:, 2] - roof[pp] + slack)[:, None], (slack - uu[:, 2])[:, None]],
                axis=1,
            )  # fmt: skip
            d_all = np.concatenate(
                [d_xy.reshape(kk.size, -1), (bh[:, 2] - uu[:, 2])[:, None],
                 (uu[:, 2] - bl[:, 2])[:, None]],
                axis=1,
            )  # fmt: skip
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = -s_all / d_all
            t_lo = np.max(np.where(d_all < 0, ratio, 0.0), axis=1, initial=0.0)
            t_hi = np.min(np.where(d_all > 0, ratio, 1.0), axis=1, initial=1.0)
            fixed = np.all((d_all != 0) | (s_all < 0), axis=1)  # t-free conditions hold
            proven = (t_lo < t_hi) & fixed
            out[kk[proven], c0 + cc[proven]] = True
        return out

    def _sigma_ranges(self, geo: _CellGeometry):
        """((min, max) LoS sigma, (min, max) NLoS sigma) in dB over the cell: the law of
        ``NetworkModel.map_links`` (Al-Hourani's exponential in the elevation, monotone, at
        the interval's ends; TR 36.777's laws of the height, :func:`_tr_sigma_range`; else
        the constant)."""
        radio = self.cfg.map_radio
        if radio.shadowing_mode != "elevation":
            c = np.full(geo.elev_lo.shape, radio.constant_shadowing_std_db)
            return (c, c), (c, c)
        if self.tr is not None:
            return _tr_sigma_range(geo.z_lo, geo.z_hi, self.tr)
        out = []
        for alpha, beta in (
            (radio.shadow_los_alpha_db, radio.shadow_los_beta_per_deg),
            (radio.shadow_nlos_alpha_db, radio.shadow_nlos_beta_per_deg),
        ):
            ends = [
                channel.elevation_shadowing_std_db(e, alpha, beta)
                for e in (geo.elev_lo, geo.elev_hi)
            ]
            out.append((np.minimum(*ends), np.maximum(*ends)))
        return out[0], out[1]

    def demand_cap(self) -> float:
        """The trivial bound: every UE at its demand."""
        return float(np.sum(self.demand)) * (1.0 + SLACK_REL)

    def assignment_bound(self) -> float:
        """A bound without cells (step 0 of the doc): each MAP's whole box as one cell, so
        UE j on MAP i gets at most ``cap[j, i] = min(D_j, B se_ub)`` of that box (steps 1-3),
        each MAP serves at most ``min(P, K)`` UEs and each UE one AP; the rest get at most
        their MBS cap. The best such association is a b-matching, solved exactly as an
        assignment (each MAP repeated ``min(P, K)`` times). With a shared MBS band its UEs
        get at most ``B_MBS max_j se_j`` together instead. Cheap at any scale (no
        programme), and at least as low as :meth:`demand_cap` wherever capacity binds."""
        if self.k == 0:
            return 0.0
        g = self.boxes.shape[0]
        se, _, _ = self.link_bounds(self.boxes[:, 0], self.boxes[:, 1], np.arange(g))
        cap = np.minimum(self.demand[:, None], self.cfg.map_radio.bandwidth_hz * se)  # (K, G)
        if self.mbs_shared:
            base = min(float(np.sum(self.mbs_cap)),
                       self.cfg.mbs.bandwidth_hz * float(np.max(self.mbs_se)))  # fmt: skip
            gain = cap
        else:
            base, gain = float(np.sum(self.mbs_cap)), cap - self.mbs_cap[:, None]
        seats = min(int(self.cfg.map_radio.capacity_ues), self.k)
        cols = np.repeat(np.maximum(gain, 0.0), self.sizes * seats, axis=1)  # (K, M seats)
        rows, picked = linear_sum_assignment(cols, maximize=True)
        return (base + float(np.sum(cols[rows, picked]))) * (1.0 + SLACK_REL)

    def initial_cells(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each box cut into cells of about :data:`INITIAL_CELL_M`."""
        los, his, grps = [], [], []
        for g, (blo, bhi) in enumerate(self.boxes):
            ext = bhi - blo
            edge = INITIAL_CELL_M
            while True:
                n = np.maximum(1, np.ceil(ext / edge - 1e-9)).astype(int)
                if np.prod(n) <= MAX_INITIAL_CELLS:
                    break
                edge *= 1.5
            axes = [np.linspace(blo[i], bhi[i], n[i] + 1) for i in range(3)]
            idx = np.stack(np.meshgrid(*[np.arange(v) for v in n], indexing="ij"), -1)
            idx = idx.reshape(-1, 3)
            los.append(np.stack([axes[i][idx[:, i]] for i in range(3)], -1))
            his.append(np.stack([axes[i][idx[:, i] + 1] for i in range(3)], -1))
            grps.append(np.full(idx.shape[0], g))
        return np.concatenate(los), np.concatenate(his), np.concatenate(grps)

    # -- the programme ----------------------------------------------------------------
    def solve(
        self, lo: np.ndarray, hi: np.ndarray, grp: np.ndarray, time_s: float
    ) -> _Solution | None:
        """The mixed-integer programme over the cells; None when no bound came back."""
        cfg, k, c = self.cfg, self.k, lo.shape[0]
        d = self.demand
        scale = max(float(np.max(d)) if k else 0.0, 1.0)
        se, allowed, certain, snr = self._link_budget(lo, hi, grp)
        cap = np.minimum(d[:, None], cfg.map_radio.bandwidth_hz * se)  # (K, C) per-UE cap
        # the interference rows (step 7 of the doc): MAPs in boxes of their own only
        rows_on = self.interference and k > 0 and self.boxes.shape[0] > 1
        rows_on = rows_on and bool(np.all(self.sizes == 1))
        base = np.where(self.mbs_shared, 0.0, self.mbs_cap)  # MBS value kept without a MAP
        gain = cap - (0.0 if self.mbs_shared else self.mbs_cap[:, None])
        stable = self.stability and self.coverage_rule
        # with the stability rows every allowed pair stays: each takes capacity
        keep = allowed if stable else allowed & (gain > 0) & (d[:, None] > 0)
        feats = [np.where(keep, gain if not self.map_shared else cap, 0.0)]
        if self.map_shared:
            feats.append(np.where(keep, se, 0.0))
        if stable:  # a dominator must not be certain of more UEs (step 5 of the doc)
            feats.extend([keep.astype(float), -certain.astype(float)])
        if rows_on:  # and must have a better signal and cause less interference (step 7)
            inr = self.interference_lb(lo, hi, grp)
            inr = np.where(inr >= INTERFERENCE_FLOOR, inr, 0.0)  # dropped terms: I only lower
            if not self.map_shared:
                feats.append(np.where(keep, se, 0.0))
            feats.append(-inr)
        live = np.flatnonzero(_undominated(np.concatenate(feats).T, grp))
        c_all, c = c, live.size
        se, cap, gain, snr = se[:, live], cap[:, live], gain[:, live], snr[:, live]
        keep, certain, grp = keep[:, live], certain[:, live], grp[live]
        ku, cu = np.nonzero(keep)
        p = ku.size
        inter = self._interference_rows(snr, inr[:, live], ku, cu, grp, scale) if rows_on else None
        has_y = self.map_shared or inter is not None
        n_y = p if has_y else 0
        mbs_k = np.flatnonzero((self.mbs_cap > 0) & self.mbs_shared)
        n_mbs = mbs_k.size
        n_st = c + c + k if stable else 0
        n_i = 0 if inter is None else inter.jg.shape[0]
        n_t = c if inter is not None and not cfg.link.interference_from_idle_maps else 0
        # variables: [n (C, integer) | w (P) | y (n_y) | y_mbs (n_mbs) | u (C) f (C) z (K)
        # | I (n_i) | x (n_i) | t (n_t)] (u, f, z binary: cell used, cell full, UE served by
        # a MAP; I: interference on UE j if served by MAP g, in noise units; x binary: j on
        # g; t: the cell's MAP transmits, when idle MAPs do not); rates / scale
        nv = c + p + n_y + n_mbs + n_st + 2 * n_i + n_t
        iw, iy, im, iu = c, c + p, c + p + n_y, c + p + n_y + n_mbs
        i_f, iz = iu + c, iu + 2 * c
        ii, ix = iu + n_st, iu + n_st + n_i
        obj = np.zeros(nv)
        if has_y:
            obj[iy : iy + p] = 1.0
            if not self.mbs_shared:
                obj[iw : iw + p] = -self.mbs_cap[ku] / scale
        else:
            obj[iw : iw + p] = gain[ku, cu] / scale
        obj[im:iu] = 1.0
        lower = np.zeros(nv)
        upper = np.ones(nv)
        upper[:c] = self.sizes[grp]
        upper[iy : iy + n_y] = cap[ku, cu][:n_y] / scale
        upper[im:iu] = self.mbs_cap[mbs_k] / scale
        if inter is not None:
            upper[ii:ix] = inter.i_max
        rows, cols, vals, rhs = [], [], [], []
        eq_rows: list[np.ndarray] = []
        r = 0

        def add(rr: np.ndarray, cc: np.ndarray, vv: np.ndarray) -> None:
            rows.append(rr)
            cols.append(cc)
            vals.append(vv)

        # each UE: its shares from the cells at most 1 (the MBS takes the rest)
        add(r + ku, iw + np.arange(p), np.ones(p))
        if n_mbs:  # shared MBS: y_mbs <= cap (1 - sum_c w)
            pos = np.full(k, -1)
            pos[mbs_k] = np.arange(n_mbs)
            hit = pos[ku] >= 0
            add(r + k + pos[ku[hit]], iw + np.flatnonzero(hit), self.mbs_cap[ku[hit]] / scale)
            add(r + k + np.arange(n_mbs), im + np.arange(n_mbs), np.ones(n_mbs))
            rhs.append(np.ones(k))
            rhs.append(self.mbs_cap[mbs_k] / scale)
            r += k + n_mbs
            # the MBS band: sum_k y_k / (B se_k) <= 1
            band = scale / (cfg.mbs.bandwidth_hz * self.mbs_se[mbs_k])
            add(np.full(n_mbs, r), im + np.arange(n_mbs), band)
            rhs.append(np.ones(1))
            r += 1
        else:
            rhs.append(np.ones(k))
            r += k
        # each cell: at most capacity x (MAPs in it) UEs
        capacity = min(cfg.map_radio.capacity_ues, max(k, 1))
        add(r + cu, iw + np.arange(p), np.ones(p))
        add(r + np.arange(c), np.arange(c), np.full(c, -float(capacity)))
        rhs.append(np.zeros(c))
        r += c
        if has_y:  # y <= cap w
            add(r + np.arange(p), iy + np.arange(p), np.ones(p))
            add(r + np.arange(p), iw + np.arange(p), -cap[ku, cu] / scale)
            rhs.append(np.zeros(p))
            r += p
        if self.map_shared:  # each MAP's band: sum y / (B se) <= n
            se_p = se[ku, cu]
            band = np.where(se_p > 0, scale / (cfg.map_radio.bandwidth_hz * se_p + 1e-300), 0.0)
            add(r + cu, iy + np.arange(p), band)
            add(r + np.arange(c), np.arange(c), -np.ones(c))
            rhs.append(np.zeros(c))
            r += c
        # each box: at most its MAPs (with the rows: all of them, each MAP is somewhere)
        ng = self.boxes.shape[0]
        add(r + grp, np.arange(c), np.ones(c))
        rhs.append(self.sizes.astype(float))
        if inter is not None:
            eq_rows.append(r + np.arange(ng))
        r += ng
        if inter is not None:
            it = ix + n_i if n_t else 0  # idle MAPs transmit: every MAP placed, t = n
            r = inter.add_rows(add, rhs, eq_rows, r, iw, iy, ii, ix, it, c)
        if stable:
            size = self.sizes[grp].astype(float)
            capacity_all = capacity * size
            # z_k = sum_c w_kc: a UE is served by a MAP or by the MBS, not by halves
            add(r + ku, iw + np.arange(p), np.ones(p))
            add(r + np.arange(k), iz + np.arange(k), -np.ones(k))
            eq_rows.append(r + np.arange(k))
            rhs.append(np.zeros(k))
            r += k
            # n_c <= |g| u_c
            add(r + np.arange(c), np.arange(c), np.ones(c))
            add(r + np.arange(c), iu + np.arange(c), -size)
            rhs.append(np.zeros(c))
            r += c
            # f_c = 0 unless full: P n_c - sum_k w_kc <= P |g| (1 - f_c)
            add(r + np.arange(c), np.arange(c), np.full(c, float(capacity)))
            add(r + cu, iw + np.arange(p), -np.ones(p))
            add(r + np.arange(c), i_f + np.arange(c), capacity_all)
            rhs.append(capacity_all)
            r += c
            # a UE inside the cone of every point of a used cell is served, or the cell full
            kc, cc = np.nonzero(certain)
            q = kc.size
            add(r + np.arange(q), iu + cc, np.ones(q))
            add(r + np.arange(q), i_f + cc, -np.ones(q))
            add(r + np.arange(q), iz + kc, -np.ones(q))
            rhs.append(np.zeros(q))
            r += q
        a_mat = sparse.csr_array(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r, nv)
        )
        integrality = np.zeros(nv)
        integrality[:c] = 1
        integrality[iu : iu + n_st] = 1
        integrality[ix : ix + n_i] = 1
        ub = np.concatenate(rhs)
        lb = np.full(r, -np.inf)
        if eq_rows:
            lb[np.concatenate(eq_rows)] = ub[np.concatenate(eq_rows)]
        res = milp(
            -obj,
            constraints=LinearConstraint(a_mat, lb, ub),
            integrality=integrality,
            bounds=Bounds(lower, upper),
            # a finite time: the budget's; none (a work limit): a node limit instead
            options={"time_limit": max(time_s, 0.05), "mip_rel_gap": 1e-7}
            if math.isfinite(time_s)
            else {"node_limit": NODE_LIMIT, "mip_rel_gap": 1e-7},
        )
        dual = getattr(res, "mip_dual_bound", None)
        if dual is None or not np.isfinite(dual):
            if res.status != 0:
                return None
            dual = res.fun
        const = float(np.sum(base))
        bound = (-float(dual) * scale + const) * (1.0 + SLACK_REL)
        counts, shares = np.zeros(c_all), {}
        if res.x is not None:
            counts[live] = np.round(res.x[:c])
            w = res.x[iw : iw + p]
            hit = np.flatnonzero(w > 1e-6)
            shares = {(int(ku[j]), int(live[cu[j]])): float(w[j]) for j in hit}
        return _Solution(bound, counts, shares)

    def _interference_rows(
        self,
        snr: np.ndarray,
        inr: np.ndarray,
        ku: np.ndarray,
        cu: np.ndarray,
        grp: np.ndarray,
        scale: float,
    ) -> _Interference | None:
        """The rows of step 7 over the live cells (every box holds one MAP): for each kept
        pair whose rate interference can push below its cap, the concave envelope of
        ``min(D, B log2(1 + S / (1 + I)))`` on ``I`` in [0, I_max]; None where no pair
        needs one. ``snr`` (K, C) the signal bounds, ``inr`` (K, C) the interference lower
        bounds, both in noise units."""
        k, ng = inr.shape[0], self.boxes.shape[0]
        band = self.cfg.map_radio.bandwidth_hz
        most = np.zeros((k, ng))  # the most a MAP of box g can cause at UE j
        for g in range(ng):
            if np.any(grp == g):
                most[:, g] = np.max(inr[:, grp == g], axis=1)
        # the interference on j when served by box g's MAP: at most every other MAP's most
        i_max = (np.sum(most, axis=1, keepdims=True) - most) * (1.0 + 1e-9) + 1e-12
        d, s, g_of = self.demand[ku], snr[ku, cu], grp[cu]
        top = i_max[ku, g_of]
        need = np.expm1(d / band * math.log(2.0))  # the SINR that carries the demand
        with np.errstate(divide="ignore", invalid="ignore"):
            knee = np.where(need > 0, s / need - 1.0, np.inf)  # I* (noise units)
        binds = (d > 0) & (s > 0) & (top > np.maximum(knee, 0.0))
        q = np.flatnonzero(binds)
        if q.size == 0:
            return None
        d, s, top, knee = d[q], s[q], top[q], np.maximum(knee[q], 0.0)
        at_top = np.minimum(d, band * spectral_efficiency(s / (1.0 + top)))
        at_knee = np.minimum(d, band * spectral_efficiency(s / (1.0 + knee)))
        slope = (at_knee - at_top) / (top - knee)  # the chord (knee, g(knee)) - (top, g(top))
        # (UE, box) pairs with an I variable, and each row's index among them
        key = ku[q] * ng + g_of[q]
        jg_key, which = np.unique(key, return_inverse=True)
        jg = np.stack([jg_key // ng, jg_key % ng], axis=1)
        # every kept pair of those (UE, box) pairs: its share counts in x_jg
        pos = np.full(k * ng, -1)
        pos[jg_key] = np.arange(jg_key.size)
        member = pos[ku * ng + grp[cu]]
        return _Interference(
            jg=jg,
            i_max=i_max[jg[:, 0], jg[:, 1]],
            pairs=q,
            which=which,
            rate_top=(at_top + 1e-9 * d) / scale,
            slope=slope / scale,
            top=top,
            member=member,
            inr=inr,
            grp=grp,
            cu=cu,
        )

    # -- feasible placements -------------------------------------------------------------
    def best_of(self, placements: np.ndarray) -> tuple[np.ndarray, float]:
        """The best of (B, M, 3) placements by the exact model (mean channel, or the
        realised sum-rate with the draws)."""
        model = network_model(self.cfg)
        placements, ok = self.outside(placements)
        b = placements.shape[0]
        ues = np.broadcast_to(self.ues, (b,) + self.ues.shape)
        dem = np.broadcast_to(self.demand, (b, self.k))
        if self.draws is None:
            rates = model.evaluate(placements, ues, dem).sum_rate_bps
        else:
            draws = _broadcast_draws(self.draws, b)
            rates = model.evaluate(placements, ues, dem, None, draws).sum_rate_bps
        rates = np.where(ok, rates, -np.inf)  # a MAP inside a building: not a placement
        i = int(np.argmax(rates))
        return placements[i].copy(), float(rates[i])

    def local_search(
        self, pos: np.ndarray, value: float, seed: int, deadline: float = math.inf
    ) -> tuple[np.ndarray, float]:
        """A better placement near ``pos`` (M, 3) of exact value ``value``: a pattern search
        on the exact model itself (with the slot's draws, where the programme's cells and
        the mean-channel NLP only see relaxations of it). Each round scores, in one batch,
        every MAP moved alone by +-step along each axis and :data:`SEARCH_JOINT_MOVES`
        random moves of every MAP at once (each clipped into its box), keeps the best if it
        is better and halves the step otherwise, from :data:`SEARCH_STEP_M` down to
        :data:`SEARCH_MIN_STEP_M`, at most :data:`SEARCH_ROUNDS` rounds and
        :data:`SEARCH_MAX_LINKS` link evaluations (a fixed amount of work given ``seed``,
        so the work limit stays deterministic), or until
        ``deadline`` (``time.perf_counter``). Only incumbents change: the bound is not
        touched."""
        rng = np.random.default_rng(seed)
        m = pos.shape[0]
        lo, hi = self.map_boxes[:, 0], self.map_boxes[:, 1]
        axes = np.concatenate([np.eye(3), -np.eye(3)])  # (6, 3)
        best_pos, best = pos.copy(), value
        step = SEARCH_STEP_M
        per_round = (6 * m + SEARCH_JOINT_MOVES) * m * max(self.k, 1)
        for _ in range(min(SEARCH_ROUNDS, max(1, SEARCH_MAX_LINKS // per_round))):
            if step < SEARCH_MIN_STEP_M or time.perf_counter() > deadline:
                break
            single = np.repeat(best_pos[None], 6 * m, axis=0)  # (6M, M, 3)
            rows = np.arange(6 * m)
            single[rows, rows // 6] += step * axes[rows % 6]
            joint = best_pos[None] + step * rng.uniform(-1, 1, (SEARCH_JOINT_MOVES, m, 3))
            trial = np.clip(np.concatenate([single, joint]), lo, hi)
            p, v = self.best_of(trial)
            if v > best:
                best_pos, best = p, v
            else:
                step /= 2.0
        return best_pos, best

    def outside(self, placements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, M, 3) ``placements`` with each MAP inside a building of the city moved out
        within its box: up onto the lowest roof that frees it, else to the nearest of
        :data:`FREE_LATTICE_POINTS` ^ 3 lattice points of the box outside every building;
        and (B,) whether every MAP of each is outside now. Without a city: as they are."""
        b = placements.shape[0]
        if self.city is None:
            return placements, np.ones(b, bool)
        m = placements.shape[1]
        pos = np.array(placements, dtype=float)
        flat = pos.reshape(-1, 3)
        bad = np.flatnonzero(inside_buildings(self.city, flat))
        if bad.size == 0:
            return pos, np.ones(b, bool)
        box = self.map_boxes[bad % m]  # (N, 2, 3) each bad MAP's box
        roofs = np.unique(self.city.heights_m)  # ascending
        lifted = np.repeat(flat[bad][:, None], roofs.size, axis=1)  # (N, H, 3)
        lifted[..., 2] = roofs[None]
        free = (roofs[None] > flat[bad, 2:3]) & (roofs[None] <= box[:, 1, 2:3])
        free &= ~inside_buildings(self.city, lifted)
        up = free.any(axis=1)
        flat[bad[up]] = lifted[up, np.argmax(free[up], axis=1)]
        for j in np.flatnonzero(~up):  # under a roof above the box: the box's lattice
            lo_j, hi_j = box[j]
            axes = [np.linspace(lo_j[a], hi_j[a], FREE_LATTICE_POINTS) for a in range(3)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            grid = grid[~inside_buildings(self.city, grid)]
            if grid.size:
                flat[bad[j]] = grid[int(np.argmin(((grid - flat[bad[j]]) ** 2).sum(axis=1)))]
        ok = ~inside_buildings(self.city, pos).any(axis=1)
        return pos, ok

    def primal(
        self, sol: _Solution, lo: np.ndarray, hi: np.ndarray, grp: np.ndarray, incumbent: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """A placement from the programme's cells (candidate points, coordinate ascent)."""
        members = self.members
        pos = incumbent.copy()
        cand: list[list[np.ndarray]] = [[pos[i]] for i in range(pos.shape[0])]
        for g, idx in enumerate(members):
            cells = [int(ci) for ci in np.flatnonzero((sol.counts > 0.5) & (grp == g))]
            slots = [ci for ci in cells for _ in range(int(sol.counts[ci]))]
            for i, ci in zip(idx, slots, strict=False):
                pts = self._cell_points(ci, lo[ci], hi[ci], sol)
                pos[i] = pts[0]
                cand[i].extend(pts)
        best_pos, best = self.best_of(np.stack([pos, incumbent]))
        for _ in range(2):  # coordinate ascent over the MAPs
            for i in range(pos.shape[0]):
                trial = np.repeat(best_pos[None], len(cand[i]), axis=0)
                trial[:, i] = np.stack(cand[i])
                p, v = self.best_of(trial)
                if v > best:
                    best_pos, best = p, v
        return best_pos, best

    def _cell_points(self, ci: int, lo: np.ndarray, hi: np.ndarray, sol: _Solution):
        """Candidate points of a cell: over the UEs it serves, covering them, and its centre."""
        ue_idx = [kk for (kk, cc), s in sol.shares.items() if cc == ci and s > 0.5]
        centre = (lo + hi) / 2.0
        pts = []
        if ue_idx:
            xy = self.ues[ue_idx, :2]
            mid = np.clip((xy.min(0) + xy.max(0)) / 2.0, lo[:2], hi[:2])
            radius = float(np.max(np.hypot(*(xy - mid).T)))
            z_cov = channel.covering_altitude_m(
                radius, self.cfg.map_radio.aperture_deg, float(np.max(self.ues[ue_idx, 2]))
            )
            z_cov = float(np.clip(z_cov + 1e-6, lo[2], hi[2]))
            for z in (z_cov, lo[2], centre[2]):
                pts.append(np.array([mid[0], mid[1], z]))
        pts.append(centre)
        pts.append(np.array([centre[0], centre[1], lo[2]]))
        return pts


def _undominated(feats: np.ndarray, grp: np.ndarray) -> np.ndarray:
    """(C,) bool: cells no other cell of their box beats on every feature (C, F).

    A dominated cell can hand its MAPs and shares to its dominator at no loss, so the
    programme over the undominated cells has the same optimum; of equal cells the first
    is kept."""
    c = feats.shape[0]
    out = np.ones(c, bool)
    order = np.argsort(-feats.sum(axis=1), kind="stable")
    f, g = feats[order], grp[order]
    step = max(1, 2**22 // max(c * feats.shape[1], 1))
    for lo in range(0, c, step):
        j = np.arange(lo, min(lo + step, c))
        ge = np.all(f[None, :, :] >= f[j, None, :], axis=2)  # (J, C): cell i >= cell j
        ge &= g[None, :] == g[j, None]
        ge[np.arange(j.size), j] = False
        # strictly better somewhere, or equal and earlier in the order
        better = np.any(f[None, :, :] > f[j, None, :], axis=2) | (np.arange(c)[None] < j[:, None])
        out[order[j]] = ~np.any(ge & better, axis=1)
    return out


def _split(lo: np.ndarray, hi: np.ndarray, grp: np.ndarray, which: np.ndarray):
    """Bisect the cells ``which`` across their longest edge."""
    axis = np.argmax(hi[which] - lo[which], axis=1)
    mid = (lo[which, axis] + hi[which, axis]) / 2.0
    keep = np.ones(lo.shape[0], bool)
    keep[which] = False
    lo_a, hi_a = lo[which].copy(), hi[which].copy()
    lo_b, hi_b = lo[which].copy(), hi[which].copy()
    rows = np.arange(which.size)
    hi_a[rows, axis] = mid
    lo_b[rows, axis] = mid
    return (
        np.concatenate([lo[keep], lo_a, lo_b]),
        np.concatenate([hi[keep], hi_a, hi_b]),
        np.concatenate([grp[keep], grp[which], grp[which]]),
    )
