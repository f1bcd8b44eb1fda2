"""Where DA-PPO loses to the centralized benchmark: the measurements behind the diagnosis
in ``learned/README.md`` ("Diagnosis: where DA-PPO loses to the centralized benchmark").

Run from the repository root (nothing is downloaded; every number is seeded)::

    python3 studies/diagnose.py --out docs/figures           # 50 deployments, 1000 slots
    python3 studies/diagnose.py --out results/quick --quick  # smoke size, under a minute

A study, not product: a script outside the installed package that uses only public names
of ``mapopt`` and ``evaluation``. It needs the centralized benchmark (``baselines``) beside
DA-PPO (``learned``), and neither planner package may import the other.

Two sweeps of :func:`evaluation.harness.run_sweep` (so the deployments and numbers are
those of ``docs/results.md``: run r uses ``scenario_seed(seed, r)``, common random
numbers): moving UEs (group random waypoint, 0.8 m/s) with DA-PPO greedy, DA-PPO sampled
and the centralized benchmark with tau_c = 1, and static UEs with the same two DA-PPO
variants against tau_c = 200 (the benchmark of the paper's static figure). The sweeps are
kept under ``--cache`` (default ``results/diagnose``) and only missing runs are computed.

A stored run keeps the MAP positions, not who served whom. Every run is therefore
*replayed*: :func:`mapopt.planning.rollout` (the one episode loop) drives a
:class:`PathPlanner` that flies the moves read back from the positions through the run's
scenario seed, which reproduces the episode exactly (its per-slot sum-rate is checked
against the stored one), and its ``on_step`` hook records each slot's association,
aperture coverage, capacity, interference and clustering targets.

The demand not served in a slot splits exactly into three parts:

* *coverage*: UEs inside no MAP's aperture, left to the MBS (demand minus their MBS rate);
* *capacity*: UEs inside some MAP's aperture but refused by full MAPs (C3), left to the MBS;
* *link*: UEs served by a MAP below their demand (SINR too low). Each such UE-slot is
  classed by the mean channel (no fading): *range* if even the interference-free SNR of
  its link cannot carry the demand, *interference* if the SNR could but the SINR with the
  other transmitting MAPs cannot, *fading* otherwise.

Outputs in ``--out``: ``diagnosis_ratio.png``, ``diagnosis_drift.png``,
``diagnosis_trajectories.png``, ``diagnosis_limits.png``, ``diagnosis_static.png``,
``diagnosis_deployments.csv`` (one row per scenario, policy and deployment) and
``diagnosis_summary.json`` (the numbers quoted in the README).
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.harness import run_sweep, scenario_seed
from evaluation.plots import (
    Bars,
    Line,
    Marks,
    Panel,
    legend_below,
    legend_right,
    new_figure,
    panels_figure,
    save_png,
    top_view,
)
from evaluation.stats import ci95_halfwidth
from evaluation.store import load_run, policy_slug
from mapopt.config import ScenarioConfig
from mapopt.env.core import VectorEnv
from mapopt.kinematics import ACTION_NAMES, HOVER, unit_moves
from mapopt.network import MBS
from mapopt.planning import PlannerState, rollout
from mapopt.storage import atomic_write
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS
from mapopt.validation import Integer, validate

GREEDY = "da-ppo-paper"
SAMPLED = "da-ppo-paper:greedy=false"
REFERENCE = {"moving": "centralized", "static": "centralized:tau=200"}
"""The centralized benchmark of each scenario: tau_c = 1 when UEs move, tau_c = 200 (the
paper's static benchmark, planned once) when they do not."""
LABELS = {
    GREEDY: "DA-PPO greedy",
    SAMPLED: "DA-PPO sampled",
    "centralized": "centralized, tau_c = 1",
    "centralized:tau=200": "centralized, tau_c = 200",
}
COLOURS = {GREEDY: "tab:red", SAMPLED: "tab:orange", "reference": "tab:blue"}
STACK_M = 1.0
"""Two MAPs closer than this (3D) are *stacked*: on the 5 m lattice they then share one
point, so their observations are identical and a greedy shared policy moves them alike."""
ATTEND_M = 25.0
"""A cluster centroid with no MAP within this horizontal distance (the cluster radius) is
*unattended*."""
REPLAY_VERSION = 3
"""Bumped when the replay's arrays change (cached replays of another version are redone)."""
FULL = {"runs": 50, "steps": 1000, "static_steps": 300}
QUICK = {"runs": 2, "steps": 40, "static_steps": 30}


def scenario_config(scenario: str) -> ScenarioConfig:
    """The paper's scenario (M = 3, K = 25) with moving or static UEs."""
    model = "group_random_waypoint" if scenario == "moving" else "static"
    return ScenarioConfig().replace(**{"mobility.model": model})


def policies_of(scenario: str) -> list[str]:
    return [GREEDY, SAMPLED, REFERENCE[scenario]]


# -- replay ---------------------------------------------------------------------------------


def moves_from_positions(positions_m: np.ndarray, step_m: float) -> np.ndarray:
    """(T, M) move indices of a path (T + 1, M, 3) on the move lattice; -1 where a step
    is no single move of the action set.

    >>> p = np.array([[[0.0, 0, 10]], [[5.0, 0, 10]], [[5.0, 0, 10]], [[5.0, 0, 12]]])
    >>> moves_from_positions(p, 5.0).tolist()
    [[0], [6], [-1]]
    """
    step = np.diff(positions_m, axis=0) / step_m
    match = np.abs(step[:, :, None, :] - unit_moves()[None, None]).max(axis=-1) < 1e-9
    return np.where(match.any(axis=-1), match.argmax(axis=-1), -1)


class PathPlanner:
    """Flies a stored MAP path (T + 1, M, 3): slot t's move indices, or its displacements
    where a step is no single move of the action set (``moves`` -1 there)."""

    name = "replay"

    def __init__(self, positions_m: np.ndarray, moves: np.ndarray) -> None:
        self.positions_m = positions_m
        self.moves = moves

    def reset(self, initial_state: PlannerState, rng: np.random.Generator) -> None:
        if not np.allclose(initial_state.map_positions_m, self.positions_m[0]):
            raise ValueError("the path does not start at the seeded deployment")

    def act(self, state: PlannerState) -> np.ndarray:
        t = state.t
        if (self.moves[t] >= 0).all():
            return self.moves[t].astype(np.int64)
        return self.positions_m[t + 1] - self.positions_m[t]


def replay(config: ScenarioConfig, seed: int, positions_m: np.ndarray) -> dict[str, np.ndarray]:
    """Per-slot diagnostics of an episode given by its MAP path (T + 1, M, 3).

    Re-plays the seeded scenario with the path's moves (displacements where a step is not
    one move) through :func:`mapopt.planning.rollout` and returns arrays with a leading
    slot axis T: ``sum_rate_bps``, ``demand_bps``, ``n_served`` (T, M + 1; last: MBS),
    ``in_aperture_frac`` (active UEs inside some MAP's aperture), the three losses
    ``loss_coverage_bps``, ``loss_capacity_bps``, ``loss_link_bps``
    (``loss_interference_bps`` of it), what the MBS serves (``mbs_served_bps``), the UE
    counts (``n_outside``, ``n_refused``, ``n_short``, split ``n_short_range``,
    ``n_short_interference``), ``targets_m`` (T, C, 3), ``centres_m`` (T, C, 2, the UE
    groups' centres), ``target_distance_m`` (T, M) and ``moves`` (T, M).
    """
    steps = positions_m.shape[0] - 1
    moves = moves_from_positions(positions_m, config.step_m)
    m, c = config.n_maps, config.clusters
    band = config.map_radio.bandwidth_hz
    f = {
        "sum_rate_bps": np.zeros(steps),
        "demand_bps": np.zeros(steps),
        "n_active": np.zeros(steps, np.int16),
        "n_served": np.zeros((steps, m + 1), np.int16),
        "in_aperture_frac": np.zeros(steps),
        "loss_coverage_bps": np.zeros(steps),
        "loss_capacity_bps": np.zeros(steps),
        "loss_link_bps": np.zeros(steps),
        "loss_interference_bps": np.zeros(steps),
        "mbs_served_bps": np.zeros(steps),
        "n_outside": np.zeros(steps, np.int16),
        "n_refused": np.zeros(steps, np.int16),
        "n_short": np.zeros(steps, np.int16),
        "n_short_range": np.zeros(steps, np.int16),
        "n_short_interference": np.zeros(steps, np.int16),
        "targets_m": np.zeros((steps, c, 3), np.float32),
        "centres_m": np.zeros((steps, c, 2), np.float32),
        "target_distance_m": np.zeros((steps, m)),
        "moves": moves.astype(np.int8),
    }

    def record(t: int, env: VectorEnv, info: dict[str, Any]) -> None:
        net = info["network"]
        serving, active = net.serving[0], info["state"]["ue_mask"][0]
        demand, served = info["demand_bps"][0], net.served_bps[0]
        inside = net.in_aperture[0] & active[:, None]
        by_mbs = serving == MBS
        outside = by_mbs & ~inside.any(axis=1)
        refused = by_mbs & inside.any(axis=1)
        by_map = serving >= 0
        short = by_map & (served < demand)
        # mean channel (no fading) of each MAP-served UE: its SNR, and the SINR with the
        # other MAPs that transmit (serve someone) as interferers
        snr = net.snr[0, :, :m]
        own = np.take_along_axis(snr, np.maximum(serving, 0)[:, None], axis=1)[:, 0]
        on = net.n_served[0, :m] > 0
        inr = np.maximum((snr * on[None]).sum(axis=1) - own, 0.0)
        range_ok = band * np.log2(1.0 + own) >= demand
        sinr_ok = band * np.log2(1.0 + own / (1.0 + inr)) >= demand
        f["sum_rate_bps"][t] = info["sum_rate_bps"][0]
        f["demand_bps"][t] = info["total_demand_bps"][0]
        f["n_active"][t] = active.sum()
        f["n_served"][t] = net.n_served[0]
        f["in_aperture_frac"][t] = inside.any(axis=1).sum() / max(1, active.sum())
        gap = demand - served
        f["loss_coverage_bps"][t] = gap[outside].sum()
        f["loss_capacity_bps"][t] = gap[refused].sum()
        f["loss_link_bps"][t] = gap[short].sum()
        f["loss_interference_bps"][t] = gap[short & range_ok & ~sinr_ok].sum()
        f["mbs_served_bps"][t] = served[by_mbs].sum()
        f["n_outside"][t], f["n_refused"][t], f["n_short"][t] = (
            outside.sum(),
            refused.sum(),
            short.sum(),
        )
        f["n_short_range"][t] = (short & ~range_ok).sum()
        f["n_short_interference"][t] = (short & range_ok & ~sinr_ok).sum()
        f["targets_m"][t] = env.targets_m[0]
        f["centres_m"][t] = env.ues.centres_m[0]
        f["target_distance_m"][t] = info["target_distance_m"][0]

    run = rollout(PathPlanner(positions_m, moves), config, int(seed), steps, on_step=record)
    if not np.allclose(run.map_positions_m[-1], positions_m[-1]):
        raise ValueError("the replay left the stored path")
    return f


def replayed_run(cache: Path, scenario: str, policy: str, run: int, seed: int) -> dict:
    """The stored run ``run`` of ``policy`` with its replay (cached beside the sweep)."""
    config = scenario_config(scenario)
    arrays = load_run(cache, policy, run, config=config)
    path = cache / "replay" / policy_slug(policy) / f"run_{run:05d}.npz"
    positions = arrays["map_positions_m"]
    if path.is_file():
        with np.load(path) as data:
            if int(data["version"]) == REPLAY_VERSION and np.array_equal(
                data["map_positions_m"], positions
            ):
                return {k: data[k] for k in data.files}
    out = replay(config, scenario_seed(seed, run), positions)
    if not np.allclose(out["sum_rate_bps"], arrays["sum_rate_bps"], rtol=1e-9, atol=1.0):
        raise ValueError(f"the replay of {policy} run {run} does not reproduce its sum-rate")
    out.update(map_positions_m=positions, ue_xy_m=arrays["ue_xy_m"], ue_mask=arrays["ue_mask"])
    out["version"] = np.array(REPLAY_VERSION)
    atomic_write(path, lambda fh: np.savez_compressed(fh, **out), root=cache)  # no link below
    return out


# -- per-deployment measures ------------------------------------------------------------------


def pair_distances(positions_m: np.ndarray) -> np.ndarray:
    """(T, P) 3D distance of every MAP pair (P = M (M - 1) / 2), pairs in combinations order."""
    pairs = list(itertools.combinations(range(positions_m.shape[1]), 2))
    return np.stack(
        [np.linalg.norm(positions_m[:, i] - positions_m[:, j], axis=-1) for i, j in pairs],
        axis=1,
    )


def nearest_centroid_m(positions_m: np.ndarray, targets_m: np.ndarray) -> np.ndarray:
    """(T, M) horizontal distance of each MAP to its nearest cluster centroid."""
    d = positions_m[:, :, None, :2] - targets_m[:, None, :, :2].astype(float)
    return np.sqrt((d**2).sum(-1)).min(axis=2)


def offset_toward_others_m(positions_m: np.ndarray, targets_m: np.ndarray) -> np.ndarray:
    """(T, M) signed horizontal offset of each MAP from its nearest centroid along the
    direction from that centroid to the mean of the other centroids (> 0: pulled towards
    the other clusters); 0 with a single cluster."""
    tg = targets_m[..., :2].astype(float)
    c = tg.shape[1]
    if c < 2:
        return np.zeros(positions_m.shape[:2])
    xy = positions_m[..., :2]
    near = np.sqrt(((xy[:, :, None] - tg[:, None]) ** 2).sum(-1)).argmin(axis=2)
    own = np.take_along_axis(tg, near[..., None], axis=1)  # (T, M, 2)
    others = (tg.sum(axis=1, keepdims=True) - own) / (c - 1)
    axis = others - own
    norm = np.maximum(np.sqrt((axis**2).sum(-1)), 1e-9)
    return ((xy - own) * axis).sum(-1) / norm


def unattended_clusters(positions_m: np.ndarray, targets_m: np.ndarray) -> np.ndarray:
    """(T,) centroids with no MAP within :data:`ATTEND_M` horizontally."""
    d = positions_m[:, :, None, :2] - targets_m[:, None, :, :2].astype(float)
    near = np.sqrt((d**2).sum(-1)) <= ATTEND_M  # (T, M, C)
    return (~near.any(axis=1)).sum(axis=1)


def edge_distance_m(positions_m: np.ndarray, area_m: float) -> np.ndarray:
    """(T, M) horizontal distance of each MAP to the nearest wall of the zone."""
    xy = positions_m[..., :2]
    return np.minimum(xy, area_m - xy).min(axis=-1)


def deployment_measures(d: dict, config: ScenarioConfig, settle: int) -> dict[str, float]:
    """Scalar measures of one replayed run; the geometry from slot ``settle`` on."""
    pos = d["map_positions_m"][1:]  # the positions each slot's network was evaluated at
    s = slice(settle, None)
    pairs = pair_distances(pos)
    stacked = (pairs < STACK_M).any(axis=1)
    onset = np.flatnonzero(stacked)
    moves = d["moves"].astype(int)
    reverse = reversals(moves)
    m = config.n_maps
    n_active = np.maximum(d["n_active"].astype(float), 1)
    mean = float(d["sum_rate_bps"].mean())
    gap = _centre_gaps(d["centres_m"])
    return {
        "sum_rate_gbps": mean / BPS_PER_GBPS,
        "sum_rate_settled_gbps": float(d["sum_rate_bps"][s].mean()) / BPS_PER_GBPS,
        "served_fraction": float(d["sum_rate_bps"].sum() / d["demand_bps"].sum()),
        "stacked_frac": float(stacked[s].mean()),
        "stacked_any": float(onset.size > 0),
        "stacked_first_slot": int(onset[0]) if onset.size else -1,
        "min_pair_distance_m": float(np.median(pairs[s].min(axis=1))),
        "centre_gap_at_stacking_m": float(gap[onset[0]]) if onset.size else float("nan"),
        "centre_gap_median_m": float(np.median(gap)),
        "altitude_m": float(pos[s, :, 2].mean()),
        "target_altitude_m": float(d["targets_m"][s, :, 2].mean()),
        "nearest_centroid_m": float(nearest_centroid_m(pos, d["targets_m"])[s].mean()),
        "assigned_target_m": float(d["target_distance_m"][s].mean()),
        "offset_toward_others_m": float(offset_toward_others_m(pos, d["targets_m"])[s].mean()),
        "unattended_clusters": float(unattended_clusters(pos, d["targets_m"])[s].mean()),
        "edge_distance_m": float(edge_distance_m(pos, config.area_size_m)[s].mean()),
        "in_aperture_frac": float(d["in_aperture_frac"][s].mean()),
        "map_served_frac": float((d["n_served"][s, :m].sum(axis=1) / n_active[s]).mean()),
        "mbs_ues": float(d["n_served"][s, m].mean()),
        "mbs_rate_per_ue_mbps": float(
            d["mbs_served_bps"][s].sum() / max(1, d["n_served"][s, m].sum()) / BPS_PER_MBPS
        ),
        "full_map_frac": float((d["n_served"][s, :m] >= config.map_radio.capacity_ues).mean()),
        "idle_map_frac": float((d["n_served"][s, :m] == 0).mean()),
        "loss_coverage_gbps": float(d["loss_coverage_bps"][s].mean()) / BPS_PER_GBPS,
        "loss_capacity_gbps": float(d["loss_capacity_bps"][s].mean()) / BPS_PER_GBPS,
        "loss_link_gbps": float(d["loss_link_bps"][s].mean()) / BPS_PER_GBPS,
        "loss_interference_gbps": float(d["loss_interference_bps"][s].mean()) / BPS_PER_GBPS,
        "short_ues": float(d["n_short"][s].mean()),
        "short_range_ues": float(d["n_short_range"][s].mean()),
        "short_interference_ues": float(d["n_short_interference"][s].mean()),
        "hover_frac": float((moves[s] == HOVER).mean()),
        "reversal_frac": float(reverse[s].mean()),
    }


def _centre_gaps(centres_m: np.ndarray) -> np.ndarray:
    """(T,) distance of the two closest UE group centres in each slot."""
    c = centres_m.astype(float)
    d = np.sqrt(((c[:, :, None] - c[:, None]) ** 2).sum(-1))
    d[:, np.arange(c.shape[1]), np.arange(c.shape[1])] = np.inf
    return d.min(axis=(1, 2))


def stack_spells(positions_m: np.ndarray) -> np.ndarray:
    """(S, 2) [first slot, end slot) of every spell of consecutive slots with two MAPs
    stacked, in a path (T + 1, M, 3) (slot t: the positions after its move)."""
    st = (pair_distances(positions_m[1:]) < STACK_M).any(axis=1).astype(int)
    edges = np.diff(np.r_[0, st, 0])
    return np.stack([np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)], axis=1)


def reversals(moves: np.ndarray) -> np.ndarray:
    """(T, M) bool: the move undoes the MAP's previous one (forward after backward, ...)."""
    opposite = np.array([1, 0, 3, 2, 5, 4, -2])  # hover has no opposite
    out = np.zeros(moves.shape, bool)
    prev = moves[:-1]
    out[1:] = (prev >= 0) & (moves[1:] == opposite[np.maximum(prev, 0)])
    return out


def windowed(x: np.ndarray, window: int) -> np.ndarray:
    """(..., T) -> (..., T // window) means over consecutive windows (the tail dropped)."""
    n = x.shape[-1] // window
    return x[..., : n * window].reshape(*x.shape[:-1], n, window).mean(axis=-1)


# -- the measurements -------------------------------------------------------------------------


def measure(
    cache: Path, runs: int, steps: int, static_steps: int, seed: int, jobs: int, progress: bool
) -> dict[str, Any]:
    """Run (or reuse) both sweeps and replay every run; the data of the figures and summary."""
    data: dict[str, Any] = {}
    for scenario, n_steps in (("moving", steps), ("static", static_steps)):
        config = scenario_config(scenario)
        where = cache / f"{scenario}-seed{seed}-{n_steps}"
        pols = policies_of(scenario)
        run_sweep(
            config, pols, runs, n_steps, seed, where, jobs=jobs, progress=progress, plots=False
        )
        settle = min(100, n_steps // 3)
        runs_of = {
            p: [replayed_run(where, scenario, p, r, seed) for r in range(runs)] for p in pols
        }
        table = {p: [deployment_measures(d, config, settle) for d in runs_of[p]] for p in pols}
        data[scenario] = {
            "config": config,
            "steps": n_steps,
            "settle": settle,
            "runs": runs_of,
            "table": table,
        }
    return data


def _ratio(data: dict, scenario: str, policy: str, key: str = "sum_rate_gbps") -> np.ndarray:
    table = data[scenario]["table"]
    ref = np.array([row[key] for row in table[REFERENCE[scenario]]])
    return np.array([row[key] for row in table[policy]]) / ref


def _mean_ci(x: Sequence[float]) -> list[float | None]:
    """[mean, 95 % half-width] over the finite values; None where there are too few."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return [None, None]
    return [float(x.mean()), float(ci95_halfwidth(x)) if x.size > 1 else None]


def worst_and_typical(data: dict, count: int = 3) -> tuple[list[int], int]:
    """The ``count`` deployments of the lowest greedy / centralized ratio (moving), and the
    deployment whose ratio is the median."""
    ratio = _ratio(data, "moving", GREEDY)
    order = np.argsort(ratio, kind="stable")
    worst = [int(i) for i in order[: min(count, max(1, ratio.size - 1))]]
    typical = int(order[ratio.size // 2])
    return worst, typical


def summary(data: dict, window: int) -> dict[str, Any]:
    """The numbers the README quotes (JSON-ready)."""
    out: dict[str, Any] = {"stack_m": STACK_M, "attend_m": ATTEND_M, "window_slots": window}
    for scenario in ("moving", "static"):
        block = data[scenario]
        ref = REFERENCE[scenario]
        s: dict[str, Any] = {
            "steps": block["steps"],
            "settle_slot": block["settle"],
            "runs": len(block["table"][ref]),
            "reference": ref,
            "policies": {},
        }
        for p in policies_of(scenario):
            rows = block["table"][p]
            keys = rows[0].keys()
            entry = {k: _mean_ci([r[k] for r in rows]) for k in keys if k != "stacked_first_slot"}
            entry["stacked_runs"] = int(sum(r["stacked_any"] > 0 for r in rows))
            spells = [stack_spells(d["map_positions_m"]) for d in block["runs"][p]]
            lengths = np.concatenate([sp[:, 1] - sp[:, 0] for sp in spells])
            entry["stack_spells"] = {
                "count": int(lengths.size),
                "lasting_to_the_end": int(
                    sum(int((sp[:, 1] == block["steps"]).sum()) for sp in spells)
                ),
                "median_slots": float(np.median(lengths)) if lengths.size else None,
                "max_slots": int(lengths.max()) if lengths.size else None,
            }
            modes = [failure_mode(r) for r in rows]
            entry["failure_modes"] = {m: modes.count(m) for m in ("stacked", "unattended", "none")}
            entry["worst_gbps"] = float(min(r["sum_rate_gbps"] for r in rows))
            if p != ref:
                ratio = _ratio(data, scenario, p)
                entry["ratio"] = _mean_ci(ratio)
                entry["ratio_min"] = float(ratio.min())
                entry["ratio_below_0.9"] = int((ratio < 0.9).sum())
                entry["ratio_of_means"] = float(
                    np.mean([r["sum_rate_gbps"] for r in rows])
                    / np.mean([r["sum_rate_gbps"] for r in block["table"][ref]])
                )
                settled = _ratio(data, scenario, p, "sum_rate_settled_gbps")
                entry["ratio_settled"] = _mean_ci(settled)
            s["policies"][p] = entry
        out[scenario] = s
    worst, typical = worst_and_typical(data)
    tab = data["moving"]["table"]
    out["moving"]["worst"] = [
        {
            "run": r,
            "ratio": float(_ratio(data, "moving", GREEDY)[r]),
            **{p: tab[p][r] for p in policies_of("moving")},
        }
        for r in worst
    ]
    out["moving"]["typical"] = {
        "run": typical,
        "ratio": float(_ratio(data, "moving", GREEDY)[typical]),
        **{p: tab[p][typical] for p in policies_of("moving")},
    }
    out["moving"]["drift"] = _drift_numbers(data, window)
    # stacked at any slot of the episode (stacked_frac counts the settled slots only)
    healthy = np.array(
        [stack_spells(d["map_positions_m"]).size == 0 for d in data["moving"]["runs"][GREEDY]]
    )
    out["moving"]["greedy_never_stacked"] = {
        "runs": int(healthy.sum()),
        **{
            p: {
                "ratio": _mean_ci(_ratio(data, "moving", p)[healthy]),
                "sum_rate_gbps": _mean_ci(
                    [r["sum_rate_gbps"] for r, h in zip(tab[p], healthy, strict=True) if h]
                ),
            }
            for p in (GREEDY, SAMPLED)
        },
        "greedy_stacked_ratio": _mean_ci(_ratio(data, "moving", GREEDY)[~healthy]),
        "sampled_on_those_ratio": _mean_ci(_ratio(data, "moving", SAMPLED)[~healthy]),
    }
    last = min(50, data["static"]["steps"] // 3)
    for p in policies_of("static"):  # per MAP, the mean of the last slots (as the figure)
        runs = data["static"]["runs"][p]
        xy = np.concatenate([_assigned_xy(d)[-last:].mean(0) for d in runs])
        dz = np.concatenate([_altitude_gap(d)[-last:].mean(0) for d in runs])
        out["static"]["policies"][p]["final"] = {
            "slots": last,
            "xy_to_target_median_m": float(np.median(xy)),
            "xy_to_target_over_20m_maps": int((xy > 20).sum()),
            "altitude_gap_median_m": float(np.median(dz)),
            "maps": int(xy.size),
        }
    stab = data["static"]["table"]
    settled = _ratio(data, "static", GREEDY, "sum_rate_settled_gbps")
    out["static"]["worst"] = [
        {
            "run": r,
            "ratio_settled": float(settled[r]),
            **{p: stab[p][r] for p in policies_of("static")},
        }
        for r in worst_static_runs(data)
    ]
    return out


def _drift_numbers(data: dict, window: int) -> dict[str, Any]:
    block = data["moving"]
    out: dict[str, Any] = {}
    for p in policies_of("moving"):
        rate = np.stack([d["sum_rate_bps"] for d in block["runs"][p]]) / BPS_PER_GBPS
        w = windowed(rate, window)
        stacked = np.stack(
            [
                (pair_distances(d["map_positions_m"][1:]) < STACK_M).any(axis=1)
                for d in block["runs"][p]
            ]
        )
        sw = windowed(stacked.astype(float), window) > 0
        clean = ~stacked.any(axis=1)
        mix = move_mix(block, p, window)
        out[p] = {
            "window_gbps": [float(v) for v in w.mean(axis=0)],
            "first_window_gbps": float(w[:, 0].mean()) if w.shape[1] else float("nan"),
            "second_window_gbps": float(w[:, 1].mean()) if w.shape[1] > 1 else float("nan"),
            "last_window_gbps": float(w[:, -1].mean()) if w.shape[1] else float("nan"),
            "stacked_runs_per_window": [int(v) for v in sw.sum(axis=0)],
            "never_stacked_runs": int(clean.sum()),
            "moves_first_window": dict(zip(ACTION_NAMES, mix[:, 0].round(4).tolist(), strict=True)),
            "moves_last_window": dict(zip(ACTION_NAMES, mix[:, -1].round(4).tolist(), strict=True)),
            "never_stacked_window_gbps": [float(v) for v in w[clean].mean(axis=0)]
            if clean.any()
            else [],
        }
    return out


# -- figures ------------------------------------------------------------------------------------


RATIO_KEY = {"moving": "sum_rate_gbps", "static": "sum_rate_settled_gbps"}
"""The ratio of each scenario: over the whole episode (the P1 objective of the moving runs)
and, static, over the slots after ``settle`` (as ``docs/results.md`` compares them)."""


def failure_mode(row: dict[str, float]) -> str:
    """How a run fails: ``stacked`` (two MAPs share a point at any slot), ``unattended`` (a
    cluster without a MAP for half the settled slots or more), else ``none``."""
    if row["stacked_any"] > 0:
        return "stacked"
    if row["unattended_clusters"] >= 0.5:
        return "unattended"
    return "none"


def ratio_figure(data: dict, path: Path, root: Path) -> Path:
    """Per-deployment ratio DA-PPO / centralized, moving and static, sorted by greedy."""
    marks = {"stacked": ("o", "two MAPs stacked"), "unattended": ("D", "a cluster unattended")}
    panels = []
    for scenario in ("moving", "static"):
        key, block = RATIO_KEY[scenario], data[scenario]
        greedy = _ratio(data, scenario, GREEDY, key)
        order = np.argsort(greedy, kind="stable")
        modes = np.array([failure_mode(block["table"][GREEDY][r]) for r in order])
        items = [
            Line("= centralized", 1.0, colour="0.3", style="--"),
            Line(LABELS[SAMPLED], _ratio(data, scenario, SAMPLED, key)[order], None,
                 COLOURS[SAMPLED], "s"),
        ]  # fmt: skip
        for mode, (marker, text) in {**marks, "none": ("x", "neither")}.items():
            ratio = np.where(modes == mode, greedy[order], np.nan)  # NaN: another mode
            items.append(Line(f"{LABELS[GREEDY]}: {text}", ratio, None, COLOURS[GREEDY], marker))
        span = "whole episode" if key == "sum_rate_gbps" else f"slots {block['settle']}+"
        title = (
            f"{scenario} UEs, {block['steps']} slots, R over the {span};\nreference "
            f"{LABELS[REFERENCE[scenario]]}"
        )
        xlabel = "deployment rank [sorted by the greedy ratio]"
        panels.append(
            Panel(title, xlabel, "time-averaged R,\nDA-PPO / centralized [-]", items=items)
        )
    return panels_figure(
        panels, path, root=root, columns=2, size_in=(11.5, 4.6), sharey=True,
        suptitle="Per-deployment sum-rate of DA-PPO relative to the centralized benchmark "
        f"({len(data['moving']['table'][GREEDY])} deployments)",
    )  # fmt: skip


def _series(block: dict, p: str, key: str) -> np.ndarray:
    """(R, T) per-slot quantity ``key`` of every deployment of ``p``."""
    cfg: ScenarioConfig = block["config"]
    runs = block["runs"][p]
    pos = [d["map_positions_m"][1:] for d in runs]
    if key == "rate":
        return np.stack([d["sum_rate_bps"] for d in runs]) / BPS_PER_GBPS
    if key == "stacked":
        return np.stack([(pair_distances(x) < STACK_M).any(axis=1) for x in pos]).astype(float)
    if key == "unattended":
        return np.stack(
            [unattended_clusters(x, d["targets_m"]) > 0 for x, d in zip(pos, runs, strict=True)]
        ).astype(float)
    if key == "altitude":
        return np.stack([x[..., 2].mean(axis=1) for x in pos])
    if key == "centroid":
        return np.stack(
            [
                nearest_centroid_m(x, d["targets_m"]).mean(axis=1)
                for x, d in zip(pos, runs, strict=True)
            ]
        )
    if key == "edge":
        return np.stack([edge_distance_m(x, cfg.area_size_m).mean(axis=1) for x in pos])
    if key == "coverage_loss":
        return np.stack([d["loss_coverage_bps"] for d in runs]) / BPS_PER_GBPS
    if key == "hover":
        return np.stack([(d["moves"] == HOVER).mean(axis=1) for d in runs]).astype(float)
    if key == "reversal":
        return np.stack([reversals(d["moves"].astype(int)).mean(axis=1) for d in runs])
    raise KeyError(key)


DRIFT_PANELS = (
    ("rate", "sum-rate R [Gbps]"),
    ("coverage_loss", "demand lost to UEs outside\nevery aperture [Gbps]"),
    ("unattended", "share of deployments with a\ncluster no MAP attends [-]"),
    ("stacked", "share of deployments with\ntwo MAPs stacked [-]"),
    ("centroid", "MAP to its nearest centroid,\nhorizontal [m]"),
    ("altitude", "mean MAP altitude [m]"),
    ("edge", "MAP to the nearest zone wall [m]"),
    ("hover", "share of hover moves [-]"),
    ("reversal", "share of moves that undo\nthe previous one [-]"),
)


def drift_figure(data: dict, window: int, path: Path, root: Path) -> Path:
    """Moving UEs over the episode, windowed means over deployments with 95 % bands."""
    block = data["moving"]
    ref = REFERENCE["moving"]
    colour = {GREEDY: COLOURS[GREEDY], SAMPLED: COLOURS[SAMPLED], ref: COLOURS["reference"]}
    panels = []
    for key, label in DRIFT_PANELS:
        items = []
        for p in policies_of("moving"):
            w = windowed(_series(block, p, key), window)
            t_mid = (np.arange(w.shape[1]) + 0.5) * window
            ci = ci95_halfwidth(w) if w.shape[0] > 1 else None
            items.append(Line(LABELS[p], w.mean(axis=0), ci, colour[p], xs=t_mid))
        if key == "rate":  # greedy on the deployments where no two MAPs ever stack
            clean = [stack_spells(d["map_positions_m"]).size == 0 for d in block["runs"][GREEDY]]
            if any(clean):
                w = windowed(_series(block, GREEDY, key)[np.array(clean)], window)
                text = f"{LABELS[GREEDY]}, the {sum(clean)} never-stacked deployments"
                items.append(Line(text, w.mean(axis=0), None, COLOURS[GREEDY], "--", t_mid))
        panels.append(Panel("", "time slot t [slots of 1 s]", label, items=items))
    return panels_figure(
        panels, path, root=root, columns=3, size_in=(13.0, 9.6), sharex=True,
        suptitle=f"Moving UEs over {block['steps']} slots: means over "
        f"{len(block['runs'][GREEDY])} deployments in windows of {window} slots, 95 % bands",
    )  # fmt: skip


def move_mix(block: dict, p: str, window: int) -> np.ndarray:
    """(7, W) share of each move in each window of ``window`` slots, over runs and MAPs."""
    mv = np.stack([d["moves"] for d in block["runs"][p]]).astype(int)  # (R, T, M)
    return np.stack(
        [windowed((mv == a).mean(axis=(0, 2)), window) for a in range(len(ACTION_NAMES))]
    )


def _top_view(ax: Any, cfg: ScenarioConfig, maps_m: np.ndarray, title: str) -> None:
    """The kit's top view (MAP ``i`` in colour ``C<i>``, start o, end ^, the MBS), titled."""
    top_view(ax, cfg, maps_m)
    ax.set_title(title, fontsize="small")


def view_window(d: dict, steps: int) -> tuple[int, int]:
    """Slots [a, b) of a top view: 200 slots (at most the episode) from 50 slots before two
    MAPs first stack, or centred on the episode when they never do."""
    span = min(200, steps)
    stacked = np.flatnonzero((pair_distances(d["map_positions_m"][1:]) < STACK_M).any(axis=1))
    start = stacked[0] - span // 4 if stacked.size else (steps - span) // 2
    start = int(np.clip(start, 0, steps - span))
    return start, start + span


def deployments_figure(data: dict, deployments: Sequence[tuple[int, str]], window: int) -> Any:
    """Rows: deployments; columns: DA-PPO greedy and centralized top views over a window of
    the episode, the MAP pair distances of greedy over time, R(t) of the three planners."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D

    block = data["moving"]
    cfg: ScenarioConfig = block["config"]
    ref = REFERENCE["moving"]
    steps = block["steps"]
    rows = len(deployments)
    fig = new_figure(17.0, 3.9 * rows + 1.6)
    grid = fig.subplots(rows, 4, squeeze=False, width_ratios=(1.0, 1.0, 1.15, 1.15))
    tmap = colormaps["viridis"]
    span = min(200, steps)
    norm = Normalize(0, span)
    every = max(1, span // 10)
    smooth = max(1, window // 5)
    for row, (run, tag) in enumerate(deployments):
        ratio = _ratio(data, "moving", GREEDY)[run]
        a, b = view_window(block["runs"][GREEDY][run], steps)
        for col, p in enumerate((GREEDY, ref)):
            ax = grid[row, col]
            d = block["runs"][p][run]
            cen = d["centres_m"][a:b].astype(float)  # centres after slot t's UE move
            ticks = np.arange(0, cen.shape[0], every)
            for c in range(cen.shape[1]):
                ax.plot(cen[:, c, 0], cen[:, c, 1], color="0.6", lw=0.9, ls="--", zorder=1)
                ax.scatter(
                    cen[ticks, c, 0],
                    cen[ticks, c, 1],
                    c=ticks,
                    cmap=tmap,
                    norm=norm,
                    s=16,
                    marker="x",
                    zorder=2,
                )
            pos = d["map_positions_m"][a + 1 : b + 1]  # where slot t's network was evaluated
            for i in range(pos.shape[1]):
                colour = f"C{i}"
                ax.scatter(
                    pos[ticks, i, 0],
                    pos[ticks, i, 1],
                    c=ticks,
                    cmap=tmap,
                    norm=norm,
                    s=26,
                    edgecolors=colour,
                    linewidths=1.0,
                    zorder=4,
                )
            r = float(d["sum_rate_bps"][a:b].mean()) / BPS_PER_GBPS
            title = f"run {run} ({tag}), {LABELS[p]}\nslots {a}-{b - 1}: R = {r:.1f} Gbps"
            _top_view(ax, cfg, pos, title)
        ax = grid[row, 2]
        pos = block["runs"][GREEDY][run]["map_positions_m"][1:]
        pairs = list(itertools.combinations(range(pos.shape[1]), 2))
        dist = pair_distances(pos)
        for k, (i, j) in enumerate(pairs):
            ax.plot(np.arange(steps), dist[:, k], lw=1.0, label=f"MAPs {i}-{j}")
        stacked = (dist < STACK_M).any(axis=1)
        ax.fill_between(
            np.arange(steps),
            0,
            1,
            where=stacked,
            color="tab:red",
            alpha=0.12,
            transform=ax.get_xaxis_transform(),
            lw=0,
            label="two MAPs stacked",
        )
        ax.axvspan(a, b, color="0.5", alpha=0.12, lw=0, label="top-view window")
        ax.set_ylabel("DA-PPO greedy:\nMAP-MAP distance (3D) [m]", fontsize="small")
        ax.set_xlabel("time slot t [slots of 1 s]", fontsize="small")
        ax.set_ylim(-4, None)
        ax.grid(alpha=0.25)
        legend_right(ax, fontsize="x-small")
        ax = grid[row, 3]
        for p, colour in (
            (GREEDY, COLOURS[GREEDY]),
            (SAMPLED, COLOURS[SAMPLED]),
            (ref, COLOURS["reference"]),
        ):
            rate = windowed(block["runs"][p][run]["sum_rate_bps"] / BPS_PER_GBPS, smooth)
            ax.plot(
                (np.arange(rate.size) + 0.5) * smooth, rate, color=colour, lw=1.1, label=LABELS[p]
            )
        ax.set_ylabel(f"R [Gbps], {smooth}-slot means", fontsize="small")
        ax.set_xlabel("time slot t [slots of 1 s]", fontsize="small")
        ax.set_title(
            f"run {run}: greedy / centralized = {ratio:.2f} (whole episode)", fontsize="small"
        )
        ax.grid(alpha=0.25)
        legend_right(ax, fontsize="x-small")
    handles = [
        Line2D([], [], color=f"C{i}", lw=1.2, marker="o", mfc="w") for i in range(cfg.n_maps)
    ]
    labels = [f"MAP {i} path" for i in range(cfg.n_maps)]
    handles += [
        Line2D([], [], color="0.6", lw=0.9, ls="--", marker="x", mec="0.3"),
        Line2D([], [], color="0.5", marker="o", ls="", ms=5),
        Line2D([], [], color="0.5", marker="^", ls="", ms=7, mec="k"),
        Line2D([], [], color="k", marker="s", ls="", ms=6),
    ]
    labels += ["UE group centre track", "window's start", "window's end", "MBS"]
    legend_below(fig, handles, labels, ncol=len(labels))
    fig.colorbar(
        _scalar_mappable(tmap, norm),
        ax=grid[-1, :2].tolist(),
        location="bottom",
        fraction=0.05,
        aspect=40,
        label=f"slots since the window's start (markers every {every} slots)",
    )
    fig.suptitle(
        "Moving UEs: the worst deployments of DA-PPO greedy and a typical one "
        "(top views: 200 slots from shortly before two MAPs first stack)"
    )
    return fig


def _scalar_mappable(cmap: Any, norm: Any) -> Any:
    from matplotlib.cm import ScalarMappable

    sm = ScalarMappable(norm=norm, cmap=cmap)
    sm.set_array([])
    return sm


LOSS_PARTS = (
    ("loss_coverage_gbps", "outside every aperture (coverage)", "0.55"),
    ("loss_capacity_gbps", "refused by full MAPs (capacity)", "tab:olive"),
    ("loss_interference_gbps", "below demand: interference", "tab:cyan"),
    ("loss_fading_gbps", "below demand: fading", "lightblue"),
)


def limits_figure(data: dict, path: Path, root: Path) -> Path:
    """The unserved demand split by cause, per planner and group of deployments (the worst
    groups shaded), with each group's total."""
    worst, _ = worst_and_typical(data)
    worst_static = worst_static_runs(data)
    groups = [("moving", p, None) for p in policies_of("moving")]
    groups += [("moving", p, worst) for p in policies_of("moving")]
    groups += [("static", p, None) for p in policies_of("static")]
    groups += [("static", p, worst_static) for p in policies_of("static")]
    parts = np.zeros((len(LOSS_PARTS), len(groups)))
    names = []
    for x, (scenario, p, runs) in enumerate(groups):
        rows = data[scenario]["table"][p]
        rows = rows if runs is None else [rows[r] for r in runs]
        for k, (key, _, _) in enumerate(LOSS_PARTS):
            if key == "loss_fading_gbps":
                parts[k, x] = np.mean(
                    [r["loss_link_gbps"] - r["loss_interference_gbps"] for r in rows]
                )
            else:
                parts[k, x] = np.mean([r[key] for r in rows])
        what = f"worst {len(runs)}" if runs is not None else f"all {len(rows)}"
        names.append(f"{LABELS[p]}, {scenario}, {what}")
    items = [Bars(label, parts[k], None, colour) for k, (_, label, colour) in enumerate(LOSS_PARTS)]
    items.append(Marks("total of the causes", parts.sum(axis=0), colour="k", style="-"))
    shaded = [x for x, (_, _, runs) in enumerate(groups) if runs is not None]
    xlabel = "unserved demand [Gbps], mean over the settled slots"
    panel = Panel("", xlabel, "", names, items, horizontal=True, shade=shaded)
    return panels_figure(
        [panel], path, root=root, size_in=(12.0, 0.55 * len(groups) + 2.0), legend="right",
        suptitle="What limits the sum-rate: the demand left unserved, by cause "
        "(shaded, worst: the deployments of lowest greedy / centralized ratio)",
    )  # fmt: skip


def worst_static_runs(data: dict, count: int = 3) -> list[int]:
    ratio = _ratio(data, "static", GREEDY, RATIO_KEY["static"])
    order = np.argsort(ratio, kind="stable")
    return [int(i) for i in order[: min(count, max(1, ratio.size - 1))]]


def static_figure(data: dict) -> Any:
    """Static UEs: where the MAPs end against their KMeans targets, and the worst runs."""
    from matplotlib.lines import Line2D

    block = data["static"]
    cfg: ScenarioConfig = block["config"]
    ref = REFERENCE["static"]
    pols = policies_of("static")
    fig = new_figure(13.0, 8.6)
    top, bottom = fig.subfigures(2, 1, height_ratios=(1.0, 1.15))
    axes = top.subplots(1, 3)
    last = min(50, block["steps"] // 3)
    measures = {
        "horizontal distance to\nassigned target [m]": lambda d: _assigned_xy(d)[-last:].mean(0),
        "altitude minus the target's\ncovering altitude [m]": lambda d: _altitude_gap(d)[
            -last:
        ].mean(0),
    }
    for ax, (label, fn) in zip(axes[:2], measures.items(), strict=True):
        vals = [np.concatenate([fn(d) for d in block["runs"][p]]) for p in pols]
        ax.boxplot(vals, showfliers=True, flierprops={"ms": 3})
        ax.set_xticks(
            range(1, len(pols) + 1),
            [LABELS[p].replace(", ", ",\n") for p in pols],
            fontsize="x-small",
        )
        ax.set_ylabel(label, fontsize="small")
        ax.grid(alpha=0.25, axis="y")
    ax = axes[2]
    colour = {GREEDY: COLOURS[GREEDY], SAMPLED: COLOURS[SAMPLED], ref: COLOURS["reference"]}
    for p in pols:
        cov = np.stack([d["in_aperture_frac"] for d in block["runs"][p]])
        mean = cov.mean(axis=0)
        ax.plot(np.arange(mean.size), mean, color=colour[p], lw=1.3, label=LABELS[p])
        if cov.shape[0] > 1:
            ci = ci95_halfwidth(cov)
            ax.fill_between(
                np.arange(mean.size), mean - ci, mean + ci, color=colour[p], alpha=0.2, lw=0
            )
    ax.set_ylabel("share of UEs inside some aperture", fontsize="small")
    ax.set_xlabel("time slot t [slots of 1 s]", fontsize="small")
    ax.grid(alpha=0.25)
    legend_right(ax, fontsize="x-small")
    top.suptitle(
        f"{len(block['runs'][ref])} deployments, {block['steps']} slots: final MAP "
        f"positions (mean of the last {last} slots, one value per MAP)",
        fontsize="medium",
    )
    worst = worst_static_runs(data)
    views = bottom.subplots(1, len(worst), squeeze=False)[0]
    ratio = _ratio(data, "static", GREEDY, "sum_rate_settled_gbps")
    for ax, run in zip(views, worst, strict=True):
        d = block["runs"][GREEDY][run]
        ue, mask = d["ue_xy_m"][-1], d["ue_mask"][-1]
        ax.scatter(ue[mask, 0], ue[mask, 1], s=9, color="0.45", zorder=1)
        tg = d["targets_m"][-1]
        ax.scatter(tg[:, 0], tg[:, 1], s=90, marker="X", color="k", zorder=2)
        for p, marker in ((SAMPLED, "D"), (ref, "*")):
            end = block["runs"][p][run]["map_positions_m"][-1]
            ax.scatter(
                end[:, 0],
                end[:, 1],
                s=60 if marker == "*" else 30,
                marker=marker,
                facecolors="none",
                edgecolors=colour[p],
                linewidths=1.3,
                zorder=6,
            )
        _top_view(
            ax, cfg, d["map_positions_m"], f"run {run}: greedy / centralized = {ratio[run]:.2f}"
        )
    handles = [Line2D([], [], color=f"C{i}", lw=1.2) for i in range(cfg.n_maps)]
    labels = [f"MAP {i}, DA-PPO greedy" for i in range(cfg.n_maps)]
    handles += [
        Line2D([], [], color="0.5", marker="o", ls="", ms=5),
        Line2D([], [], color="0.5", marker="^", ls="", ms=9, mec="k"),
        Line2D([], [], color=colour[SAMPLED], marker="D", ls="", mfc="none", ms=6),
        Line2D([], [], color=colour[ref], marker="*", ls="", mfc="none", ms=10),
        Line2D([], [], color="k", marker="X", ls="", ms=9),
        Line2D([], [], color="0.45", marker=".", ls="", ms=6),
        Line2D([], [], color="k", marker="s", ls="", ms=6),
    ]
    labels += [
        "start",
        "greedy end",
        f"{LABELS[SAMPLED]} end",
        f"{LABELS[ref]} end",
        "KMeans target",
        "UE",
        "MBS",
    ]
    legend_below(bottom, handles, labels, ncol=5)
    bottom.suptitle("The worst deployments of DA-PPO greedy (top view)", fontsize="medium")
    fig.suptitle("Static UEs: DA-PPO against the centralized benchmark with tau_c = 200")
    return fig


def _assigned_target(d: dict) -> np.ndarray:
    from mapopt.targets import assign_targets

    pos = d["map_positions_m"][1:]
    tg = d["targets_m"].astype(float)
    idx = assign_targets(pos, tg)
    return np.take_along_axis(tg, idx[..., None], axis=1)


def _assigned_xy(d: dict) -> np.ndarray:
    diff = d["map_positions_m"][1:, :, :2] - _assigned_target(d)[..., :2]
    return np.sqrt((diff**2).sum(-1))


def _altitude_gap(d: dict) -> np.ndarray:
    return d["map_positions_m"][1:, :, 2] - _assigned_target(d)[..., 2]


# -- outputs ---------------------------------------------------------------------------------


def deployments_csv(data: dict) -> str:
    """One row per (scenario, policy, deployment): the measures and the ratio."""
    buf = io.StringIO()
    writer = None
    for scenario in ("moving", "static"):
        for p in policies_of(scenario):
            ratio = _ratio(data, scenario, p)
            for r, row in enumerate(data[scenario]["table"][p]):
                rec = {
                    "scenario": scenario,
                    "policy": p,
                    "run": r,
                    "ratio_to_centralized": round(float(ratio[r]), 4),
                    "failure_mode": failure_mode(row),
                    **{k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()},
                }
                if writer is None:
                    writer = csv.DictWriter(buf, fieldnames=list(rec), lineterminator="\n")
                    writer.writeheader()
                writer.writerow(rec)
    return buf.getvalue()


def diagnose(
    out: str | os.PathLike,
    cache: str | os.PathLike = "results/diagnose",
    *,
    runs: int = FULL["runs"],
    steps: int = FULL["steps"],
    static_steps: int = FULL["static_steps"],
    seed: int = 0,
    jobs: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Measure, draw the figures and write the summary into ``out``; returns the summary."""
    runs = validate("runs", runs, Integer(2))
    steps = validate("steps", steps, Integer(20))
    static_steps = validate("static_steps", static_steps, Integer(20))
    seed = validate("seed", seed, Integer(0))
    out, cache = Path(out), Path(cache)
    out.mkdir(parents=True, exist_ok=True)  # the root: opened as given
    data = measure(cache, runs, steps, static_steps, seed, jobs, progress)
    window = max(1, steps // 20)
    result = summary(data, window)
    result["command"] = _command(runs, steps, static_steps, seed)
    worst, typical = worst_and_typical(data)
    chosen = [(r, f"worst {k + 1}") for k, r in enumerate(worst)] + [(typical, "typical")]
    ratio_figure(data, out / "diagnosis_ratio.png", out)
    drift_figure(data, window, out / "diagnosis_drift.png", out)
    limits_figure(data, out / "diagnosis_limits.png", out)
    figures = {
        "diagnosis_trajectories.png": deployments_figure(data, chosen, window),
        "diagnosis_static.png": static_figure(data),
    }
    for name, fig in figures.items():
        save_png(fig, out / name, root=out)
    text = deployments_csv(data)
    atomic_write(out / "diagnosis_deployments.csv", lambda f: f.write(text.encode()), root=out)
    result = _finite(result)
    blob = json.dumps(result, indent=1, allow_nan=False) + "\n"
    atomic_write(out / "diagnosis_summary.json", lambda f: f.write(blob.encode()), root=out)
    return result


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinite float (a measure that does not apply) as None."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _command(runs: int, steps: int, static_steps: int, seed: int) -> str:
    cmd = "python3 studies/diagnose.py --out OUT"
    if (runs, steps, static_steps) == tuple(QUICK.values()):
        return cmd + " --quick" + (f" --seed {seed}" if seed else "")
    extra = [
        f"--{k.replace('_', '-')} {v}"
        for k, v in (("runs", runs), ("steps", steps), ("static_steps", static_steps))
        if v != FULL[k]
    ]
    return " ".join([cmd, *extra] + ([f"--seed {seed}"] if seed else []))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python3 studies/diagnose.py", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", default="docs/figures", help="figures and summary go here")
    parser.add_argument(
        "--cache",
        default="results/diagnose",
        help="the sweeps and replays are kept here (reused when present)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"smoke size: {QUICK['runs']} deployments, {QUICK['steps']} and "
        f"{QUICK['static_steps']} slots (cache under CACHE/quick)",
    )
    parser.add_argument("--runs", type=int, default=None, help=f"deployments ({FULL['runs']})")
    parser.add_argument(
        "--steps", type=int, default=None, help=f"slots of the moving runs ({FULL['steps']})"
    )
    parser.add_argument(
        "--static-steps",
        type=int,
        default=None,
        help=f"slots of the static runs ({FULL['static_steps']})",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1, help="runs at once in the sweeps")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    size = dict(QUICK if args.quick else FULL)
    for key in size:
        if getattr(args, key) is not None:
            size[key] = getattr(args, key)
    cache = Path(args.cache) / "quick" if args.quick else Path(args.cache)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # the learned planners need it; run_sweep names what is missing
        pass
    result = diagnose(
        args.out, cache, seed=args.seed, jobs=args.jobs, progress=not args.no_progress, **size
    )
    _print_summary(result)
    return 0


def _print_summary(result: dict[str, Any]) -> None:
    for scenario in ("moving", "static"):
        s = result[scenario]
        print(
            f"{scenario}: {s['runs']} deployments x {s['steps']} slots, reference {s['reference']}"
        )
        for p, e in s["policies"].items():
            line = f"  {p:24s} R {e['sum_rate_gbps'][0]:6.2f} +/- {e['sum_rate_gbps'][1]:.2f}"
            if "ratio" in e:
                line += f"  ratio {e['ratio'][0]:.3f} (min {e['ratio_min']:.3f})"
            line += f"  stacked runs {e['stacked_runs']}"
            print(line)
    print(
        "worst (moving, greedy / centralized):",
        ", ".join(f"run {w['run']} {w['ratio']:.2f}" for w in result["moving"]["worst"]),
    )


if __name__ == "__main__":
    sys.exit(main())
