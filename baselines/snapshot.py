"""Static placement: the best MAP positions for one snapshot of UEs and demands.

:func:`solve_snapshot` places M MAPs for fixed UE positions and demands and
returns the positions with their exact evaluation (:func:`mapopt.evaluate_snapshot`,
mean channel). Three methods:

* ``"kmeans"``: the clustering targets of :mod:`mapopt.targets` (KMeans
  centroids of the UEs' xy, altitude covering each cluster, clipped to the zone);
* ``"nlp"``: multi-start IPOPT on the smooth surrogate
  (:mod:`baselines.surrogate`) inside the zone, with a continuation from
  coarse to fine smoothing; the starts include the kmeans solution, and every
  start and local optimum is scored on the exact model, so the result is never
  worse than ``"kmeans"``;
* ``"grid"``: exhaustive search of a coarse lattice (``grid_spacing_m`` in xy,
  ``grid_altitudes_m``) for M <= 2, scored with the batched
  :meth:`mapopt.network.NetworkModel.evaluate` in chunks: the exact optimum on
  that lattice, a reference for the other two.

With a city (``config.city``) the candidates are scored on the city's links (the network
model decides LoS by its buildings when ``link.los_mode='geometry'``) and every placement
is outside the buildings: a MAP that a method would put inside one is moved to the
nearest free point (:func:`repair_placement`), and the grid leaves out its points inside
buildings. ``map_aware=True`` makes ``"kmeans"`` place each MAP by the map-aware target
rule (:func:`mapopt.targets.map_aware_targets`), ``"nlp"`` start from that placement too
and ``"grid"`` add its targets to the lattice; without a city it changes nothing.

>>> import numpy as np
>>> ues = np.array([[40.0, 40.0], [45.0, 50.0], [150.0, 160.0], [160.0, 150.0]])
>>> pos, res = solve_snapshot(ues, np.full(4, 1e9), n_maps=2, method="kmeans")
>>> pos.shape, res.serving.tolist().count(-1)
((2, 3), 0)
>>> pos_nlp, res_nlp = solve_snapshot(ues, np.full(4, 1e9), n_maps=2, method="nlp")
>>> res_nlp.sum_rate_bps >= res.sum_rate_bps
True
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from baselines.checks import (
    MAX_RANDOM_STARTS,
    MAX_SCORE_ELEMENTS,
    MAX_SEED,
    check_nlp_terms,
)
from baselines.surrogate import SurrogateModel, SurrogateSettings
from mapopt.city import inside_buildings, scenario_city
from mapopt.config import ScenarioConfig
from mapopt.kinematics import lattice_axes
from mapopt.network import NetworkModel
from mapopt.snapshot import SnapshotResult, evaluate_snapshot
from mapopt.targets import centroid_targets, kmeans_sklearn, map_aware_targets
from mapopt.validation import (
    MAX_COORDINATE_M,
    REJECT,
    Boolean,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Options,
    Real,
    Vector,
    as_demands,
    as_float_array,
    as_positions,
    invalid,
    validate,
)

METHODS = ("kmeans", "nlp", "grid")

#: Continuation of the surrogate's smoothing, coarse (long-range gradients) to
#: fine (close to the exact model); each stage warm-starts the next.
CONTINUATION: tuple[SurrogateSettings, ...] = (
    SurrogateSettings(6.0, 4.0, 0.1),
    SurrogateSettings(2.0, 1.5, 0.05),
    SurrogateSettings(0.7, 0.7, 0.02),
)
_IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "print_time": 0,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 150,
    "ipopt.tol": 1e-6,
    "ipopt.max_cpu_time": 5.0,
    "error_on_fail": False,  # a non-converged iterate is still a scored candidate
    "expand": True,
}
_DEFAULT_GRID_ALTITUDES_M = (12.0, 20.0, 27.0, 35.0, 45.0, 60.0, 80.0)
_GRID_CHUNK = 8192
#: Largest lattice :func:`grid_points` lays (24 bytes a point: 240 MB); 847 by default.
MAX_GRID_POINTS = 10**7
#: Largest grid search: placements x K UEs scored (about 150 ns each, measured: 1e10 is
#: about 25 min); the default, M = 2 and K = 25, scores 359 128 x 25 = 9e6. The placements
#: themselves are held as index pairs (16 bytes each) and the lattice's link budgets as a
#: table of points x K (9 bytes each), so each is also bounded by MAX_SCORE_ELEMENTS.
MAX_GRID_WORK = 10**10
_GRID_NS_PER_EVALUATION = 150.0


class _NonEmptyVector(Vector):
    """A :class:`~mapopt.validation.Vector` of any length but zero."""

    def __init__(self, item: Constraint) -> None:
        super().__init__(None, item)

    def convert(self, value: Any) -> Any:
        out = super().convert(value)
        return REJECT if out == () else out

    def describe(self) -> str:
        return "a non-empty " + super().describe().removeprefix("a ")


#: The checks of :func:`solve_snapshot`'s scalar arguments (as a settings table).
SOLVE_CONSTRAINTS: dict[str, Constraint] = {
    "config": Optional(InstanceOf(ScenarioConfig)),
    "n_maps": Optional(Integer(1)),
    "method": Options(METHODS),
    "seed": Integer(0, MAX_SEED),
    "n_random_starts": Integer(0, MAX_RANDOM_STARTS),
    "grid_spacing_m": Real(0, closed="right"),
    "grid_altitudes_m": Optional(_NonEmptyVector(Real())),
    "map_aware": Boolean(),
}


_CONFIG = InstanceOf(ScenarioConfig)


def _check_nlp_size(m: int, k: int, n_random: int) -> None:
    """Refuse an NLP (M x K surrogate terms) or a candidate scoring beyond the bounds."""
    check_nlp_terms({"n_maps": m, "K": k}, name="n_maps", hint="; use method='kmeans' or fewer UEs")
    cands = (n_random + 4) * (1 + len(CONTINUATION))  # every start and each stage's optimum
    if cands * m * k > MAX_SCORE_ELEMENTS:
        raise invalid(
            "n_random_starts",
            n_random,
            f"small enough for M={m}, K={k}: {cands} candidates x M x K = {cands * m * k:.3g} "
            f"link values scored at once, beyond MAX_SCORE_ELEMENTS={MAX_SCORE_ELEMENTS:g}",
        )


def solve_snapshot(
    ue_positions_m: Any,
    demands_bps: Any,
    config: ScenarioConfig | None = None,
    *,
    n_maps: int | None = None,
    method: str = "nlp",
    seed: int = 0,
    n_random_starts: int = 6,
    grid_spacing_m: float = 20.0,
    grid_altitudes_m: Sequence[float] | None = None,
    map_aware: bool = False,
) -> tuple[np.ndarray, SnapshotResult]:
    """MAP positions (M, 3) maximising the mean-channel sum-rate, and their evaluation.

    ``ue_positions_m`` (K, 3), or (K, 2) at the config's UE height, every
    coordinate within +-:data:`mapopt.validation.MAX_COORDINATE_M` and every UE below the MAPs'
    ``min_altitude_m``; ``demands_bps`` (K,) non-negative; ``n_maps`` defaults
    to ``config.n_maps``; ``method`` one of ``"kmeans"``, ``"nlp"``, ``"grid"``
    (M <= 2 only); ``seed`` (an int in [0, 2**32 - 1], scikit-learn's range)
    drives KMeans and the random starts.
    ``n_random_starts`` (nlp, at most ``MAX_RANDOM_STARTS`` = 1000) adds uniformly
    drawn starts to the structured ones; ``grid_spacing_m`` and ``grid_altitudes_m``
    (None: a fixed set from 12 m to 80 m, clipped to the zone) define the grid
    lattice. Sizes whose memory or time would be absurd are refused up front with
    the estimate: the NLP's M x K (``MAX_NLP_TERMS``), the exact scoring of M x K per
    placement (``MAX_SCORE_ELEMENTS``), the grid's points (``MAX_GRID_POINTS``) and
    its placements x K (``MAX_GRID_WORK``). With no UE
    (K = 0), ``"kmeans"`` and ``"nlp"`` park the MAPs at the zone's centre, lowest
    altitude. With a city every placement lies outside its buildings (the module's
    docstring); ``map_aware`` (a bool) uses the map-aware target rule there.
    Returns ``(positions, result)``, ``result`` being
    :func:`mapopt.evaluate_snapshot` at ``positions`` (mean channel).
    """
    given = dict(
        config=config,
        n_maps=n_maps,
        method=method,
        seed=seed,
        n_random_starts=n_random_starts,
        grid_spacing_m=grid_spacing_m,
        grid_altitudes_m=grid_altitudes_m,
        map_aware=map_aware,
    )
    args = {name: validate(name, given[name], c) for name, c in SOLVE_CONSTRAINTS.items()}
    cfg = ScenarioConfig() if args["config"] is None else args["config"]
    m = cfg.n_maps if args["n_maps"] is None else args["n_maps"]
    method, seed = args["method"], args["seed"]
    ues = as_positions("ue_positions_m", ue_positions_m, default_height_m=cfg.link.ue_height_m)
    demand = as_demands("demands_bps", demands_bps, ues.shape[0])
    if ues.shape[0] and np.max(ues[:, 2]) >= cfg.min_altitude_m:
        i = int(np.argmax(ues[:, 2]))
        raise invalid(
            f"ue_positions_m[{i}]",
            tuple(ues[i].tolist()),
            f"below min_altitude_m={cfg.min_altitude_m} (the MAPs fly above the UEs)",
        )
    if method == "grid" and m > 2:
        raise invalid("n_maps", m, "1 or 2 for method='grid'")
    k = ues.shape[0]
    if m * max(k, 1) > MAX_SCORE_ELEMENTS:
        raise invalid(
            "n_maps",
            m,
            f"small enough that M x K = {m} x {k} = {m * max(k, 1):.3g} link values fit "
            f"MAX_SCORE_ELEMENTS={MAX_SCORE_ELEMENTS:g} (8 bytes each, several copies)",
        )
    if method == "nlp":
        _check_nlp_size(m, k, args["n_random_starts"])
    elif method == "grid":
        _check_grid_size(cfg, m, k, args["grid_spacing_m"], args["grid_altitudes_m"])

    aware = args["map_aware"]
    if method == "kmeans":
        pos = _kmeans_placement(ues, m, cfg, seed, aware)
    elif method == "grid":
        spacing, alts = args["grid_spacing_m"], args["grid_altitudes_m"]
        pos = _grid_search(ues, demand, m, cfg, spacing, alts, aware, seed)
    else:
        pos = _nlp(ues, demand, m, cfg, seed, args["n_random_starts"], aware)
    return pos, evaluate_snapshot(pos, ues, demand, cfg)


def kmeans_placement(
    ues: np.ndarray,
    n_maps: int,
    config: ScenarioConfig,
    seed: int = 0,
    map_aware: bool = False,
):
    """(M, 3) KMeans centroids of the UEs' xy at their covering altitude, in the zone.

    ``ues`` (K, 3) positions, or (K, 2) at the config's UE height (as
    :func:`solve_snapshot` takes them); ``seed`` an int in [0, 2**32 - 1]. The same
    placement as ``solve_snapshot(..., method="kmeans")``, without its evaluation: with a
    city, outside its buildings, and by the map-aware target rule with ``map_aware``.
    """
    validate("config", config, _CONFIG)
    ues = as_positions("ues", ues, default_height_m=config.link.ue_height_m)
    n_maps = validate("n_maps", n_maps, Integer(1))
    seed = validate("seed", seed, SOLVE_CONSTRAINTS["seed"])
    map_aware = validate("map_aware", map_aware, SOLVE_CONSTRAINTS["map_aware"])
    if n_maps * max(ues.shape[0], 1) > MAX_SCORE_ELEMENTS:
        raise invalid(
            "n_maps", n_maps, f"at most MAX_SCORE_ELEMENTS={MAX_SCORE_ELEMENTS:g} / max(K, 1)"
        )
    return _kmeans_placement(ues, n_maps, config, seed, map_aware)


def _kmeans_placement(
    ues: np.ndarray, n_maps: int, config: ScenarioConfig, seed: int, map_aware: bool = False
):
    lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
    if ues.shape[0] == 0:  # nothing to serve: park at the zone's centre, lowest altitude
        return _outside(
            config, np.tile([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], (n_maps, 1))
        )
    xy = ues[:, :2]
    cent, lab = kmeans_sklearn(xy, n_maps, seed=seed)
    targets = np.clip(centroid_targets(cent[None], lab[None], xy[None], config)[0], lo, hi)
    city = scenario_city(config)
    if map_aware and city is not None:  # its candidates are outside the buildings already
        targets = map_aware_targets(city, ues, lab, targets, config)
    return _outside(config, targets)


def _outside(config: ScenarioConfig, positions: np.ndarray) -> np.ndarray:
    """``positions`` (..., 3), those inside the config's buildings repaired (none: as is)."""
    city = scenario_city(config)
    if city is None or not inside_buildings(city, positions).any():
        return positions
    return repair_placement(positions, config)


def repair_placement(positions_m: Any, config: ScenarioConfig) -> np.ndarray:
    """``positions_m`` (..., 3) with each point inside a building of the config's city moved
    to the nearest point outside every building, in the zone.

    The replacements are searched on the zone's ``step_m`` lattice (its points inside a
    building left out), the nearest in 3D first, then the lowest index of the lattice; a
    point outside the buildings, or every point without a city, is kept as it is. The
    city's room check leaves at least ``MIN_FREE_SHARE`` of that lattice free.

    >>> cfg = ScenarioConfig.preset("city")
    >>> from mapopt.city import inside_buildings, scenario_city
    >>> city = scenario_city(cfg)
    >>> corner = city.footprints_m[0].min(axis=0)  # a building's corner, just inside it
    >>> inside = np.array([[corner[0] + 1.0, corner[1] + 1.0, 10.0]])
    >>> bool(inside_buildings(city, inside)[0])
    True
    >>> bool(inside_buildings(city, repair_placement(inside, cfg))[0])
    False
    """
    validate("config", config, _CONFIG)
    pos = np.array(as_float_array("positions_m", positions_m, shape_tail=(3,)), dtype=float)
    city = scenario_city(config)
    if city is None:
        return pos
    flat = pos.reshape(-1, 3)
    bad = np.flatnonzero(inside_buildings(city, flat))
    if bad.size:
        free = _free_lattice(config)
        # one point at a time: a (bad x lattice) table could be large, few are inside
        for i in bad:
            d2 = ((free - flat[i]) ** 2).sum(axis=1)
            flat[i] = free[int(np.argmin(d2))]
    return flat.reshape(pos.shape)


@lru_cache(maxsize=8)
def _free_lattice(config: ScenarioConfig) -> np.ndarray:
    """(N, 3) the zone's step lattice outside the config's buildings (read-only)."""
    xs, ys, zs = lattice_axes(config)
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    free = grid[~inside_buildings(scenario_city(config), grid)]
    free.flags.writeable = False
    return free


# -- nlp ----------------------------------------------------------------------------
class SnapshotNLP:
    """The placement NLP of M MAPs and K UEs, built once and re-solved per start.

    Decision ``P`` (3, M) in the zone box; parameters: UE positions, demands,
    MBS constants and the surrogate settings (so the continuation re-uses it).
    """

    def __init__(self, config: ScenarioConfig, n_maps: int, n_ues: int) -> None:
        validate("config", config, _CONFIG)
        n_maps = validate("n_maps", n_maps, Integer(1))
        n_ues = validate("n_ues", n_ues, Integer(1))
        check_nlp_terms({"n_maps": n_maps, "n_ues": n_ues})
        self.config, self.m, self.k = config, n_maps, n_ues
        self.surrogate = SurrogateModel(config)
        f = self.surrogate.casadi_function(n_maps, n_ues)
        opti = ca.Opti()
        self.P = opti.variable(3, n_maps)
        self.U = opti.parameter(3, n_ues)
        self.demand = opti.parameter(n_ues)
        self.snr_mbs = opti.parameter(n_ues)
        self.se_mbs = opti.parameter(n_ues)
        self.served_mbs = opti.parameter(n_ues)
        self.settings = opti.parameter(3)
        self.norm = opti.parameter()
        rate = f(
            self.P,
            self.U,
            1,
            self.demand,
            self.snr_mbs,
            self.se_mbs,
            self.served_mbs,
            self.settings,
            self.norm,
        )
        opti.minimize(-rate)
        lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
        opti.subject_to(
            opti.bounded(np.tile(lo[:, None], n_maps), self.P, np.tile(hi[:, None], n_maps))
        )
        opti.solver("ipopt", dict(_IPOPT_OPTIONS))
        self.opti = opti

    def set_snapshot(self, ues: np.ndarray, demand: np.ndarray) -> None:
        """Load UE positions (K, 3) and demands (K,)."""
        snr, se, served = self.surrogate.mbs_terms(ues, demand)
        self.opti.set_value(self.served_mbs, served)
        self.opti.set_value(self.U, ues.T)
        self.opti.set_value(self.demand, demand)
        self.opti.set_value(self.snr_mbs, snr)
        self.opti.set_value(self.se_mbs, se)
        self.opti.set_value(self.norm, max(float(demand.sum()), 1.0))

    def solve(self, start: np.ndarray, settings: SurrogateSettings) -> np.ndarray:
        """Local optimum (M, 3) from ``start`` (M, 3); the last iterate if IPOPT fails."""
        self.opti.set_value(self.settings, settings.as_vector())
        self.opti.set_initial(self.P, start.T)
        try:
            sol = self.opti.solve()
            out = np.asarray(sol.value(self.P), float).reshape(3, self.m).T
        except RuntimeError:  # e.g. an evaluation error: keep the start
            return start.copy()
        return out if np.all(np.isfinite(out)) else start.copy()


def snapshot_nlp(config: ScenarioConfig, n_maps: int, n_ues: int) -> SnapshotNLP:
    """The cached :class:`SnapshotNLP` of a (config, M, K): built once per shape."""
    validate("config", config, _CONFIG)
    return _snapshot_nlp(
        config, validate("n_maps", n_maps, Integer(1)), validate("n_ues", n_ues, Integer(1))
    )


@lru_cache(maxsize=16)
def _snapshot_nlp(config: ScenarioConfig, n_maps: int, n_ues: int) -> SnapshotNLP:
    return SnapshotNLP(config, n_maps, n_ues)


snapshot_nlp.cache_clear = _snapshot_nlp.cache_clear  # type: ignore[attr-defined]


def _starts(
    ues: np.ndarray, m: int, cfg: ScenarioConfig, seed: int, n_random: int, map_aware: bool
):
    """Structured starts (kmeans, its altitude variants, sub-clusterings) and random ones;
    with ``map_aware`` the map-aware kmeans placement comes first."""
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    rng = np.random.default_rng(seed)
    base = _kmeans_placement(ues, m, cfg, seed)
    starts = [base]
    if map_aware and scenario_city(cfg) is not None:
        starts.insert(0, _kmeans_placement(ues, m, cfg, seed, map_aware=True))
    for scale in (0.7, 1.4):  # lower (less loss) and higher (more coverage)
        alt = base.copy()
        alt[:, 2] = cfg.link.ue_height_m + scale * (base[:, 2] - cfg.link.ue_height_m)
        starts.append(np.clip(alt, lo, hi))
    if ues.shape[0] >= m + 1:  # finer clusterings: the M largest of M + 1 clusters
        fine = _kmeans_placement(ues, m + 1, cfg, seed)
        xy = ues[:, :2]
        near = np.linalg.norm(xy[:, None] - fine[None, :, :2], axis=-1).argmin(axis=1)
        biggest = np.argsort(-np.bincount(near, minlength=m + 1), kind="stable")[:m]
        starts.append(fine[biggest])
    for _ in range(n_random):
        pick = ues[rng.integers(0, ues.shape[0], m), :2]  # over a random UE each
        z = rng.uniform(lo[2], min(hi[2], lo[2] + 60.0), (m, 1))
        starts.append(np.clip(np.concatenate([pick, z], axis=1), lo, hi))
    return starts


def network_model(config: ScenarioConfig) -> NetworkModel:
    """One :class:`NetworkModel` per (frozen, hashable) config."""
    return _network_model(validate("config", config, _CONFIG))


@lru_cache(maxsize=16)
def _network_model(config: ScenarioConfig) -> NetworkModel:
    return NetworkModel(config)


network_model.cache_clear = _network_model.cache_clear  # type: ignore[attr-defined]


def _exact_rates(cfg: ScenarioConfig, cands: np.ndarray, ues: np.ndarray, demand: np.ndarray):
    """(N,) exact mean-channel sum-rate of N candidate placements (N, M, 3)."""
    model = network_model(cfg)
    n = cands.shape[0]
    state = model.evaluate(
        cands, np.broadcast_to(ues, (n,) + ues.shape), np.broadcast_to(demand, (n, demand.size))
    )
    return state.sum_rate_bps


def _nlp(ues, demand, m, cfg, seed, n_random, map_aware=False) -> np.ndarray:
    if ues.shape[0] == 0:  # nothing to serve: the kmeans answer (parked), no random starts
        return _kmeans_placement(ues, m, cfg, seed)
    starts = _starts(ues, m, cfg, seed, n_random, map_aware)
    nlp = snapshot_nlp(cfg, m, ues.shape[0])
    nlp.set_snapshot(ues, demand)
    cands = list(starts)
    for start in starts:
        x = start
        for stage in CONTINUATION:
            x = nlp.solve(x, stage)
            cands.append(x)
    lo, hi = np.asarray(cfg.zone_low_m), np.asarray(cfg.zone_high_m)
    # the surrogate knows no buildings: a local optimum inside one is repaired, then scored
    cands_arr = _outside(cfg, np.clip(np.stack(cands), lo, hi))
    rates = _exact_rates(cfg, cands_arr, ues, demand)
    return cands_arr[int(np.argmax(rates))]  # first best: the kmeans start wins ties


# -- grid ---------------------------------------------------------------------------
def _grid_axes(
    config: Any, spacing_m: Any, altitudes_m: Any
) -> tuple[float, np.ndarray, int, int, np.ndarray]:
    """Checked ``(spacing, lo, n_x, n_y, altitudes)`` of the grid, the lattice not laid."""
    validate("config", config, _CONFIG)
    spacing_m = validate("grid_spacing_m", spacing_m, SOLVE_CONSTRAINTS["grid_spacing_m"])
    altitudes_m = validate("grid_altitudes_m", altitudes_m, SOLVE_CONSTRAINTS["grid_altitudes_m"])
    lo, hi = np.asarray(config.zone_low_m), np.asarray(config.zone_high_m)
    alts = np.asarray(altitudes_m or _DEFAULT_GRID_ALTITUDES_M, float)
    alts = np.unique(np.clip(alts, lo[2], hi[2]))
    # len(np.arange(lo, hi + 1e-9, spacing)), numpy's own formula, without laying it (capped
    # at 1e100 a side, so that the products below stay floats)
    nx_, ny_ = (math.ceil(min((hi[a] + 1e-9 - lo[a]) / spacing_m, 1e100)) for a in (0, 1))
    return spacing_m, lo, nx_, ny_, alts


def grid_points_count(
    config: ScenarioConfig, spacing_m: float = 20.0, altitudes_m: Sequence[float] | None = None
) -> int:
    """len(:func:`grid_points`) of these arguments, without laying the lattice."""
    _, _, nx_, ny_, alts = _grid_axes(config, spacing_m, altitudes_m)
    return nx_ * ny_ * alts.size


def grid_points(
    config: ScenarioConfig, spacing_m: float = 20.0, altitudes_m: Sequence[float] | None = None
) -> np.ndarray:
    """(N, 3) lattice of the grid search: xy every ``spacing_m``, the given altitudes.

    At most ``MAX_GRID_POINTS`` points: a finer lattice is refused before it is laid.
    """
    spacing_m, lo, nx_, ny_, alts = _grid_axes(config, spacing_m, altitudes_m)
    _refuse_grid_points(spacing_m, nx_, ny_, alts.size)
    hi = np.asarray(config.zone_high_m)
    xs = np.arange(lo[0], hi[0] + 1e-9, spacing_m)
    ys = np.arange(lo[1], hi[1] + 1e-9, spacing_m)
    gx, gy, gz = np.meshgrid(xs, ys, alts, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)


def _refuse_grid_points(spacing_m: float, nx_: int, ny_: int, n_alts: int) -> None:
    n = nx_ * ny_ * n_alts
    if n > MAX_GRID_POINTS:
        raise invalid(
            "grid_spacing_m",
            spacing_m,
            f"coarse enough for at most MAX_GRID_POINTS={MAX_GRID_POINTS:g} grid points: this "
            f"one gives {nx_:.3g} x {ny_:.3g} x {n_alts} altitudes = {n:.3g} points "
            f"({n * 24 / 1e9:.3g} GB)",
        )


def _check_grid_size(
    cfg: ScenarioConfig, m: int, k: int, spacing_m: float, altitudes_m: Any
) -> None:
    """Refuse a grid search whose lattice, placements, link table or work would be absurd."""
    _, _, nx_, ny_, alts = _grid_axes(cfg, spacing_m, altitudes_m)
    _refuse_grid_points(spacing_m, nx_, ny_, alts.size)
    n = nx_ * ny_ * alts.size
    placements = n if m == 1 else n * (n + 1) // 2
    work = placements * max(k, 1)
    why = None
    if n * max(k, 1) > MAX_SCORE_ELEMENTS:
        why = f"{n} points x {k} UEs = {n * max(k, 1):.3g} link budgets to tabulate"
    elif placements * 2 > MAX_SCORE_ELEMENTS:
        why = f"{placements:.3g} placements of M={m} MAPs to hold as index pairs"
    elif work > MAX_GRID_WORK:
        why = f"{placements:.3g} placements x {k} UEs = {work:.3g} evaluations"
    if why is not None:
        minutes = work * _GRID_NS_PER_EVALUATION * 1e-9 / 60.0
        raise invalid(
            "grid_spacing_m",
            spacing_m,
            f"coarse enough for the grid search: its {n} points give {why} (the search would "
            f"take about {minutes:.3g} min at {_GRID_NS_PER_EVALUATION:g} ns per placement and "
            f"UE); the bounds are MAX_GRID_WORK={MAX_GRID_WORK:g} evaluations and "
            f"MAX_SCORE_ELEMENTS={MAX_SCORE_ELEMENTS:g} values held at once",
        )


class _TabulatedLinks(NetworkModel):
    """NetworkModel whose link budgets are looked up in a table of the lattice points.

    The grid search evaluates ~10^5 placements built from ~10^3 lattice points;
    every link budget is computed once by the real :meth:`NetworkModel.map_links`
    (element-wise, so the values are bit-identical), and :meth:`evaluate` (the
    exact association, SINR and rates) runs unchanged on chunks of placements.
    """

    def tabulate(self, points: np.ndarray, ues: np.ndarray) -> None:
        self.chunk = None
        rx, inside = NetworkModel.map_links(self, points[None], ues[None])  # (1, K, N)
        self._rx, self._inside = rx[0].T, inside[0].T  # (N, K)
        self._mbs = NetworkModel.mbs_links(self, ues[None])  # (1, K)
        self.chunk: np.ndarray | None = None

    def los_state(self, map_pos, ue_pos):
        # the table holds the links' LoS states already: none to recompute per chunk
        return None if self.chunk is not None else NetworkModel.los_state(self, map_pos, ue_pos)

    def map_links(self, map_pos, ue_pos, draws=None):
        idx = self.chunk  # (B, M) lattice indices of the placements being evaluated
        return self._rx[idx].transpose(0, 2, 1), self._inside[idx].transpose(0, 2, 1)

    def mbs_links(self, ue_pos, draws=None):
        return np.broadcast_to(self._mbs, ue_pos.shape[:2])

    def _map_powers(self, map_pos, ue_pos, draws):
        # the table answers for the whole chunk of placements at once: no sub-chunks
        return self._map_powers_chunk(map_pos, ue_pos, draws)


def _grid_search(
    ues, demand, m, cfg, spacing_m, altitudes_m, map_aware=False, seed=0
) -> np.ndarray:
    pts = grid_points(cfg, spacing_m, altitudes_m)
    city = scenario_city(cfg)
    if city is not None:  # no placement inside a building; the map-aware targets join
        pts = pts[~inside_buildings(city, pts)]
        if map_aware and ues.shape[0]:
            pts = np.concatenate([pts, _kmeans_placement(ues, m, cfg, seed, map_aware=True)])
    if m == 1:
        combos = np.arange(pts.shape[0])[:, None]
    else:  # MAPs are interchangeable: unordered pairs, a shared point included
        i, j = np.triu_indices(pts.shape[0])
        combos = np.stack([i, j], axis=1)
    model = _TabulatedLinks(cfg)
    model.tabulate(pts, ues)
    best_rate, best = -np.inf, combos[0]
    for s in range(0, combos.shape[0], _GRID_CHUNK):
        chunk = combos[s : s + _GRID_CHUNK]
        n = chunk.shape[0]
        model.chunk = chunk
        state = model.evaluate(
            pts[chunk],
            np.broadcast_to(ues, (n,) + ues.shape),
            np.broadcast_to(demand, (n, demand.size)),
        )
        rates = state.sum_rate_bps
        top = int(np.argmax(rates))
        if rates[top] > best_rate:
            best_rate, best = float(rates[top]), chunk[top]
    return pts[best]


__all__ = [
    "MAX_COORDINATE_M",
    "METHODS",
    "SnapshotNLP",
    "MAX_GRID_POINTS",
    "MAX_GRID_WORK",
    "grid_points",
    "grid_points_count",
    "kmeans_placement",
    "repair_placement",
    "solve_snapshot",
]
