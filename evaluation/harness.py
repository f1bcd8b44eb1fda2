"""The comparison harness: every planner on the same seeded realisations, scored alike.

Run r uses :func:`scenario_seed` (seed, r) for every policy (common random numbers) and
:func:`planner_seed` (seed, r) for the planner. Each finished run is stored at once
(:mod:`evaluation.store`) and checked when read back: one that fails, or that a planner of
another ``identity`` played, is named on stderr and played again, so a restarted sweep computes
only what is missing. One sweep at a time writes to a directory (``DIR/.lock``), every write
through :mod:`mapopt.storage`. Runs go in this process, in loky workers or as Ray tasks, native
thread pools at one thread: the same numbers, only the decision times differ.
"""

from __future__ import annotations

import csv
import dataclasses
import inspect
import io
import math
import os
import select
import signal
import subprocess
import sys
import time
import tomllib
import uuid
from collections import namedtuple
from collections.abc import Callable, Iterable, Iterator
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from evaluation import store
from evaluation.policies import LEARNED, PolicyError, parse_policies, parse_policy
from evaluation.stats import (
    BOOTSTRAP,
    BOOTSTRAP_RESAMPLES,
    MIN_BOOTSTRAP_RUNS,
    bounded_interval,
    ci95_halfwidth,
    paired,
)
from mapopt import validation as v
from mapopt.config import MAX_SLOTS, ScenarioConfig
from mapopt.energy import RotaryWingConfig, slot_energy_j
from mapopt.env.core import env_bytes
from mapopt.planning import Planner, Rollout, episode_future_bytes, rollout
from mapopt.storage import as_path, make_directory
from mapopt.units import BITS_PER_MBIT, BPS_PER_GBPS, BPS_PER_MBPS, J_PER_KJ, MS_PER_S
from mapopt.validation import available_memory_bytes, validate

__all__ = ["BACKENDS", "COST_MODEL", "PER_SLOT_COLUMNS", "SUMMARY_KEYS", "CostModel", "Scores"]
__all__ += ["BOUND_COLUMNS", "BOUND_GAP_TARGET", "BOUND_MAX_PROGRAMMES", "DEFAULT_BOUND_SLOTS"]
__all__ += ["BoundSummary"]
__all__ += ["PlannerRunError", "Summary", "SweepEstimate", "check_fits", "cores", "fitting_jobs"]
__all__ += ["run_sweep"]
__all__ += ["energy_model_to_json", "estimate_sweep", "format_duration", "planner_identity"]
__all__ += ["planner_seed", "run_energy_j", "run_episode", "scenario_seed", "summarise"]
__all__ += ["write_outputs"]


def _data(name: str) -> dict[str, Any]:  # a declaration of evaluation/studies/
    return tomllib.loads((Path(__file__).parent / "studies" / name).read_text())


_SCORES = _data("scores.toml")  # Scores' fields, the compare table and its description
BACKENDS = ("local", "ray")
SUMMARY_KEYS = tuple(_SCORES["fields"])[: _SCORES["summary_keys"]]
"""Keys every entry of ``summary.json``'s ``policies`` has (more follow them)."""
PER_SLOT_COLUMNS = ("policy", "t", "sum_rate_mbps_mean", "sum_rate_mbps_ci95", "load_mean")
PER_SLOT_COLUMNS += ("coverage_mean", "energy_j_mean", "energy_j_ci95")
"""Columns of ``per_slot.csv``: per policy and slot t, means over runs and 95 % t half-widths;
``energy_j_*``: the propulsion energy of all MAPs together in slot t, J."""
_TABLE = _SCORES["table"]
_LINES = [f"  {c['header']:<9} " + ("\n" + " " * 12).join(c["help"]) for c in _TABLE["column"]]
_RANKING = _TABLE["ranking"]
#: The table's display units (a column's ``unit``): the unit its stored value is in, as the
#: end of the field's name (Summary.ranking's are all ``*_mbps``), and that unit per shown one.
TABLE_UNITS = {"Gbps": ("_mbps", BPS_PER_GBPS / BPS_PER_MBPS), "Mbit/J": ("bits_per_joule",
               BITS_PER_MBIT)}  # fmt: skip
TABLE_HELP = "\n".join([_TABLE["title"], *_LINES, *("  " + t for t in _RANKING["help"]),
                        *("  " + t for t in _TABLE["bound"]["help"]),
                        *("  " + t for t in _TABLE["deadline"]["help"])])  # fmt: skip
"""The description of :meth:`Summary.table`'s columns (``mapopt compare --help``)."""
PARENT_POLL_S = 0.5  # how often a local worker checks that its parent is alive
RAY_WATCH_POLL_S = 0.5  # how often the Ray watchdog notes the processes of its Ray instance
_THREADS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_THREADS += ("BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
_SEED = v.Integer(0)  # a SeedSequence entropy or spawn key
_BOOTSTRAP_KEY = (2,)  # the bootstrap's spawn key: one element, so no run's (run, stream) key
_ENERGY = v.Optional(v.InstanceOf(RotaryWingConfig))
_Done = Callable[[tuple[dict[str, Any], dict[str, np.ndarray]]], None]
DEFAULT_BOUND_SLOTS = 4
"""Slots per run seed :func:`run_sweep` bounds by default (U(t), ``baselines.bound_episode``).
Measured on the default ``mapopt compare`` (7 policies, 4 runs, 200 slots, (3, 25) moving),
in one process on the shared 2-core machine: 79.5 s of CPU against 72.6 s without the bound
(+9.5 %); the bound's tasks' wall time 16.9 s beside the runs' 107.8 s under a load of ~4."""
BOUND_MAX_PROGRAMMES = 2
"""Work limit of each bounded slot (``bound_episode``'s ``max_programmes``): at most two
programmes of bounded nodes, not a time budget, so the same sweep gives the same U(t) on any
machine and under any load (a time budget's bound depends on how far the search got; at
(3, 25) two programmes cost about what the 0.5 s budget measured before did)."""
BOUND_GAP_TARGET = 0.01  # the gap a slot's certificate stops at ("proven")
BOUND_CPU_S_PER_SLOT = 0.4  # the estimate's CPU s per bounded slot: 6.9 s / 16 at (3, 25)
BOUND_CPU_S_EXPONENT = 2.6
"""How a bounded slot's CPU seconds grow with M x K: as (M K / 75) ** 2.6 from
:data:`BOUND_CPU_S_PER_SLOT` at (3, 25). One slot of the moving grid at the harness's work
limit, one process on the 2-core machine: (2, 100) 3.4 s, (4, 50) 7 s, (6, 50) 8 s,
(4, 100) 43 s, (6, 100) 95 s (the law gives 5, 5, 15, 31, 89)."""
# the law's cap, (6, 100)'s 95 s; at (20, 1000) the programme is skipped and a slot took 3 s
# (median of the table at scale), so the estimate is high there
BOUND_CPU_S_MAX_PER_SLOT = 100.0


def bound_cpu_s(steps: int, bound_slots: int, n_maps: int = 3, n_ues: int = 25) -> float:
    """Estimated CPU seconds of one run seed's certified bound: ``bound_slots`` slots of a
    ``steps``-slot episode (at most ``steps``) of ``n_maps`` MAPs and ``n_ues`` UEs, each
    :data:`BOUND_CPU_S_PER_SLOT` scaled by :data:`BOUND_CPU_S_EXPONENT`, at most
    :data:`BOUND_CPU_S_MAX_PER_SLOT`."""
    each = BOUND_CPU_S_PER_SLOT * (n_maps * n_ues / 75) ** BOUND_CPU_S_EXPONENT
    return min(bound_slots, steps) * min(each, BOUND_CPU_S_MAX_PER_SLOT)


BOUND_COLUMNS = ("run", "slot", "bound_bps", "best_bps", "gap", "proven")
"""Columns of ``bound.csv``: one row per run and bounded slot (0-based, as ``per_slot.csv``'s
t), U(t), the best realised sum-rate found in the slot's reachable boxes, the gap the
certificate proves (``bound / best - 1``) and whether it is within ``BOUND_GAP_TARGET``."""
_BOUND_KEY = "U(t)"  # the bound's tasks in the progress bar (no policy string has a paren)
# What a bound task computes (a run seed's U(t), whatever the planners): its settings are
# store.BOUND_SETTINGS, kept in its record.
_BoundJob = namedtuple("_BoundJob", "slots_requested max_programmes gap_target")
_BOUND_SLOTS = v.Integer(0, MAX_SLOTS)  # bound_slots: 0 (none) or N slots per run seed
_BOUND_RUNS = v.Optional(v.Integer(1))  # bound_runs: the first N run seeds (None: every one)


def _bounded_runs(runs: int, bound_runs: int | None) -> int:
    """How many run seeds a sweep of ``runs`` bounds: the first ``bound_runs`` (None: all)."""
    return runs if bound_runs is None else min(runs, bound_runs)


class PlannerRunError(PolicyError):
    """A planner failed (raised, or returned malformed moves) during a run."""


def _seed(seed: int, run: int, stream: int) -> int:
    seed, run = validate("seed", seed, _SEED), validate("run", run, _SEED)
    return int(np.random.SeedSequence(seed, spawn_key=(run, stream)).generate_state(1, "u8")[0])


def scenario_seed(seed: int, run: int) -> int:
    """Scenario seed of run ``run`` of a sweep seeded ``seed``: the same for every policy."""
    return _seed(seed, run, 0)


def planner_seed(seed: int, run: int) -> int:
    """Seed of the planner's generator in run ``run``: independent of the scenario's."""
    return _seed(seed, run, 1)


def _bootstrap_rng(seed: int) -> np.random.Generator:
    """The generator of a sweep's bootstrap intervals, afresh per use: every policy (and slot)
    is resampled with the same runs, whatever the order it is scored in."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=_BOOTSTRAP_KEY))


def run_episode(
    planner: Planner, config: ScenarioConfig, scenario_seed: int, planner_seed: int, steps: int
) -> Rollout:
    """One seeded episode of the sweep: :func:`mapopt.planning.rollout` with both seeds."""
    scenario_seed = validate("scenario_seed", scenario_seed, _SEED)
    planner_seed = validate("planner_seed", planner_seed, _SEED)
    return rollout(planner, config, scenario_seed, steps, planner_seed=planner_seed)


# The planners this process built for the sweep _built["sweep"], one per policy: a later
# sweep in a reused worker builds afresh (the planner's code or checkpoint may have changed).
_built: dict[str, Any] = {"sweep": None, "planners": {}}


def _planner(policy: str, sweep: str) -> Planner:
    if _built["sweep"] != sweep:
        _built["sweep"], _built["planners"] = sweep, {}
    spec, planners = parse_policy(policy), _built["planners"]
    if spec.canonical not in planners:
        planners[spec.canonical] = spec.make()
    return planners[spec.canonical]


def planner_identity(planner: Planner) -> Any:
    """The planner's ``identity`` as stored in a run record (JSON values; None: it has none)."""
    ident = getattr(planner, "identity", None)
    if ident is None:
        return None
    return store.loads_json(store.dumps_json(ident, default=store.json_default))


# What every task of a sweep shares (``cwd``: the driver's, where a Ray worker goes).
_Sweep = namedtuple("_Sweep", "config seed steps fingerprint sweep cwd")


def _task(job: _Sweep, policy: str, run: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One episode in any worker, in the driver's directory (relative paths in policy options
    mean the same there): (record, arrays)."""
    if os.getcwd() != job.cwd and os.path.isdir(job.cwd):
        os.chdir(job.cwd)
    if isinstance(policy, _BoundJob):  # the run seed's bound: a task like any other
        return _bound_task(job, policy, run)
    planner = _planner(policy, job.sweep)
    s_seed, p_seed = scenario_seed(job.seed, run), planner_seed(job.seed, run)
    wall = time.perf_counter()
    try:
        with _one_thread():
            out = run_episode(planner, job.config, s_seed, p_seed, job.steps)
    except Exception as err:
        why = f"{type(err).__name__}: {' '.join(str(err).split()) or type(err).__name__}"
        raise PlannerRunError(f"policy {policy!r} failed in run {run}: {why}") from None
    wall, demand = time.perf_counter() - wall, float(out.total_demand_bps.sum())
    record = {"policy": policy, "run": int(run), "seed": job.seed, "steps": job.steps,
              "scenario_seed": s_seed, "planner_seed": p_seed, "fingerprint": job.fingerprint,
              "sum_rate_mbps": float(out.sum_rate_bps.mean()) / BPS_PER_MBPS,
              "served_fraction": float(out.sum_rate_bps.sum()) / demand if demand > 0 else None,
              "violations": int(out.violations.sum()), "failures": out.failures,
              "deadline_hits": out.deadline_hits,
              "decision_ms_mean": float(out.decision_s.mean()) * MS_PER_S, "wall_s": wall,
              "planner": str(getattr(planner, "name", policy)),
              "planner_identity": planner_identity(planner)}  # fmt: skip
    return record, {key: getattr(out, key) for key in store.ARRAY_KEYS}


def _bound_task(
    job: _Sweep, spec: _BoundJob, run: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """U(t) on the slots of run ``run``'s seed (``baselines.bound_episode``): (record, arrays)."""
    from baselines.bound import bound_episode

    s_seed, wall = scenario_seed(job.seed, run), time.perf_counter()
    try:
        with _one_thread():
            ep = bound_episode(
                job.config, s_seed, job.steps, slots=_bound_slots(job.steps, spec.slots_requested),
                max_programmes=spec.max_programmes, gap_target=spec.gap_target,
            )  # fmt: skip
    except Exception as err:
        why = f"{type(err).__name__}: {' '.join(str(err).split()) or type(err).__name__}"
        raise PlannerRunError(f"the bound U(t) failed in run {run}: {why}") from None
    record = {"kind": "bound", "run": int(run), "seed": job.seed, "steps": job.steps,
              "scenario_seed": s_seed, "fingerprint": job.fingerprint, **spec._asdict(),
              "wall_s": time.perf_counter() - wall}  # fmt: skip
    return record, ep.arrays()


def _bound_slots(steps: int, requested: int) -> np.ndarray:
    """The slots a sweep bounds: ``episode_slots``' midpoints of min(requested, steps) blocks."""
    from baselines.bound import episode_slots

    return episode_slots(steps, min(requested, steps))


def _bound_done(out: Path, job: _Sweep, spec: _BoundJob, run: int) -> bool:
    """Whether run ``run``'s bound is stored, intact and of these settings; one that is not is
    named on stderr (``FILE: reason; recomputing``)."""
    npz, js = store.bound_paths(out, run)
    if not (npz.is_file() and js.is_file()):
        return False
    try:
        store.read_bound(out, run, fingerprint=job.fingerprint, steps=job.steps,
                         slots=_bound_slots(job.steps, spec.slots_requested),
                         settings=spec._asdict())  # fmt: skip
        return True
    except store.StoredRunError as err:
        print(f"{err}; recomputing", file=sys.stderr, flush=True)
        return False


def run_energy_j(
    arrays: dict[str, np.ndarray], config: ScenarioConfig, energy: RotaryWingConfig | None = None
) -> np.ndarray:
    """(T, M) propulsion energy in J of each MAP and slot of a run: :func:`slot_energy_j` of its
    ``map_positions_m`` (T+1, M, 3) with ``energy`` (default ``RotaryWingConfig()``)."""
    validate("config", config, v.InstanceOf(ScenarioConfig))
    validate("energy", energy, _ENERGY)
    if not (isinstance(arrays, dict) and "map_positions_m" in arrays):
        raise v.invalid_type("arrays", arrays, "a run's arrays (a dict with map_positions_m)")
    return slot_energy_j(arrays["map_positions_m"], config.slot_duration_s, energy)


def energy_model_to_json(energy: RotaryWingConfig) -> dict[str, Any]:
    """``summary.json``'s ``energy_model``: the fields (``RotaryWingConfig(**d)`` reads it)."""
    return dataclasses.asdict(validate("energy", energy, v.InstanceOf(RotaryWingConfig)))


def _is_done(out: Path, job: _Sweep, policy: str, run: int, identity: Any) -> bool:
    """Whether a valid run of this planner is stored; one that fails its checks or that another
    identity played is named on stderr (``FILE: reason; recomputing``) and is not."""
    npz, js = store.run_paths(out, policy, run)
    if not (npz.is_file() and js.is_file()):
        return False  # not written yet, or torn before its record: nothing to report
    try:
        old = store.read_run(out, policy, run, fingerprint=job.fingerprint, config=job.config,
                             steps=job.steps)[0]["planner_identity"]  # fmt: skip
        if old == identity:
            return True
        if isinstance(old, dict) and isinstance(identity, dict):
            keys = [k for k in {**old, **identity} if old.get(k) != identity.get(k)]
            why = ", ".join(f"{k}: {old.get(k)!r} -> {identity.get(k)!r}" for k in keys)
        else:
            why = f"identity {old!r} -> {identity!r}"
        why = f"{js}: played by another {policy!r} ({why})"
    except store.StoredRunError as err:
        why = str(err)
    print(f"{why}; recomputing", file=sys.stderr, flush=True)
    return False


def _to_dict(self: Any) -> dict[str, Any]:
    """The JSON form, keys in field order (tuples as lists)."""
    out = {f.name: getattr(self, f.name) for f in fields(self)}
    return {k: list(x) if isinstance(x, tuple) else x for k, x in out.items()}


Scores = dataclasses.make_dataclass(
    "Scores",
    [(k, t) for k, (t, _) in _SCORES["fields"].items()],
    frozen=True,
    namespace={"__module__": __name__, "to_dict": _to_dict},
)
Scores.__doc__ = """One policy's scores over a sweep (an entry of ``summary.json``'s ``policies``):
``studies/scores.toml``'s fields, means over runs, rates in Mbps, energies in kJ."""


def _score(
    runs: list[dict],
    records: list[dict],
    config: ScenarioConfig,
    energy_model: Any,
    seed: int,
    bound: tuple[np.ndarray, np.ndarray] | None = None,
):
    """(:class:`Scores`, per-slot arrays) of one policy's runs (``seed``: the sweep's, for the
    bootstrap bands; ``bound``: the bounded slots (S,) and U(t) (N, S) in bit/s, or None)."""

    def ci(x: np.ndarray, **axis: int) -> Any:  # over runs; NaN (one run) is None in a score
        out = ci95_halfwidth(x, **axis)
        return np.asarray(out) if axis else None if not math.isfinite(out) else float(out)

    energy_j = np.stack([run_energy_j(r, config, energy_model) for r in runs])  # (N, T, M)
    map_kj, total_j = energy_j.sum(axis=1) / J_PER_KJ, energy_j.sum(axis=(1, 2))  # (N, M), (N,)
    bits = np.array([r["sum_rate_bps"].sum() for r in runs]) * config.slot_duration_s
    bits_j = bits / total_j if np.all(total_j > 0) else None
    keys = ("sum_rate_bps", "total_demand_bps", "load", "coverage")
    rate, demand, load, coverage = (np.stack([r[k] for r in runs]) for k in keys)
    rate, demand = rate / BPS_PER_MBPS, demand / BPS_PER_MBPS  # (N, T); load (N, T, M)
    ms = np.concatenate([r["decision_s"] for r in runs]) * MS_PER_S
    per_run, per_run_kj = rate.mean(axis=1), map_kj.mean(axis=1)
    served = [rec["served_fraction"] for rec in records if rec["served_fraction"] is not None]
    failures = [rec["failures"] for rec in records if rec.get("failures") is not None]
    hits = [rec["deadline_hits"] for rec in records if rec.get("deadline_hits") is not None]
    scores = Scores(
        sum_rate_mbps=float(per_run.mean()), ci95_mbps=ci(per_run),
        served_fraction=float(np.mean(served)) if served else None, load=float(load.mean()),
        coverage=float(coverage.mean()), violations=sum(int(r["violations"].sum()) for r in runs),
        decision_ms=float(ms.mean()) if ms.size else 0.0, runs=len(runs),
        energy_per_map_kj=float(per_run_kj.mean()), energy_per_map_ci95_kj=ci(per_run_kj),
        bits_per_joule=None if bits_j is None else float(bits_j.mean()),
        bits_per_joule_ci95=None if bits_j is None else ci(bits_j),
        decision_ms_p95=float(np.percentile(ms, 95)) if ms.size else 0.0,
        solver_failures=int(sum(failures)) if failures else None,
        sum_rate_std_mbps=float(per_run.std(ddof=1)) if len(runs) > 1 else None,
        demand_mbps=float(demand.mean()), load_per_map=tuple(load.mean(axis=(0, 1)).tolist()),
        per_run_sum_rate_mbps=tuple(per_run.tolist()),
        energy_by_map_kj=tuple(map_kj.mean(axis=0).tolist()),
        **_bound_share(runs, bound, seed),
        deadline_hits=int(sum(hits)) if hits else None,
    )  # fmt: skip
    slot_j = energy_j.sum(axis=2)  # (N, T): all MAPs together
    # per_slot.csv's columns, then the figures' bands and demand bound
    slots = {"sum_rate_mbps_mean": rate.mean(axis=0), "sum_rate_mbps_ci95": ci(rate, axis=0),
             "load_mean": load.mean(axis=(0, 2)), "coverage_mean": coverage.mean(axis=0),
             "energy_j_mean": slot_j.mean(axis=0), "energy_j_ci95": ci(slot_j, axis=0),
             "load_ci95": ci(load.mean(axis=2), axis=0), "coverage_ci95": ci(coverage, axis=0),
             "demand_mbps_mean": demand.mean(axis=0)}  # fmt: skip
    # the figures' bands within the physical range: each run's values (drawn thin at few runs)
    # and the bootstrap band of their mean (stats.bounded_interval)
    for key, x in (("sum_rate_mbps", rate), ("load", load.mean(axis=2)), ("coverage", coverage)):
        band = bounded_interval(x, _bootstrap_rng(seed))
        slots |= {f"{key}_runs": x, f"{key}_lo": band.lo, f"{key}_hi": band.hi}
    return scores, slots


def _bound_share(runs: list[dict], bound: Any, seed: int) -> dict[str, float | None]:
    """The scores ``bound_share*``: per bounded run, the sum of R(t) over the bounded slots over
    the sum of U(t) there; their mean and in-range 95 % interval (None without a bound, or
    where every run's U sums to 0)."""
    if bound is None:
        return dict.fromkeys(("bound_share", "bound_share_low", "bound_share_high"))
    slots, u = bound  # u: (N, S) of the first N runs, the ones bounded
    served = np.stack([r["sum_rate_bps"][slots] for r in runs[: len(u)]]).sum(axis=1)
    total = u.sum(axis=1)
    share = served[total > 0] / total[total > 0]
    if share.size == 0:
        return _bound_share(runs, None, seed)
    band = bounded_interval(share, _bootstrap_rng(seed))
    return {"bound_share": float(share.mean()), "bound_share_low": band.lo,
            "bound_share_high": band.hi}  # fmt: skip


@dataclass(frozen=True)
class BoundSummary:
    """The certified bound U(t) of a sweep (``summary.json``'s ``bound``): on ``slots`` (the
    same slots of every run seed, ``baselines.bound.episode_slots``' midpoints of
    min(``requested``, ``steps``) blocks), each run's mean U(t) over them
    (``per_run_bound_mbps``), their mean ``bound_mbps`` with its in-range 95 % interval (as the
    table's ±95%), each slot's mean U(t) across the runs, the share of slots whose certificate
    is within ``gap_target`` (``proven_share``), the median gap and seconds per slot. ``note``:
    why there is none (a config ``bound_episode`` refuses; every number None), else None.
    ``per_run``: run -> its ``EpisodeBound`` arrays (``bound.csv``; not in ``summary.json``)."""

    requested: int
    steps: int
    runs: int
    gap_target: float
    max_programmes: int
    slots: tuple[int, ...] = ()
    bound_mbps: float | None = None
    bound_low_mbps: float | None = None
    bound_high_mbps: float | None = None
    per_run_bound_mbps: tuple[float, ...] = ()
    slot_bound_mbps: tuple[float, ...] = ()
    proven_share: float | None = None
    gap_median: float | None = None
    median_s_per_slot: float | None = None
    note: str | None = None
    per_run: dict[int, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def available(self) -> bool:
        return self.note is None

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``'s ``bound`` (``per_run`` left to ``bound.csv``)."""
        out = {"method": "baselines.bound_episode", "available": self.available}
        out |= {k: x for k, x in _to_dict(self).items() if k != "per_run"}
        return out | {"gap_median": _finite(self.gap_median)}


def _finite(x: float | None) -> float | None:  # strict JSON: an infinite gap is None
    return x if x is None or math.isfinite(x) else None


def _summarise_bound(out: Path, config: ScenarioConfig, runs: int, steps: int, seed: int,
                     requested: int, fp: str) -> BoundSummary:  # fmt: skip
    """The :class:`BoundSummary` of the stored bounds of every run (each checked: a missing or
    damaged one raises :class:`~evaluation.store.StoredRunError`)."""
    from baselines.bound import unsupported

    base = {"requested": requested, "steps": steps, "runs": runs, "gap_target": BOUND_GAP_TARGET,
            "max_programmes": BOUND_MAX_PROGRAMMES}  # fmt: skip
    if (why := unsupported(config)) is not None:
        return BoundSummary(**base, note=why)
    slots = _bound_slots(steps, requested)
    spec = _BoundJob(requested, BOUND_MAX_PROGRAMMES, BOUND_GAP_TARGET)._asdict()
    per_run = {r: store.read_bound(out, r, fingerprint=fp, steps=steps, slots=slots,
                                   settings=spec)[1] for r in range(runs)}  # fmt: skip
    u = np.stack([a["bound_bps"] for a in per_run.values()]) / BPS_PER_MBPS  # (N, S)
    gap = np.concatenate([a["gap"] for a in per_run.values()])
    band = bounded_interval(u.mean(axis=1), _bootstrap_rng(seed))
    return BoundSummary(
        **base, slots=tuple(slots.tolist()), bound_mbps=float(u.mean(axis=1).mean()),
        bound_low_mbps=band.lo, bound_high_mbps=band.hi,
        per_run_bound_mbps=tuple(u.mean(axis=1).tolist()),
        slot_bound_mbps=tuple(u.mean(axis=0).tolist()),
        proven_share=float(np.mean([a["proven"].mean() for a in per_run.values()])),
        gap_median=float(np.median(gap)),
        median_s_per_slot=float(np.median([a["elapsed_s"] for a in per_run.values()])),
        per_run=per_run,
    )  # fmt: skip


@dataclass
class Summary:
    """A finished sweep: per policy string as given, its :class:`Scores` and (T,) per-slot arrays
    (:data:`PER_SLOT_COLUMNS`, and ``load_ci95``, ``coverage_ci95``, ``demand_mbps_mean`` for the
    figures; per ``sum_rate_mbps``, ``load`` and ``coverage``: ``*_runs`` (N, T) each run's
    values, ``*_lo``/``*_hi`` the in-range 95 % band of their mean,
    :func:`~evaluation.stats.bounded_interval`); ``preset``: the config preset's name
    (metadata); ``reference``: the policy of the paired differences (None: the best mean);
    ``files``: the outputs written; ``bound``: the certified bound U(t) (:class:`BoundSummary`;
    None: the sweep bounded no slot)."""

    policies: dict[str, Scores]
    per_slot: dict[str, dict[str, np.ndarray]]
    config: ScenarioConfig
    seed: int
    steps: int
    runs: int
    out_dir: Path
    energy_model: RotaryWingConfig = field(default_factory=RotaryWingConfig)
    preset: str | None = None
    reference: str | None = None
    files: dict[str, Path] = field(default_factory=dict)
    bound: BoundSummary | None = None

    def to_dict(self) -> dict[str, Any]:
        """The content of ``summary.json`` (``ranking``: :meth:`ranking`; ``bound``:
        :meth:`BoundSummary.to_dict`, None without one)."""
        return {"policies": {p: s.to_dict() for p, s in self.policies.items()},
                "config": store.config_to_json(self.config), "preset": self.preset,
                "energy_model": energy_model_to_json(self.energy_model), "seed": self.seed,
                "steps": self.steps, "runs": self.runs, "ranking": self.ranking(),
                "bound": None if self.bound is None else self.bound.to_dict()}  # fmt: skip

    def ranking(self, reference: str | None = None) -> dict[str, Any]:
        """The sum-rates against a reference policy (``reference``, else the summary's, else
        the best mean; the first of equal means), as ``summary.json``'s ``ranking``: per
        policy, the 95 % interval of its mean within the range of its runs
        (:func:`~evaluation.stats.bounded_interval`, the bootstrap seeded from the sweep seed)
        and its paired difference to the reference with the paired 95 % t interval (run r of
        every policy flies the same deployment: :func:`~evaluation.stats.paired`; None: one
        run); ``order``: best mean first; ``neighbours``: each against the next in that order.
        Rates in Mbps; ``separable``: the paired interval excludes 0."""
        _check_reference(reference, self.policies)
        ref, why = reference or self.reference, "given"
        if ref is None:
            ref, why = max(self.policies, key=lambda p: self.policies[p].sum_rate_mbps), "best"
        runs = {p: np.asarray(s.per_run_sum_rate_mbps, float) for p, s in self.policies.items()}

        def versus(a: str, b: str) -> dict[str, Any]:
            d = paired(runs[a], runs[b])
            finite = {k: x if math.isfinite(x) else None for k, x in (("lo", d.lo), ("hi", d.hi))}
            return {"difference_mbps": d.mean, "difference_low_mbps": finite["lo"],
                    "difference_high_mbps": finite["hi"], "separable": d.sign != 0}  # fmt: skip

        policies, bounds = {}, None
        for p, x in runs.items():
            bounds = bounded_interval(x, _bootstrap_rng(self.seed))
            entry = {"sum_rate_low_mbps": bounds.lo, "sum_rate_high_mbps": bounds.hi}
            policies[p] = entry | versus(p, ref)
            if p == ref:  # its own difference: 0, no interval, no verdict
                policies[p] |= {"difference_low_mbps": None, "difference_high_mbps": None,
                                "separable": None}  # fmt: skip
        order = sorted(runs, key=lambda p: -self.policies[p].sum_rate_mbps)  # stable: ties kept
        pairs = zip(order, order[1:], strict=False)
        neighbours = [{"higher": a, "lower": b} | versus(a, b) for a, b in pairs]
        method = {"method": bounds.method, "runs": bounds.n, "min_runs": MIN_BOOTSTRAP_RUNS,
                  "resamples": BOOTSTRAP_RESAMPLES, "seed": self.seed}  # fmt: skip
        return {"reference": ref, "reference_rule": "best mean" if why == "best" else "given",
                "pairing": "deployment seed", "interval": method, "policies": policies,
                "order": order, "neighbours": neighbours}  # fmt: skip

    def table(self, reference: str | None = None) -> str:
        """A plain-text table of the scores, one row per policy (``studies/scores.toml``),
        with the paired differences to ``reference`` (see :meth:`ranking`): the reference
        named above it, below it which policies are separable at 95 % and the interval's
        method, and the bound U(t)'s line (its ``% of bound`` column only where the sweep
        bounded slots)."""
        t, rank = _TABLE, self.ranking(reference)
        cols = [c for c in _TABLE["column"] if self.bound is not None or not c.get("bound")]
        line = f"{{:<{t['name_width']}}}" + "".join(f" {{:>{c['width']}}}" for c in cols)
        ref = rank["reference"]

        def text(name: str, s: Scores, c: dict[str, Any]) -> str:
            per = TABLE_UNITS[c["unit"]][1] if "unit" in c else 1.0  # stored units per shown
            if "ranking" not in c:
                x = getattr(s, c["score"])
                x = x / per if x is not None and "unit" in c else x  # an int stays one
                return c["none"] if x is None else format(x, c["format"])
            r, f = rank["policies"][name], c["format"]
            if c["ranking"] == "bounds":
                if s.runs < 2:
                    return c["none"]
                ends = (r[f"sum_rate_{k}_mbps"] for k in ("low", "high"))
                lo, hi = ((x - s.sum_rate_mbps) / per for x in ends)
                return f"{lo:{f}}/{hi:{f}}"  # -below/+above the mean
            if name == ref:
                return c["reference"]
            if c["ranking"] == "difference":
                return format(r["difference_mbps"] / per, f)
            lo, hi = r["difference_low_mbps"], r["difference_high_mbps"]
            return c["none"] if lo is None else f"[{lo / per:{f}}, {hi / per:{f}}]"

        why = _RANKING["best" if rank["reference_rule"] == "best mean" else "given"]
        head = line.format(t["name_header"], *(c["header"] for c in cols))
        rows = [line.format(name, *(text(name, s, c) for c in cols))
                for name, s in self.policies.items()]  # fmt: skip
        bound = [] if self.bound is None else [_bound_line(self.bound, self.runs)]  # under rows
        cut = [_TABLE["deadline"]["line"].format(policy=name, hits=s.deadline_hits,
                                                 decisions=s.runs * self.steps)
               for name, s in self.policies.items() if s.deadline_hits]  # fmt: skip
        return "\n".join([_RANKING["reference"].format(reference=ref, why=why), head,
                          "-" * len(head), *rows, *bound, *cut, *_ranking_lines(rank)])  # fmt: skip


def _bound_line(b: BoundSummary, runs: int) -> str:
    """The table's line on U(t): what it is and on how many slots, or why there is none."""
    if not b.available:
        return _TABLE["bound"]["unavailable"].format(note=b.note)
    some = _TABLE["bound"]["some_runs"].format(bounded=b.runs, runs=runs) if b.runs < runs else ""
    return _TABLE["bound"]["line"].format(slots=len(b.slots), steps=b.steps, some_runs=some,
                                          gap_pct=100 * b.gap_target,
                                          proven_pct=100 * b.proven_share)  # fmt: skip


def _ranking_lines(rank: dict[str, Any]) -> list[str]:
    """The lines under the table: the verdicts against the reference and between neighbours
    in rank order, and how the intervals were found."""
    r, ref, order = _RANKING, rank["reference"], rank["order"]
    lines = []
    if len(order) < 2:
        lines.append(r["single"])
    else:
        verdict = {p: rank["policies"][p]["separable"] for p in order if p != ref}
        groups = [r[key].format(names=", ".join(p for p, sep in verdict.items() if sep is want))
                  for key, want in (("separable", True), ("unseparated", False))
                  if want in verdict.values()]  # fmt: skip
        lines.append(r["versus"].format(reference=ref, groups="; ".join(groups)))
        chain = order[0] + "".join(
            f" {'>' if n['separable'] else '~'} {n['lower']}" for n in rank["neighbours"]
        )
        lines.append(r["ranked"].format(chain=chain))
    how = rank["interval"]
    lines.append(r["bootstrap" if how["method"] == BOOTSTRAP else "min_max"].format(**how))
    return lines


def _check_reference(reference: Any, policies: Iterable[str]) -> None:
    """``reference`` is None or one of ``policies`` (as given)."""
    validate("reference", reference, v.Optional(v.Options(tuple(policies))))


def _checked(config: Any, runs: Any, steps: Any, seed: Any, energy: Any, preset: Any) -> tuple:
    """The arguments a sweep and its summary share, checked: (runs, steps, seed, energy)."""
    validate("config", config, v.InstanceOf(ScenarioConfig))
    validate("energy_model", energy, _ENERGY)
    validate("preset", preset, v.Optional(v.InstanceOf(str, "None or a preset name")))
    runs, steps = validate("runs", runs, v.Integer(1)), validate("steps", steps, v.Integer(1))
    return runs, steps, validate("seed", seed, _SEED), energy or RotaryWingConfig()


def summarise(
    out_dir: str | os.PathLike,
    config: ScenarioConfig,
    policies: Iterable[str],
    runs: int,
    steps: int,
    seed: int,
    energy_model: RotaryWingConfig | None = None,
    preset: str | None = None,
    reference: str | None = None,
    bound_slots: int = 0,
    bound_runs: int | None = None,
) -> Summary:
    """Scores from the run files in ``out_dir`` (every (policy, run) must be there), each one
    checked first (one that fails raises :class:`~evaluation.store.StoredRunError`);
    ``reference``: the policy the table's paired differences are to (None: the best mean);
    ``bound_slots``: as :func:`run_sweep`'s (N > 0: the bounds it stored, one per run, must be
    there too, unless the config is one ``bound_episode`` refuses; 0: no bound)."""
    out = as_path("out_dir", out_dir)
    runs, steps, seed, energy = _checked(config, runs, steps, seed, energy_model, preset)
    bound_slots = validate("bound_slots", bound_slots, _BOUND_SLOTS)
    bounded_runs = _bounded_runs(runs, validate("bound_runs", bound_runs, _BOUND_RUNS))
    if isinstance(policies, str) or not isinstance(policies, Iterable):
        raise v.invalid_type("policies", policies, "a list of policy strings")
    text = v.InstanceOf(str, "a policy string")
    policies = [validate(f"policies[{i}]", p, text) for i, p in enumerate(policies)]
    _check_reference(reference, policies)
    if not out.is_dir():
        raise v.invalid("out_dir", out_dir, "an existing sweep directory")
    fp = store.sweep_fingerprint(config, seed, steps)
    _check_manifest(out, config, seed, steps, fp)
    for p, r in ((p, r) for p in policies for r in range(runs)):  # all there before any is read
        if not store.run_paths(out, p, r)[1].is_file():
            raise v.invalid("runs", runs, f"at most the runs stored in {out} (no run {r} of {p!r})")
    bound, u = None, None
    if bound_slots:
        bound = _summarise_bound(out, config, bounded_runs, steps, seed, bound_slots, fp)
        if bound.available:
            u = np.stack([bound.per_run[r]["bound_bps"] for r in range(bounded_runs)])
            u = (np.asarray(bound.slots, dtype=np.int64), u)
    scores, slots = {}, {}
    for p in policies:
        stored = [store.read_run(out, p, r, fingerprint=fp, config=config, steps=steps)
                  for r in range(runs)]  # fmt: skip
        arrays, records = [a for _, a in stored], [r for r, _ in stored]
        scores[p], slots[p] = _score(arrays, records, config, energy, seed, u)
    return Summary(scores, slots, config, seed, steps, runs, out, energy, preset, reference,
                   bound=bound)  # fmt: skip


def _check_manifest(out: Path, config: ScenarioConfig, seed: int, steps: int, fp: str) -> None:
    """Refuse, naming the fields that differ, another config, seed or slot count than those of
    the sweep whose ``sweep.json`` is in ``out`` (none, or unreadable: the runs' own decide)."""
    try:
        old = store.loads_json((out / "sweep.json").read_text())
    except (OSError, ValueError):
        return
    if not isinstance(old, dict) or old.get("fingerprint") in (None, fp):
        return
    # the config's fields by their own (dotted) names, as ScenarioConfig.replace takes them
    now = {**store.config_to_json(config), "seed": seed, "steps": steps}
    was = old.get("config") if isinstance(old.get("config"), dict) else {}
    was = {**was, "seed": old.get("seed"), "steps": old.get("steps")}
    changes = [f"{k}={a!r} (stored: {b!r})" for k, a, b in _differences(now, was)]
    raise ValueError(f"{out} holds a sweep with another config, seed or steps: "
                     + ("; ".join(changes[:5]) or "its fingerprint differs"))  # fmt: skip


def _differences(now: Any, old: Any, prefix: str = "") -> Iterator[tuple[str, Any, Any]]:
    """(dotted key, value now, value stored) of every leaf where two JSON trees differ."""
    if isinstance(now, dict) and isinstance(old, dict):
        for key in now:
            yield from _differences(now[key], old.get(key), f"{prefix}{key}.")
    elif now != old:
        yield prefix.rstrip("."), now, old


def write_outputs(summary: Summary, plots: bool = True, root: Any = None) -> dict[str, Path]:
    """Write ``summary.json``, ``per_slot.csv``, ``bound.csv`` (:data:`BOUND_COLUMNS`, where
    the sweep bounded slots) and (``plots``) the figures through :mod:`mapopt.storage` below
    ``root`` (default ``summary.out_dir``); return the paths."""
    validate("summary", summary, v.InstanceOf(Summary))
    plots, out = validate("plots", plots, v.Boolean()), summary.out_dir
    root = out if root is None else as_path("root", root)
    files = {"summary": out / "summary.json", "per_slot": out / "per_slot.csv"}
    store.write_json(files["summary"], summary.to_dict(), root=root)
    rows = (
        [p, t, *(repr(float(cols[c][t])) for c in PER_SLOT_COLUMNS[2:])]
        for p, cols in summary.per_slot.items()
        for t in range(summary.steps)
    )
    csv.writer(buf := io.StringIO()).writerows([PER_SLOT_COLUMNS, *rows])
    store.write_text(files["per_slot"], buf.getvalue(), root=root)
    if summary.bound is not None and summary.bound.per_run:
        files["bound"] = out / "bound.csv"
        rows = (
            [r, int(t), *(repr(float(a[k][i])) for k in BOUND_COLUMNS[2:5]), bool(a["proven"][i])]
            for r, a in summary.bound.per_run.items()
            for i, t in enumerate(a["slots"])
        )
        csv.writer(buf := io.StringIO()).writerows([BOUND_COLUMNS, *rows])
        store.write_text(files["bound"], buf.getvalue(), root=root)
    if plots:
        from evaluation import plots as figures

        tracks = {p: store.load_run(out, p, 0, config=summary.config) for p in summary.policies}
        files.update(figures.write_figures(summary, tracks, out, root=root))
    summary.files = files
    return files


# -- execution: in this process, in loky workers or as Ray tasks ------------------------------
@contextmanager
def _one_thread() -> Iterator[None]:
    """Native thread pools (BLAS, OpenMP, torch's if a planner loaded it) at one thread inside:
    every run is played so, whatever the worker, and decision times compare like with like."""
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    with threadpool_limits(limits=1), ExitStack() as undo:
        if torch is not None:
            undo.callback(torch.set_num_threads, torch.get_num_threads())
            torch.set_num_threads(1)
        yield


def cores() -> int:
    """CPU cores this process may run on (its affinity on Linux): what ``jobs=-1`` uses."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _worker_init(parent_pid: int) -> None:
    """A local worker leaves Ctrl-C to the parent (which stops the workers), and a thread of it
    ends it once it is re-parented: its parent died (``kill -9`` included)."""
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=watch, name="mapopt-parent-watch", daemon=True).start()
    # With psutil installed, loky restarts a worker whose memory grew by 300 MB since its first
    # task, taking it for a leak, and warns "A worker stopped while some jobs were given to the
    # executor". A sweep's worker keeps every planner it builds on purpose (torch, CasADi's
    # NLPs: what check_fits budgets), so a worker that began with hover grows by that much
    # without leaking. The check is off here, as loky has it without psutil.
    from joblib.externals.loky import process_executor

    process_executor._USE_PSUTIL = False


def _pump(tasks: list, limit: int, submit: Callable, wait_some: Callable, done: _Done,
          running: list) -> None:  # fmt: skip
    """At most ``limit`` tasks (episodes) in ``running``, none waiting in an executor's queue."""
    queue = list(tasks)
    while queue or running:
        while queue and len(running) < limit:
            running.append(submit(queue.pop(0)))
        results, running[:] = wait_some(running)
        for result in results:
            done(result)


def _execute_loky(tasks: list[tuple], jobs: int, done: _Done) -> None:
    """On a fresh loky pool with no idle timeout (workers timing out while tasks were given made
    joblib warn "A worker stopped..."); the workers are killed on an error or Ctrl-C."""
    from concurrent.futures import FIRST_COMPLETED, wait

    from joblib.externals.loky import ProcessPoolExecutor

    def wait_some(running: list) -> tuple[list, list]:
        finished, rest = wait(running, return_when=FIRST_COMPLETED)
        return [f.result() for f in finished], list(rest)

    workers = min(len(tasks), cores() if jobs == -1 else jobs)
    env, init = dict.fromkeys(_THREADS, "1"), (os.getpid(),)
    pool = ProcessPoolExecutor(
        workers, timeout=None, initializer=_worker_init, initargs=init, env=env
    )
    clean = False
    try:
        _pump(tasks, workers, lambda task: pool.submit(_task, *task), wait_some, done, [])
        clean = True
    finally:  # the executor fails the queued futures itself (cancelling them here would not)
        pool.shutdown(wait=True, kill_workers=not clean)


def _proc_table() -> dict[int, tuple[int, str, str]]:
    """pid -> (parent pid, start time, state), from /proc ({} without it)."""
    out = {}
    for name in os.listdir("/proc") if os.path.isdir("/proc") else ():
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                rest = f.read().rsplit(b")", 1)[1].split()  # the name may hold spaces
            out[int(name)] = (int(rest[1]), rest[19].decode(), rest[0].decode())
        except (OSError, IndexError, ValueError):  # gone, or not a process
            pass
    return out


def _ray_watchdog(poll_s: float, known: dict[int, str]) -> None:
    """The Ray watchdog process: until the driver closes the pipe on its stdin (or dies), note
    every process below ``known`` (pid -> start time: a reused pid is not one); then kill them,
    three rounds (what they started meanwhile too)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's: it shuts Ray down
    rounds = 0
    while rounds < 3:
        if rounds or (select.select([0], [], [], poll_s)[0] and not os.read(0, 4096)):
            rounds += 1
        procs, new = _proc_table(), True
        while new:
            alive = {p for p, s in known.items() if p in procs and procs[p][1] == s}
            new = {p: s for p, (pp, s, _) in procs.items()
                   if pp in alive and p not in known and p != os.getpid()}  # fmt: skip
            known.update(new)
        for pid in (left := [p for p in alive if procs[p][2] != "Z"] if rounds else []):
            with suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        if rounds and not left:
            return
        time.sleep(0.2 if rounds else 0.0)


def _execute_ray(tasks: list[tuple], jobs: int, address: str | None, done: _Done) -> None:
    """As Ray tasks. A local instance started here gets a watchdog (its own session: a signal
    to the terminal's group reaches it no earlier than the driver) that kills what ``ray.init``
    started, and all below it, once this process ends (``kill -9`` included)."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the ray package (pip install ray)") from None
    in_flight: list[Any] = []

    def wait_some(running: list) -> tuple[list, list]:
        ready, rest = ray.wait(running, num_returns=1)
        try:
            return [ray.get(ready[0])], rest
        except PolicyError as err:  # Ray's task error is also an instance of the cause
            raise PlannerRunError(_ray_cause(err)) from None
        except ray.exceptions.RayError as err:  # a worker that died, a lost object, ...
            text = " ".join(_ray_cause(err).split())
            raise PlannerRunError(f"a Ray task failed: {type(err).__name__}: {text}") from None

    with ExitStack() as finish:  # on the way out: cancel, shut down, stop the watchdog
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is not None or jobs >= 1:
                kwargs |= {"address": address} if address is not None else {"num_cpus": jobs}
            me, before = os.getpid(), _proc_table()
            try:
                ray.init(**kwargs)
            except Exception as err:  # unreachable cluster, bad address, ...
                text = " ".join(str(err).split())
                raise ValueError(
                    f"cannot start or reach Ray ({type(err).__name__}: {text})"
                ) from None
            roots = {p: s for p, (pp, s, st) in _proc_table().items()
                     if pp == me and st != "Z" and p not in before}  # fmt: skip
            if address is None and roots:  # a local instance: its processes end with this one
                source = "import os, select, signal, time\nfrom contextlib import suppress\n"
                source += inspect.getsource(_proc_table) + inspect.getsource(_ray_watchdog)
                source += f"\n_ray_watchdog({RAY_WATCH_POLL_S!r}, {roots!r})\n"
                cmd, pipe = [sys.executable, "-c", source], subprocess.PIPE
                watchdog = subprocess.Popen(
                    cmd, stdin=pipe, stdout=subprocess.DEVNULL, start_new_session=True
                )
                finish.enter_context(watchdog)  # on exit: closes the pipe (it kills what
                # ray.shutdown left, then ends) and waits for it
            finish.callback(ray.shutdown)
        finish.callback(lambda: [ray.cancel(ref, force=True) for ref in in_flight])
        remote = ray.remote(num_cpus=1, max_retries=0)(_task)
        limit = len(tasks) if jobs < 1 else jobs
        _pump(tasks, limit, lambda task: remote.remote(*task), wait_some, done, in_flight)


def _ray_cause(err: BaseException) -> str:
    cause = getattr(err, "cause", None)
    return str(cause) if isinstance(cause, BaseException) else str(err).strip().splitlines()[-1]


# -- what a sweep will take -----------------------------------------------------------------
MAX_COST_S = 1e6  # largest CostModel coefficient (s or ms per unit): estimates stay finite
MAX_COST_EXPONENT = 4.0  # largest exponent of CostModel's power laws (the fits: 0.5 to 1.5)
MAX_COST_SIZE = 10**6  # largest reference size (MAPs, UEs, horizon, starts, tau_c)


def _coefficients(cls: type) -> type:
    """``cls`` as a frozen dataclass of ``studies/cost.toml``'s fields and defaults, each checked
    by its kind: a float in [0, MAX_COST_S] (``*_exponent``: [0, MAX_COST_EXPONENT]), an integer
    in [1, MAX_COST_SIZE] (``*_starts``: [0, MAX_COST_SIZE])."""
    table = _data("cost.toml")
    kinds = {(float, False): v.Real(0, MAX_COST_S), (float, True): v.Real(0, MAX_COST_EXPONENT)}
    kinds |= {(int, False): v.Integer(1, MAX_COST_SIZE), (int, True): v.Integer(0, MAX_COST_SIZE)}
    cls.__annotations__ = {k: type(x).__name__ for k, x in table.items()}
    cls._parameter_constraints = {
        k: kinds[type(x), k.endswith(("_exponent", "_starts"))] for k, x in table.items()
    }
    for k, x in table.items():
        setattr(cls, k, x)
    return dataclass(frozen=True)(cls)


@_coefficients
class CostModel(v.Validated):
    """CPU seconds of a sweep's runs: a hand fit to single runs, one at a time, one thread,
    ``time.process_time``, on the development machine (2 cores); see ``docs/performance.md``.
    Its coefficients, one field each, are ``studies/cost.toml``'s."""

    def _check(self) -> None:
        if self.rh_fixed_starts + self.rh_reference_random_starts < 1:
            why = "at least 1 together with rh_reference_random_starts (the first slot's starts)"
            raise v.invalid("rh_fixed_starts", self.rh_fixed_starts, why)

    def run_cpu_s(
        self,
        policy: str,
        maps: int,
        ues: int,
        steps: int,
        speed_mps: float = 0.8,
        static: bool = False,
    ) -> float:
        """Estimated CPU seconds of one run of ``policy``."""
        spec = parse_policy(policy)
        opts = spec.options
        seconds = (
            self.run_setup_s
            + steps * (self.env_ms_per_slot + self.env_ms_per_link_slot * maps * ues) / MS_PER_S
        )
        if spec.name == "centralized":
            tau_c = int(opts.get("tau_c", 1))  # the planner's default: 1
            if tau_c <= 1:
                above = max(0.0, speed_mps - self.reference_speed_mps)
                pace = 1.0 + (0.0 if static else self.centralized_slowdown_per_mps * above)
                steady_s = steps * self.centralized_ms_per_map_slot * pace / MS_PER_S
                return seconds + maps * (self.centralized_first_flight_s_per_map + steady_s)
            later = far = self.centralized_far_replan_s_per_map
            if tau_c < self.centralized_far_tau_c and not static:
                growth = (tau_c / 10) ** self.centralized_replan_exponent
                later = min(far, self.centralized_replan_s_per_map_at_10 * growth)
            return seconds + maps * (far + (math.ceil(steps / tau_c) - 1) * later)
        if spec.name in ("receding-horizon", "clairvoyant"):  # the same NLP, its own defaults
            from baselines.receding_horizon import RecedingHorizonSettings as defaults

            horizon = _horizon(spec)
            every = max(1, int(opts.get("replan_every", defaults.replan_every)))
            groups = opts.get("max_ue_groups", defaults.max_ue_groups)
            columns = ues if groups is None else min(ues, int(groups))
            starts = int(opts.get("n_random_starts", defaults.n_random_starts))
            scale = ((maps / self.rh_reference_maps) ** self.rh_maps_exponent
                     * (columns / self.rh_reference_ues) ** self.rh_ues_exponent
                     * horizon / self.rh_reference_horizon)  # fmt: skip
            first_s = self.rh_first_slot_s * scale * (self.rh_fixed_starts + starts)
            first_s /= self.rh_fixed_starts + self.rh_reference_random_starts
            slot_ms = self.rh_ms_per_slot_static if static else self.rh_ms_per_slot_moving
            return seconds + (first_s + steps * (slot_ms * scale / every) / MS_PER_S)
        if spec.name in LEARNED:
            per_map = self.learned_ms_per_map_slot * maps - self.learned_ms_offset
            slot_ms = max(self.learned_min_ms_per_slot, per_map)
            return seconds + (self.learned_load_s + steps * slot_ms / MS_PER_S)
        return seconds


COST_MODEL = CostModel()


def format_duration(seconds: float) -> str:
    """A duration for people: seconds below 90 s, minutes below 90 min, else hours.

    >>> format_duration(42), format_duration(600), format_duration(7200)
    ('42 s', '10 min', '2.0 h')
    """
    seconds = validate("seconds", seconds, v.Real(0, None, allow_inf=True))
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


PROCESS_BYTES = 300 * 2**20  # one Python process with the planners loaded (numpy ... torch)
ENV_BYTES_PER_LINK = 700  # an episode's working memory per UE and access point, measured
RH_BYTES_PER_UE_MAP_STEP = 230_000  # receding horizon's NLP (3.4 MB per UE at M = 3, H = 5)
CENTRALIZED_BYTES_PER_UE = 8_000  # centralized clustering and path search (at K = 10^4)


def planner_bytes(policy: str, config: ScenarioConfig, steps: int = 1) -> int:
    """Working memory of one built and used planner of ``policy`` (kept all the sweep; the
    clairvoyant one also holds the future of its ``steps``-slot episode); 0 for those whose
    memory does not grow with K."""
    spec, k = parse_policy(policy), config.mobility.max_ues or config.n_ues
    if spec.name in ("receding-horizon", "clairvoyant"):
        nlp = RH_BYTES_PER_UE_MAP_STEP * k * config.n_maps * _horizon(spec)
        future = episode_future_bytes(config, steps) if spec.name == "clairvoyant" else 0
        return nlp + future
    return CENTRALIZED_BYTES_PER_UE * k if spec.name == "centralized" else 0


def _horizon(spec: Any) -> int:
    """The horizon of a receding-horizon or clairvoyant policy: its option, else the planner's
    own default (the clairvoyant one's is longer)."""
    from baselines.receding_horizon import CLAIRVOYANT_DEFAULTS, RecedingHorizonSettings

    default = RecedingHorizonSettings.horizon
    if spec.name == "clairvoyant":
        default = CLAIRVOYANT_DEFAULTS["horizon"]
    return int(spec.options.get("horizon", default))


def run_bytes(config: ScenarioConfig, steps: int) -> int:
    """Bytes of one stored run's arrays for ``steps`` slots: the (T,) series and load (T, M),
    MAP positions, UE xy (float32) and mask (T+1, ...)."""
    k, m = config.mobility.max_ues or config.n_ues, config.n_maps
    return steps * (8 * 5 + 8 * m) + (steps + 1) * (8 * 3 * m + (4 * 2 + 1) * k)


@dataclass(frozen=True)
class SweepEstimate:
    """What a sweep will take, worked out before it starts (see :func:`estimate_sweep`)."""

    runs: int  # (policy, run) pairs
    cpu_s: float  # CPU seconds of all its runs (COST_MODEL)
    wall_s: float  # wall seconds with ``parallel`` runs at once
    parallel: int
    memory_bytes: int  # peak memory of this process and its workers together, at most
    available_bytes: int | None  # what the system has available now (None: cannot tell)

    @property
    def fits(self) -> bool:
        return self.available_bytes is None or self.memory_bytes <= self.available_bytes

    def describe(self) -> str:
        """One line: runs, time and memory."""
        gib, have = 2.0**30, self.available_bytes
        have = "" if have is None else f" ({have / gib:.1f} GiB available)"
        return (f"{self.runs} runs: about {format_duration(self.cpu_s)} of CPU, "
                f"{format_duration(self.wall_s)} wall with {self.parallel} at once, "
                f"and up to {self.memory_bytes / gib:.1f} GiB of memory{have}")  # fmt: skip


def estimate_sweep(
    config: ScenarioConfig,
    policies: list[str],
    runs: int,
    steps: int,
    jobs=1,
    backend="local",
    bound_slots: int = 0,
    bound_runs: int | None = None,
) -> SweepEstimate:
    """Time (:data:`COST_MODEL`) and peak memory of a sweep, as if no run were done: each process
    running episodes holds :data:`PROCESS_BYTES`, an episode's arrays, its run twice and every
    policy's planner; this one also one policy's runs and run 0 of each policy. ``bound_slots``
    and ``bound_runs`` (as :func:`run_sweep`'s; default 0: none) add :func:`bound_cpu_s` per
    bounded run."""
    runs, steps, _, _ = _checked(config, runs, steps, 0, None, None)
    bound_slots = validate("bound_slots", bound_slots, _BOUND_SLOTS)
    bounded_runs = _bounded_runs(runs, validate("bound_runs", bound_runs, _BOUND_RUNS))
    policies = [spec.text for spec in parse_policies(policies)]
    jobs = validate("jobs", jobs, v.AnyOf(v.Integer(1), v.Options((-1,))))
    validate("backend", backend, v.Options(BACKENDS))
    k = config.mobility.max_ues or config.n_ues
    stored, tasks = run_bytes(config, steps), runs * len(policies)
    in_process = jobs == 1 and backend == "local"
    parallel = 1 if in_process else max(1, min(tasks, cores() if jobs == -1 else jobs))
    # the environment's own estimate where it exceeds the per-link one: its M x M arrays
    # dominate at many MAPs (100 000 MAPs: 671 GiB, refused here, not inside run 0)
    links = ENV_BYTES_PER_LINK * (config.n_maps + 1) * k
    episode = max(links, env_bytes(config, 1)) + 2 * stored
    episode += sum(planner_bytes(p, config, steps) for p in policies)
    driver = PROCESS_BYTES + (runs + len(policies)) * stored
    workers = episode if in_process else parallel * (PROCESS_BYTES + episode)
    cpu = sum(_run_cpu_s(config, p, steps) for p in policies) * runs
    cpu += bounded_runs * bound_cpu_s(steps, bound_slots, config.n_maps, config.n_ues)
    return SweepEstimate(tasks, cpu, cpu / parallel, parallel, int(driver + workers),
                         available_memory_bytes())  # fmt: skip


def _run_cpu_s(config: ScenarioConfig, policy: str, steps: int) -> float:
    """:data:`COST_MODEL`'s CPU seconds of one run of ``policy`` in this sweep."""
    k, static = config.mobility.max_ues or config.n_ues, config.mobility.model == "static"
    speed = config.mobility.ue_speed_mps
    return COST_MODEL.run_cpu_s(policy, config.n_maps, k, steps, speed, static)


def _remaining_wall_s(
    pending: list[str], measured: dict[str, list[float]], model_s: dict[str, float], parallel: int
) -> tuple[float, bool]:
    """Wall seconds of the runs still to play (``pending``: their policies) with ``parallel``
    at once, and whether measurements gave it. Per policy, the mean measured wall time of its
    runs (``measured``: this sweep's, so a loaded machine shows), without the first where it
    has more (the first pays one-time costs: compilation, imports); a policy with none: its
    model time (``model_s``) times measured/model over the policies with two runs or more.

    >>> _remaining_wall_s(["a", "b", "b"], {"a": [4.0]}, {"a": 2.0, "b": 1.0}, 2)
    (4.0, True)
    """
    parallel = validate("parallel", parallel, v.Integer(1))
    seen = {p: w[1:] or w for p, w in measured.items() if w}
    seen = {p: sum(w) / len(w) for p, w in seen.items()}
    later = [p for p, w in measured.items() if len(w) > 1]
    model = sum(model_s[p] for p in later)
    ratio = sum(seen[p] for p in later) / model if later and model > 0 else 1.0
    each = [seen.get(p, model_s[p] * ratio) for p in pending]
    # the slowest run at the end, when fewer runs are left than go at once
    return max(sum(each) / parallel, max(each, default=0.0)), bool(seen)


def fitting_jobs(
    config: ScenarioConfig,
    policies: list[str],
    runs: int,
    steps: int,
    jobs=1,
    backend="local",
    bound_slots: int = 0,
    bound_runs: int | None = None,
) -> int:
    """``jobs`` itself, except that ``-1`` (all cores) with the local back-end becomes the
    most runs at once whose estimated memory fits (:func:`estimate_sweep`), when all cores
    would not: a large sweep then runs on fewer cores instead of being refused. An explicit
    count is the caller's choice and is kept (:func:`check_fits` refuses it if it does not
    fit), and so is ``-1`` when even one run at a time does not fit."""
    jobs = validate("jobs", jobs, v.AnyOf(v.Integer(1), v.Options((-1,))))
    validate("backend", backend, v.Options(BACKENDS))
    if jobs != -1 or backend != "local":
        return jobs
    size = (config, policies, runs, steps)
    if estimate_sweep(*size, -1, backend, bound_slots, bound_runs).fits:
        return -1
    for fewer in range(cores() - 1, 0, -1):
        if estimate_sweep(*size, fewer, backend, bound_slots, bound_runs).fits:
            return fewer
    return -1


def check_fits(estimate: SweepEstimate) -> None:
    """Refuse (``ValueError``) a sweep whose estimated memory exceeds what is available."""
    validate("estimate", estimate, v.InstanceOf(SweepEstimate))
    if not estimate.fits:
        raise ValueError(
            f"this sweep does not fit in memory: {estimate.describe()}; use fewer MAPs, UEs, "
            "slots, runs or policies (the receding horizon's NLP grows with K), or fewer jobs"
        )


def run_sweep(
    config: ScenarioConfig,
    policies: list[str],
    runs: int,
    steps: int,
    seed: int,
    out_dir: str | os.PathLike,
    backend: str = "local",
    jobs: int = 1,
    address: str | None = None,
    progress: bool = True,
    plots: bool = True,
    energy_model: RotaryWingConfig | None = None,
    preset: str | None = None,
    write_root: str | os.PathLike | None = None,
    reference: str | None = None,
    bound_slots: int = DEFAULT_BOUND_SLOTS,
    bound_runs: int | None = None,
) -> Summary:
    """Run every policy on ``runs`` common seeded realisations of ``steps`` slots; score them.

    Valid runs already in ``out_dir`` are kept. ``jobs``: runs at once (1: here; -1: all cores,
    or no cap on Ray); ``energy_model`` (default ``RotaryWingConfig()``) scores the energy;
    ``preset``: the config preset's name, recorded; every write walks down from ``write_root``
    (default ``out_dir``) without following a link; ``reference``: the policy (as given) the
    table's and ``summary.json``'s paired differences are to (None: the best mean);
    ``bound_slots``: N > 0 bounds U(t) (``baselines.bound_episode``, :data:`BOUND_MAX_PROGRAMMES`
    per slot, gap target :data:`BOUND_GAP_TARGET`) on the midpoints of min(N, ``steps``) equal
    blocks of each run seed's episode, once per run seed, as a task of the same pool, stored
    under ``out_dir/bound/`` (kept on resume; a damaged one is computed again) and scored as
    ``bound_share`` (``% of bound``); a config it refuses (the realistic preset) gets a note in
    the summary instead; 0: no bound. ``bound_runs``: bound only the first N run seeds (None:
    every one), where a bounded slot costs minutes; ``% of bound`` is then over those runs. Holds
    ``out_dir/.lock`` (a second sweep raises :class:`~evaluation.store.DirectoryBusy`).
    ``progress``: a bar on stderr whose postfix says the time left, from the cost model until
    runs finish, then from their measured wall times. ``ValueError`` (``PolicyError``:
    policies) on bad arguments, a planner that cannot be built or fails, another sweep's
    ``out_dir``."""
    runs, steps, seed, energy = _checked(config, runs, steps, seed, energy_model, preset)
    validate("backend", backend, v.Options(BACKENDS))
    jobs = validate("jobs", jobs, v.AnyOf(v.Integer(1), v.Options((-1,))))
    if address is not None and backend != "ray":
        raise v.invalid("address", address, "None unless backend is 'ray'")
    bound_slots = validate("bound_slots", bound_slots, _BOUND_SLOTS)
    bounded_runs = _bounded_runs(runs, validate("bound_runs", bound_runs, _BOUND_RUNS))
    names = [s.text for s in parse_policies(policies)]
    _check_reference(reference, names)
    bounded = 0
    if bound_slots:  # a config bound_episode refuses is no error: the summary says so
        from baselines.bound import unsupported

        bounded = bound_slots if unsupported(config) is None else 0
    bound_job = _BoundJob(bounded, BOUND_MAX_PROGRAMMES, BOUND_GAP_TARGET)
    fitting = fitting_jobs(config, names, runs, steps, jobs, backend, bounded, bounded_runs)
    if fitting != jobs:
        print(f"mapopt: {fitting} runs at once of {cores()} cores: all would not fit in memory",
              file=sys.stderr, flush=True)  # fmt: skip
        jobs = fitting
    estimate = estimate_sweep(config, names, runs, steps, jobs, backend, bounded, bounded_runs)
    check_fits(estimate)
    sweep = uuid.uuid4().hex  # fail fast on a planner, before any run; the runs here reuse it
    identities = {name: planner_identity(_planner(name, sweep)) for name in names}
    out = as_path("out_dir", out_dir)
    root = out if write_root is None else as_path("write_root", write_root)
    make_directory(out, root=root)  # out_dir below write_root, no link between them
    with store.DirectoryLock(out, root=root):  # one writer per directory, from here on
        fp = store.sweep_fingerprint(config, seed, steps)
        _check_manifest(out, config, seed, steps, fp)
        for name in names:  # a link planted at runs/ or runs/<slug> is refused before any run
            make_directory(out / "runs" / store.policy_slug(name), root=root)
        if bounded:
            make_directory(out / "bound", root=root)
        manifest = {"fingerprint": fp, "config": store.config_to_json(config), "preset": preset}
        store.write_json(out / "sweep.json", {**manifest, "seed": seed, "steps": steps}, root=root)
        job = _Sweep(config, seed, steps, fp, sweep, os.getcwd())
        # run-major order: an interrupted sweep holds every policy for its first runs (and the
        # run seed's bound, first: the longest task of a run at small sizes)
        bounds = [(job, bound_job, r) for r in range(bounded_runs)] if bounded else []
        every = [t for r in range(runs) for t in bounds[r : r + 1] + [(job, p, r) for p in names]]
        pending = [t for t in every if not (_bound_done(out, *t) if isinstance(t[1], _BoundJob)
                                            else _is_done(out, *t, identities[t[1]]))]  # fmt: skip
        from tqdm.auto import tqdm

        bar = tqdm(total=len(every), initial=len(every) - len(pending), desc="runs", unit="run",
                   disable=not progress, file=sys.stderr, dynamic_ncols=True)  # fmt: skip
        model_s = {p: _run_cpu_s(config, p, steps) for p in names}
        model_s[_BOUND_KEY] = bound_cpu_s(steps, bounded, config.n_maps, config.n_ues)
        left = [_BOUND_KEY if isinstance(t[1], _BoundJob) else t[1] for t in pending]
        measured = {p: [] for p in [*names, _BOUND_KEY]}

        def time_left() -> str:
            wall, real = _remaining_wall_s(left, measured, model_s, estimate.parallel)
            return f"about {format_duration(wall)} left ({'measured' if real else 'estimated'})"

        if pending:
            bar.set_postfix_str(time_left())

        def done(result: tuple[dict[str, Any], dict[str, np.ndarray]]) -> None:
            record = result[0]
            is_bound = record.get("kind") == "bound"
            (store.save_bound if is_bound else store.save_run)(out, *result, root)
            key = _BOUND_KEY if is_bound else record["policy"]
            left.remove(key)
            measured[key].append(record["wall_s"])
            what = f"{key} #{record['run']}" + f", {time_left()}" * bool(left)
            bar.set_postfix_str(what, refresh=False)
            bar.update(1)

        try:
            if pending and backend == "ray":
                _execute_ray(pending, jobs, address, done)
            elif pending and jobs != 1:
                _execute_loky(pending, jobs, done)
            else:
                for task in pending:
                    done(_task(*task))
        finally:
            bar.close()
            _built["sweep"], _built["planners"] = None, {}  # free this process's planners
        summary = summarise(
            out, config, names, runs, steps, seed, energy, preset, reference, bound_slots,
            bounded_runs,
        )  # fmt: skip
        write_outputs(summary, plots=plots, root=root)
        return summary
