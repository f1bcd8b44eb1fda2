"""A certified upper bound on the sum-rate of one snapshot, beside :func:`solve_snapshot`.

:func:`bound_snapshot` bounds ``max`` over MAP placements in a region of the sum-rate
:func:`mapopt.evaluate_snapshot` computes (mean channel) for fixed UEs and demands, by a
chain of relaxations, each an inequality proved in ``docs/optimality.md``:

1. interference dropped (SINR <= SNR: inter-cell, intra-cell leakage, idle MAPs);
2. any association that respects capacity (and, under ``coverage_max_snr``, the
   aperture) instead of deferred acceptance, fractional shares allowed;
3. the region cut into boxes (cells), each UE-cell link budget bounded by its best
   point (distance and elevation intervals; the LoS mixture is monotone in elevation;
   the cell can cover a UE if any of its points can);
4. a mixed-integer programme over the cells (``scipy.optimize.milp``, HiGHS), whose dual
   bound is the certificate.

The cells the programme's optimum uses are then split (branch and bound) and the
programme solved again until the gap to the best placement found (evaluated exactly)
is below ``gap_target`` or the time budget ends.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp

from baselines.checks import MAX_SEED
from baselines.snapshot import kmeans_placement, network_model, solve_snapshot
from mapopt import channel
from mapopt.config import ScenarioConfig
from mapopt.network import spectral_efficiency
from mapopt.snapshot import evaluate_snapshot
from mapopt.units import db_to_linear, thermal_noise_dbm
from mapopt.validation import (
    MAX_COORDINATE_M,
    Constraint,
    InstanceOf,
    Integer,
    Optional,
    Real,
    as_demands,
    as_float_array,
    as_positions,
    invalid,
    validate,
)

__all__ = ["BOUND_CONSTRAINTS", "BoundResult", "bound_snapshot"]

#: Edge (m) of the first cells the region is cut into (fewer where the box is thin).
INITIAL_CELL_M = 25.0
#: Cells of one box at the start, at most (the edge grows to keep within it).
MAX_INITIAL_CELLS = 4096
#: Largest partition: cells x UEs link bounds (8 bytes each, a few copies).
MAX_CELL_LINKS = 2 * 10**6
#: A cell whose longest edge is below this is not split again (m).
MIN_CELL_M = 0.05
#: Safety margins of the certificate, on the safe side of floating-point rounding: a
#: link budget is raised by this many dB, an elevation widened by this many degrees,
#: and the programme's dual bound raised by this relative amount (HiGHS's tolerances).
SLACK_DB = 1e-6
SLACK_DEG = 1e-7
SLACK_REL = 1e-6

#: The checks of :func:`bound_snapshot`'s scalar arguments.
BOUND_CONSTRAINTS: dict[str, Constraint] = {
    "config": Optional(InstanceOf(ScenarioConfig)),
    "n_maps": Integer(1, 10**4),
    "time_budget_s": Real(0, 86_400, closed="right"),
    "gap_target": Real(0, 1e6),
    "seed": Integer(0, MAX_SEED),
}


@dataclass(frozen=True)
class BoundResult:
    """A certified upper bound on one snapshot's sum-rate and the best placement found."""

    bound_bps: float
    """Upper bound on the mean-channel sum-rate of every placement in the region."""
    best_placement_m: np.ndarray
    """(M, 3) the best placement found, inside the region."""
    best_sum_rate_bps: float
    """``evaluate_snapshot`` of ``best_placement_m``: a feasible value, <= ``bound_bps``."""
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
) -> BoundResult:
    """Certified upper bound on ``max`` over placements of ``evaluate_snapshot``'s sum-rate.

    ``ue_positions_m`` (K, 3), or (K, 2) at the config's UE height; ``demands_bps`` (K,);
    ``n_maps`` M >= 1. ``region``: None (every MAP anywhere in the config's zone), a box
    (2, 3) ``[low, high]`` shared by all MAPs, or (M, 2, 3) one box per MAP (a reachable
    set); every box above every UE. ``start_m``: None, or placements (M, 3) or (P, M, 3)
    inside the region evaluated as incumbents (e.g. ``solve_snapshot``'s). ``seed`` drives
    the KMeans incumbent. Stops when ``gap <= gap_target`` or after ``time_budget_s``
    (one programme may overrun it by its own time limit's slack). The bound is for the
    mean channel (``rng=None``); configs it cannot bound soundly are refused
    (``map_radio.air_to_ground_model`` other than ``al_hourani``).

    >>> import numpy as np
    >>> ues = np.array([[40.0, 40.0], [45.0, 50.0], [150.0, 160.0], [160.0, 150.0]])
    >>> res = bound_snapshot(ues, np.full(4, 1e9), n_maps=2)
    >>> res.best_sum_rate_bps <= res.bound_bps <= 4e9 * (1 + 1e-6), res.best_placement_m.shape
    (True, (2, 3))
    """
    t0 = time.perf_counter()
    given = dict(
        config=config, n_maps=n_maps, time_budget_s=time_budget_s, gap_target=gap_target, seed=seed
    )
    args = {name: validate(name, given[name], c) for name, c in BOUND_CONSTRAINTS.items()}
    cfg = ScenarioConfig() if args["config"] is None else args["config"]
    m, budget, target = args["n_maps"], args["time_budget_s"], args["gap_target"]
    _check_supported(cfg)
    ues = as_positions("ue_positions_m", ue_positions_m, default_height_m=cfg.link.ue_height_m)
    demand = as_demands("demands_bps", demands_bps, ues.shape[0])
    boxes = _as_region(region, m, cfg, ues)
    starts = _as_starts(start_m, m, boxes)
    prob = _Problem(cfg, ues, demand, boxes, m)
    incumbents = list(starts)
    if ues.shape[0] and boxes.shape[0] == 1:
        km = kmeans_placement(ues, m, cfg, args["seed"])
        incumbents.append(np.clip(km, boxes[0, 0], boxes[0, 1]))
    incumbents.append(np.broadcast_to(boxes[:, 0], (m, 3)).copy())  # the lowest corner
    best_pos, best = prob.best_of(np.stack(incumbents))

    lo, hi, grp = prob.initial_cells()
    bound = prob.demand_cap()
    iterations = 0
    while True:
        gap = _gap(bound, best)
        left = budget - (time.perf_counter() - t0)
        if gap <= target or left <= 0:
            break
        sol = prob.solve(lo, hi, grp, left)
        iterations += 1
        if sol is None:  # timed out without a dual bound: keep the last certificate
            break
        bound = min(bound, sol.bound_bps)
        cand = prob.primal(sol, lo, hi, grp, best_pos)
        if cand[1] > best:
            best_pos, best = cand
        if iterations == 1 and _nlp_applies(boxes, ues, cfg) and _gap(bound, best) > target:
            # not proven at once: the snapshot solver's NLP (no random start) as an incumbent
            nlp, _ = solve_snapshot(ues, demand, cfg, n_maps=m, seed=args["seed"],
                                    n_random_starts=0)  # fmt: skip
            cand = prob.best_of(np.clip(nlp, boxes[0, 0], boxes[0, 1])[None])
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
    final = evaluate_snapshot(best_pos, ues, demand, cfg)
    best = final.sum_rate_bps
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


def _nlp_applies(boxes: np.ndarray, ues: np.ndarray, cfg: ScenarioConfig) -> bool:
    """Whether solve_snapshot takes this snapshot: one shared box, UEs below the zone."""
    return boxes.shape[0] == 1 and ues.shape[0] > 0 and np.max(ues[:, 2]) < cfg.min_altitude_m


def _gap(bound: float, best: float) -> float:
    if best > 0:
        return max(bound / best - 1.0, 0.0)
    return 0.0 if bound <= 0 else math.inf


def _check_supported(cfg: ScenarioConfig) -> None:
    """Refuse what the relaxation cannot bound soundly yet."""
    model = cfg.map_radio.air_to_ground_model
    if model != "al_hourani":
        raise invalid(
            "config.map_radio.air_to_ground_model",
            model,
            "'al_hourani' for bound_snapshot (the TR 36.777 laws' interval bounds over a "
            "cell are not written yet)",
        )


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
class _Solution:
    bound_bps: float
    counts: np.ndarray  # (C,) MAPs per cell
    shares: dict[tuple[int, int], float]  # (UE, cell) -> association share


class _Problem:
    """The relaxation's data for one snapshot: link budgets, the programme, the primal."""

    def __init__(
        self, cfg: ScenarioConfig, ues: np.ndarray, demand: np.ndarray, boxes: np.ndarray, m: int
    ) -> None:
        self.cfg, self.ues, self.demand, self.boxes = cfg, ues, demand, boxes
        #: the stability rows of deferred acceptance (step 5); off only to test the others
        self.stability = True
        self.k = ues.shape[0]
        shared_box = boxes.shape[0] == 1
        #: MAPs per box, and the MAP indices of each box (its MAPs are interchangeable)
        self.sizes = np.array([m]) if shared_box else np.ones(m, int)
        self.members = [list(range(m))] if shared_box else [[i] for i in range(m)]
        radio, link = cfg.map_radio, cfg.link
        self.a, self.b, self.eta_los, self.eta_nlos = radio.s_curve()
        self.main_dbi, self.side_dbi = radio.mainlobe_gain(), radio.sidelobe_gain_dbi
        self.noise_dbm = thermal_noise_dbm(
            radio.bandwidth_hz, link.noise_psd_dbm_per_hz, link.noise_figure_db
        )
        self.coverage_rule = link.association_rule == "coverage_max_snr"
        self.map_shared, self.mbs_shared = (mode == "shared" for mode in cfg.bandwidth_modes)
        # the MBS tier does not depend on the placement: its SNR from any valid one
        top = np.broadcast_to(boxes[:, 1], (m, 3))
        if self.k:
            snr_db = evaluate_snapshot(top, ues, demand, cfg).snr_db[:, -1]
            self.mbs_se = spectral_efficiency(db_to_linear(snr_db + SLACK_DB))
        else:
            self.mbs_se = np.zeros(0)
        # per-UE cap of the MBS tier: the whole band, no leakage (shared: at most that)
        self.mbs_cap = np.minimum(demand, cfg.mbs.bandwidth_hz * self.mbs_se)

    # -- link budgets over a cell ---------------------------------------------------
    def los_excess_db(self, elevation_deg: np.ndarray) -> np.ndarray:
        """The mean LoS/NLoS excess loss at ``elevation_deg`` (Eq. (2) beside the FSPL)."""
        p_los = channel.los_probability(elevation_deg, self.a, self.b)
        return channel.los_mixture_db(p_los, self.eta_los, self.eta_nlos)

    def link_bounds(
        self, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Upper bounds on the spectral efficiency (K, C) of each UE-cell link at any point
        of the cell (interference dropped), whether the cell may serve the UE (K, C), and
        whether every point of the cell has the UE inside its aperture (K, C)."""
        u = self.ues[:, None, :]  # (K, 1, 3)
        gap_lo, gap_hi = lo[None] - u, u - hi[None]  # (K, C, 3)
        near = np.maximum(np.maximum(gap_lo, gap_hi), 0.0)
        far = np.maximum(np.abs(lo[None] - u), np.abs(hi[None] - u))
        h_min = np.hypot(near[..., 0], near[..., 1])
        h_max = np.hypot(far[..., 0], far[..., 1])
        v_lo, v_hi = lo[None, :, 2] - u[..., 2], hi[None, :, 2] - u[..., 2]
        d_min = np.maximum(np.hypot(h_min, v_lo), self.cfg.link.min_distance_m)
        elev_hi = channel.elevation_deg(h_min, v_hi) + SLACK_DEG
        elev_lo = channel.elevation_deg(h_max, v_lo) - SLACK_DEG
        # the LoS excess is monotone in elevation: the least at one end of the interval
        excess = np.minimum(*(self.los_excess_db(e) for e in (elev_hi, elev_lo)))
        aperture = self.cfg.map_radio.aperture_deg
        can_in = channel.in_aperture(elev_hi, aperture)
        can_out = ~channel.in_aperture(elev_lo, aperture)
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
        fspl = channel.free_space_path_loss_db(d_min, self.cfg.map_radio.carrier_hz)
        rx_dbm = self.cfg.map_radio.tx_power_dbm + gain - fspl - excess + SLACK_DB
        se = spectral_efficiency(db_to_linear(rx_dbm - self.noise_dbm))
        return np.where(allowed, se, 0.0), allowed, ~can_out

    def demand_cap(self) -> float:
        """The trivial bound: every UE at its demand."""
        return float(np.sum(self.demand)) * (1.0 + SLACK_REL)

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
        se, allowed, certain = self.link_bounds(lo, hi)
        cap = np.minimum(d[:, None], cfg.map_radio.bandwidth_hz * se)  # (K, C) per-UE cap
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
        live = np.flatnonzero(_undominated(np.concatenate(feats).T, grp))
        c_all, c = c, live.size
        se, cap, gain = se[:, live], cap[:, live], gain[:, live]
        keep, certain, grp = keep[:, live], certain[:, live], grp[live]
        ku, cu = np.nonzero(keep)
        p = ku.size
        n_y = p if self.map_shared else 0
        mbs_k = np.flatnonzero((self.mbs_cap > 0) & self.mbs_shared)
        n_mbs = mbs_k.size
        n_st = c + c + k if stable else 0
        # variables: [n (C, integer) | w (P) | y (n_y) | y_mbs (n_mbs) | u (C) f (C) z (K)]
        # (u, f, z binary: cell used, cell full, UE served by a MAP); rates / scale
        nv = c + p + n_y + n_mbs + n_st
        iw, iy, im, iu = c, c + p, c + p + n_y, c + p + n_y + n_mbs
        i_f, iz = iu + c, iu + 2 * c
        obj = np.zeros(nv)
        if self.map_shared:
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
        if self.map_shared:  # y <= cap w, and each MAP's band: sum y / (B se) <= n
            add(r + np.arange(p), iy + np.arange(p), np.ones(p))
            add(r + np.arange(p), iw + np.arange(p), -cap[ku, cu] / scale)
            rhs.append(np.zeros(p))
            r += p
            se_p = se[ku, cu]
            band = np.where(se_p > 0, scale / (cfg.map_radio.bandwidth_hz * se_p + 1e-300), 0.0)
            add(r + cu, iy + np.arange(p), band)
            add(r + np.arange(c), np.arange(c), -np.ones(c))
            rhs.append(np.zeros(c))
            r += c
        # each box: at most its MAPs
        ng = self.boxes.shape[0]
        add(r + grp, np.arange(c), np.ones(c))
        rhs.append(self.sizes.astype(float))
        r += ng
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
        integrality[iu:] = 1
        ub = np.concatenate(rhs)
        lb = np.full(r, -np.inf)
        if eq_rows:
            lb[np.concatenate(eq_rows)] = ub[np.concatenate(eq_rows)]
        res = milp(
            -obj,
            constraints=LinearConstraint(a_mat, lb, ub),
            integrality=integrality,
            bounds=Bounds(lower, upper),
            options={"time_limit": max(time_s, 0.05), "mip_rel_gap": 1e-7},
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

    # -- feasible placements -------------------------------------------------------------
    def best_of(self, placements: np.ndarray) -> tuple[np.ndarray, float]:
        """The best of (B, M, 3) placements by the exact model (mean channel)."""
        model = network_model(self.cfg)
        b = placements.shape[0]
        ues = np.broadcast_to(self.ues, (b,) + self.ues.shape)
        dem = np.broadcast_to(self.demand, (b, self.k))
        rates = model.evaluate(placements, ues, dem).sum_rate_bps
        i = int(np.argmax(rates))
        return placements[i].copy(), float(rates[i])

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
