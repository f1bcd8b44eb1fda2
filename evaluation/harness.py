"""The comparison harness: every planner on the same seeded realisations, scored alike.

:func:`run_sweep` drives each policy through ``runs`` seeded episodes of
``steps`` slots. Run ``r`` uses the scenario seed :func:`scenario_seed`
``(seed, r)`` for every policy (common random numbers: the MAP deployment,
the UE trajectories, the demands and the channel draws depend on that seed
alone, see :class:`mapopt.env.VectorEnv`), and the planner's generator is
seeded separately by :func:`planner_seed` ``(seed, r)``.

Each finished (policy, run) is written at once, atomically, in the layout of
:mod:`evaluation.store` (``DIR/runs/<policy-slug>/run_NNNNN.npz`` and its checksummed
record ``run_NNNNN.json``, written last: it marks the run done), and every stored run is
validated when it is read (see :func:`evaluation.store.load_run`): a run that fails
(another policy's run copied into this one's directory included) is named on stderr and
computed again. One sweep at a time writes to a directory (the lock ``DIR/.lock``). Every
file and directory below ``DIR`` is written through :mod:`mapopt.storage`: a link planted
there (at a directory, a file or the lock) is refused
(:class:`~mapopt.storage.UnsafePathError`, a ``ValueError``) or replaced, never followed,
so nothing outside ``DIR`` is opened for writing. A sweep
that is interrupted and started again with the same arguments computes only the
missing runs, and its final numbers equal those of an uninterrupted sweep. The summary
is always computed from the files. Runs are keyed on the config, the seed, the slot
count and the policy string (a directory that holds another config's runs is refused).
A planner may also name what decides its moves beyond its policy string (an
``identity`` attribute: a learned planner's weight checksum and options in effect, see
:attr:`learned.policy.LearnedPlanner.identity`); each record stores it, and a stored
run whose identity differs from the planner's now (a retrained checkpoint under the
same name) is named on stderr and played again. Planners without an identity are not
checked: after changing such a planner's code, use a fresh directory.

Runs execute in this process (``jobs=1``), in joblib's loky worker processes
(``jobs > 1``, or ``-1`` for all cores), or as Ray tasks (``backend="ray"``,
on the cluster at ``address`` or on a local instance); the numbers are the
same in every case, only the decision times differ. Every run is played with
the native thread pools (BLAS, OpenMP, torch) limited to one thread, so decision
times are those of one thread per planner whatever ``jobs``. Local workers exit
by themselves when the sweep's process dies (``kill -9`` included), and a sweep
estimated not to fit in the memory available is refused before it starts
(:func:`estimate_sweep`). Each process builds a
policy's planner once per sweep and reuses it for all its runs: every run
starts with ``planner.reset``, which must forget the previous episode.
Every episode is one :func:`mapopt.planning.rollout`.

Propulsion energy (:mod:`mapopt.energy`, the rotary-wing model of Zeng, Xu, Zhang,
IEEE TWC 2019) is not stored: :func:`run_energy_j` derives it from a run's stored
(validated, checksummed) MAP positions when the summary is made, so runs stored
before it existed get it too, and another :class:`~mapopt.energy.RotaryWingConfig`
needs no run played again.

Outputs in ``DIR``: ``summary.json`` (the scores, the config, the preset's name and
the energy model), ``per_slot.csv`` and the figures of :mod:`evaluation.plots`
(``sum_rate.png``, ``load.png``, ``trajectories.png``).
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.cost import COST_MODEL, format_duration
from evaluation.policies import PolicyError, parse_policies, parse_policy
from evaluation.stats import ci95_halfwidth
from evaluation.store import (
    ARRAY_KEYS,
    DirectoryLock,
    StoredRunError,
    config_to_json,
    dumps_json,
    json_default,
    load_run,
    loads_json,
    policy_slug,
    read_run,
    run_paths,
    save_run,
    sweep_fingerprint,
    write_json,
)
from mapopt.config import ScenarioConfig
from mapopt.energy import RotaryWingConfig, slot_energy_j
from mapopt.env.core import env_bytes
from mapopt.planning import Planner, Rollout, rollout
from mapopt.storage import as_path, atomic_write, make_directory
from mapopt.units import BITS_PER_MBIT, BPS_PER_MBPS, J_PER_KJ, MS_PER_S
from mapopt.validation import (
    AnyOf,
    Boolean,
    InstanceOf,
    Integer,
    Optional,
    Options,
    available_memory_bytes,
    invalid,
    invalid_type,
    validate,
)

BACKENDS = ("local", "ray")
SUMMARY_KEYS = (
    "sum_rate_mbps",
    "ci95_mbps",
    "served_fraction",
    "load",
    "coverage",
    "violations",
    "decision_ms",
    "runs",
    "energy_per_map_kj",
    "energy_per_map_ci95_kj",
    "bits_per_joule",
    "bits_per_joule_ci95",
)
"""Keys every entry of ``summary.json``'s ``policies`` has (more follow them)."""
PER_SLOT_COLUMNS = (
    "policy",
    "t",
    "sum_rate_mbps_mean",
    "sum_rate_mbps_ci95",
    "load_mean",
    "coverage_mean",
    "energy_j_mean",
    "energy_j_ci95",
)
"""Columns of ``per_slot.csv``: per policy and slot t, means over the runs (and the
half-width of their 95 % t interval); ``energy_j_*`` is the propulsion energy of all
MAPs together in slot t, in J."""


class PlannerRunError(PolicyError):
    """A planner failed (raised, or returned malformed moves) during a run."""


# -- seeds -------------------------------------------------------------------------------
_SEED = Integer(0)  # a SeedSequence entropy or spawn key: any integer >= 0
_POLICY = InstanceOf(str, "a policy string")


def scenario_seed(seed: int, run: int) -> int:
    """Scenario seed of run ``run`` of a sweep seeded ``seed``: the same for every policy.

    >>> scenario_seed(0, 3) == scenario_seed(0, 3) != scenario_seed(0, 4)
    True
    """
    seed, run = validate("seed", seed, _SEED), validate("run", run, _SEED)
    ss = np.random.SeedSequence(seed, spawn_key=(run, 0))
    return int(ss.generate_state(1, np.uint64)[0])


def planner_seed(seed: int, run: int) -> int:
    """Seed of the planner's generator in run ``run``: independent of the scenario's."""
    seed, run = validate("seed", seed, _SEED), validate("run", run, _SEED)
    ss = np.random.SeedSequence(seed, spawn_key=(run, 1))
    return int(ss.generate_state(1, np.uint64)[0])


# -- one episode -------------------------------------------------------------------------


def run_episode(
    planner: Planner,
    config: ScenarioConfig,
    scenario_seed: int,
    planner_seed: int,
    steps: int,
) -> Rollout:
    """One seeded episode of the sweep: :func:`mapopt.planning.rollout` with both seeds."""
    scenario_seed = validate("scenario_seed", scenario_seed, _SEED)
    planner_seed = validate("planner_seed", planner_seed, _SEED)
    return rollout(planner, config, scenario_seed, steps, planner_seed=planner_seed)


# Planners built in this process for the sweep ``_built["sweep"]``: one per policy and worker.
_built: dict[str, Any] = {"sweep": None, "planners": {}}


def _planner(policy: str, sweep: str) -> Planner:
    """The planner of ``policy``, built once per process and sweep and reset by every run.

    ``sweep`` identifies the sweep, so that a later sweep in a reused worker
    builds afresh (the planner's code or checkpoint may have changed).
    """
    if _built["sweep"] != sweep:
        _built["sweep"], _built["planners"] = sweep, {}
    key = parse_policy(policy).canonical
    planners = _built["planners"]
    if key not in planners:
        planners[key] = parse_policy(policy).make()
    return planners[key]


def planner_identity(planner: Planner) -> Any:
    """The planner's ``identity`` as stored in a run record (JSON values; None: it has none)."""
    identity = getattr(planner, "identity", None)
    return None if identity is None else loads_json(dumps_json(identity, default=json_default))


def _task(
    config: ScenarioConfig,
    policy: str,
    run: int,
    seed: int,
    steps: int,
    fingerprint: str,
    sweep: str,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run one episode with this worker's planner; returns (record, arrays). Runs in any worker."""
    planner = _planner(policy, sweep)
    s_seed, p_seed = scenario_seed(seed, run), planner_seed(seed, run)
    wall = time.perf_counter()
    try:
        with _OneThread():
            out = run_episode(planner, config, s_seed, p_seed, steps)
    except Exception as err:
        text = " ".join(str(err).split()) or type(err).__name__
        raise PlannerRunError(
            f"policy {policy!r} failed in run {run}: {type(err).__name__}: {text}"
        ) from None
    wall = time.perf_counter() - wall
    arrays = {key: getattr(out, key) for key in ARRAY_KEYS}
    total_demand = float(out.total_demand_bps.sum())
    record = {
        "policy": policy,
        "run": int(run),
        "seed": int(seed),
        "steps": int(steps),
        "scenario_seed": s_seed,
        "planner_seed": p_seed,
        "fingerprint": fingerprint,
        "sum_rate_mbps": float(out.sum_rate_bps.mean()) / BPS_PER_MBPS,
        "served_fraction": float(out.sum_rate_bps.sum()) / total_demand
        if total_demand > 0
        else None,
        "violations": int(out.violations.sum()),
        "failures": out.failures,
        "decision_ms_mean": float(out.decision_s.mean()) * MS_PER_S,
        "wall_s": wall,
        "planner": str(getattr(planner, "name", policy)),
        "planner_identity": planner_identity(planner),
    }
    return record, arrays


def _task_in(cwd: str, *task: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """:func:`_task` in the driver's working directory (a Ray worker starts elsewhere), so
    that relative paths in policy options mean the same as in this process."""
    if os.path.isdir(cwd):
        os.chdir(cwd)
    return _task(*task)


# -- files ---------------------------------------------------------------------------------


def run_energy_j(
    arrays: dict[str, np.ndarray],
    config: ScenarioConfig,
    energy: RotaryWingConfig | None = None,
) -> np.ndarray:
    """(T, M) propulsion energy in J of every MAP in every slot of one run.

    ``arrays`` are those of :func:`load_run` (or the fields of a
    :class:`~mapopt.planning.Rollout`); the energy is
    :func:`mapopt.energy.slot_energy_j` of ``map_positions_m`` (T+1, M, 3) with the
    config's ``slot_duration_s`` and ``energy`` (default ``RotaryWingConfig()``). A
    hovering MAP uses P0 + Pi (about 168 W) times the slot duration.
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    validate("energy", energy, Optional(InstanceOf(RotaryWingConfig)))
    if not (isinstance(arrays, dict) and "map_positions_m" in arrays):
        raise invalid_type("arrays", arrays, "a run's arrays (a dict with map_positions_m)")
    return slot_energy_j(arrays["map_positions_m"], config.slot_duration_s, energy)


def energy_model_to_json(energy: RotaryWingConfig) -> dict[str, Any]:
    """The fields of a :class:`~mapopt.energy.RotaryWingConfig` (``summary.json``'s
    ``energy_model``); ``RotaryWingConfig(**d)`` reads it back.

    >>> RotaryWingConfig(**energy_model_to_json(RotaryWingConfig())) == RotaryWingConfig()
    True
    """
    validate("energy", energy, InstanceOf(RotaryWingConfig))
    return {f.name: getattr(energy, f.name) for f in fields(energy)}


def _is_done(
    out_dir: Path,
    policy: str,
    run: int,
    fingerprint: str,
    config: ScenarioConfig | None = None,
    steps: int | None = None,
    identity: Any = None,
) -> bool:
    """Whether a valid run of this planner is stored; a stored one that fails validation,
    or was played by a planner of another ``identity`` (:func:`planner_identity`), is
    reported on stderr (``FILE: reason; recomputing``) and counts as not done."""
    npz, js = run_paths(out_dir, policy, run)
    if not (npz.is_file() and js.is_file()):
        return False  # not written yet, or torn before its record: nothing to report
    try:
        record, _ = read_run(
            out_dir, policy, run, fingerprint=fingerprint, config=config, steps=steps
        )
    except StoredRunError as err:
        print(f"{err}; recomputing", file=sys.stderr, flush=True)
        return False
    stored = record["planner_identity"]  # required: read_run checked it is there
    if stored != identity:
        print(
            f"{js}: played by another {policy!r} ({_identity_change(stored, identity)}); "
            "recomputing",
            file=sys.stderr,
            flush=True,
        )
        return False
    return True


def _identity_change(stored: Any, now: Any) -> str:
    """The fields in which two planner identities differ, as ``key: old -> new``."""
    if not (isinstance(stored, dict) and isinstance(now, dict)):
        return f"identity {stored!r} -> {now!r}"
    keys = [k for k in {**stored, **now} if stored.get(k) != now.get(k)]
    return ", ".join(f"{k}: {stored.get(k)!r} -> {now.get(k)!r}" for k in keys)


def _finite_or_none(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


@dataclass(frozen=True)
class Scores:
    """The scores of one policy over a sweep (one entry of ``summary.json``'s ``policies``)."""

    sum_rate_mbps: float
    """Mean over runs of the time-averaged sum-rate R (problem P1)."""
    ci95_mbps: float | None
    """Half-width of its 95 % t interval over runs (None with one run)."""
    served_fraction: float | None
    """Mean over runs of served / demanded bits (None if nothing was demanded)."""
    load: float
    """Mean MAP load L_i(t)."""
    coverage: float
    """Mean share of the active UEs served by a MAP."""
    violations: int
    """Moves the environment had to change, over every run."""
    decision_ms: float
    """Mean wall time of one ``act`` call."""
    runs: int
    energy_per_map_kj: float
    """Mean over MAPs and runs of one MAP's propulsion energy over the episode (kJ)."""
    energy_per_map_ci95_kj: float | None
    """Half-width of the 95 % t interval over runs of the per-run mean over MAPs (None
    with one run)."""
    bits_per_joule: float | None
    """Mean over runs of the delivered bits (sum over slots of the sum-rate times the
    slot duration) per joule of propulsion energy of all MAPs (None if a run used none)."""
    bits_per_joule_ci95: float | None
    """Half-width of its 95 % t interval over runs (None with one run)."""
    decision_ms_p95: float
    """95th percentile of the ``act`` wall time."""
    solver_failures: int | None
    """Total of the planner's failure counts (None if it keeps none)."""
    sum_rate_std_mbps: float | None
    """Standard deviation over runs of the time-averaged sum-rate (None with one run)."""
    demand_mbps: float
    """Mean total demand per slot."""
    load_per_map: tuple[float, ...]
    """(M,) mean load of each MAP."""
    per_run_sum_rate_mbps: tuple[float, ...]
    """(runs,) time-averaged sum-rate of each run."""
    energy_by_map_kj: tuple[float, ...]
    """(M,) mean over runs of each MAP's propulsion energy over the episode (kJ)."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON form, keys in field order (tuples as lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out


def _score_policy(
    runs: list[dict[str, np.ndarray]],
    records: list[dict[str, Any]],
    config: ScenarioConfig,
    energy_model: RotaryWingConfig,
) -> tuple[Scores, dict[str, np.ndarray]]:
    energy_j = np.stack([run_energy_j(r, config, energy_model) for r in runs])  # (N, T, M)
    map_kj = energy_j.sum(axis=1) / J_PER_KJ  # (N, M)
    per_run_kj = map_kj.mean(axis=1)  # (N,)
    bits = np.array([r["sum_rate_bps"].sum() for r in runs]) * config.slot_duration_s  # (N,)
    total_j = energy_j.sum(axis=(1, 2))  # (N,)
    bits_per_j = bits / total_j if np.all(total_j > 0) else None
    rate = np.stack([r["sum_rate_bps"] for r in runs]) / BPS_PER_MBPS  # (N, T)
    demand = np.stack([r["total_demand_bps"] for r in runs]) / BPS_PER_MBPS
    load = np.stack([r["load"] for r in runs])  # (N, T, M)
    coverage = np.stack([r["coverage"] for r in runs])
    decision_ms = np.concatenate([r["decision_s"] for r in runs]) * MS_PER_S
    per_run = rate.mean(axis=1)
    served = [rec["served_fraction"] for rec in records if rec["served_fraction"] is not None]
    failures = [rec["failures"] for rec in records if rec.get("failures") is not None]
    scores = Scores(
        sum_rate_mbps=float(per_run.mean()),
        ci95_mbps=_finite_or_none(ci95_halfwidth(per_run)),
        served_fraction=float(np.mean(served)) if served else None,
        load=float(load.mean()),
        coverage=float(coverage.mean()),
        violations=int(sum(int(r["violations"].sum()) for r in runs)),
        decision_ms=float(decision_ms.mean()) if decision_ms.size else 0.0,
        runs=len(runs),
        energy_per_map_kj=float(per_run_kj.mean()),
        energy_per_map_ci95_kj=_finite_or_none(ci95_halfwidth(per_run_kj)),
        bits_per_joule=None if bits_per_j is None else float(bits_per_j.mean()),
        bits_per_joule_ci95=None
        if bits_per_j is None
        else _finite_or_none(ci95_halfwidth(bits_per_j)),
        decision_ms_p95=float(np.percentile(decision_ms, 95)) if decision_ms.size else 0.0,
        solver_failures=int(sum(failures)) if failures else None,
        sum_rate_std_mbps=float(per_run.std(ddof=1)) if len(runs) > 1 else None,
        demand_mbps=float(demand.mean()),
        load_per_map=tuple(load.mean(axis=(0, 1)).tolist()),
        per_run_sum_rate_mbps=tuple(per_run.tolist()),
        energy_by_map_kj=tuple(map_kj.mean(axis=0).tolist()),
    )
    slot_j = energy_j.sum(axis=2)  # (N, T): all MAPs together
    slots = {
        "sum_rate_mbps_mean": rate.mean(axis=0),
        "sum_rate_mbps_ci95": np.asarray(ci95_halfwidth(rate, axis=0)),
        "load_mean": load.mean(axis=(0, 2)),
        "coverage_mean": coverage.mean(axis=0),
        "energy_j_mean": slot_j.mean(axis=0),
        "energy_j_ci95": np.asarray(ci95_halfwidth(slot_j, axis=0)),
        # for the figures' bands and demand bound (not in per_slot.csv)
        "load_ci95": np.asarray(ci95_halfwidth(load.mean(axis=2), axis=0)),
        "coverage_ci95": np.asarray(ci95_halfwidth(coverage, axis=0)),
        "demand_mbps_mean": demand.mean(axis=0),
    }
    return scores, slots


@dataclass
class Summary:
    """Scores of a finished sweep (what ``summary.json`` and ``per_slot.csv`` hold)."""

    policies: dict[str, Scores]
    """Per policy string, as given: its scores."""
    per_slot: dict[str, dict[str, np.ndarray]]
    """Per policy: (T,) arrays ``sum_rate_mbps_mean``, ``sum_rate_mbps_ci95``, ``load_mean``,
    ``coverage_mean``, ``energy_j_mean``, ``energy_j_ci95`` (the columns of
    ``per_slot.csv``), and for the figures ``load_ci95``, ``coverage_ci95`` and
    ``demand_mbps_mean``."""
    config: ScenarioConfig
    seed: int
    steps: int
    runs: int
    out_dir: Path
    energy_model: RotaryWingConfig = field(default_factory=RotaryWingConfig)
    """The propulsion model the energy scores were computed with."""
    preset: str | None = None
    """Name of the ``ScenarioConfig.preset`` the config was built from (metadata only:
    ``config`` is the whole truth); None if not given."""
    files: dict[str, Path] = field(default_factory=dict)
    """Name -> path of every output written (summary, per_slot, figures)."""

    def to_dict(self) -> dict[str, Any]:
        """The content of ``summary.json``."""
        return {
            "policies": {p: s.to_dict() for p, s in self.policies.items()},
            "config": config_to_json(self.config),
            "preset": self.preset,
            "energy_model": energy_model_to_json(self.energy_model),
            "seed": self.seed,
            "steps": self.steps,
            "runs": self.runs,
        }

    def table(self) -> str:
        """A plain-text table of the scores, one row per policy."""
        head = (
            f"{'policy':<28} {'R [Mbps]':>10} {'±95%':>8} {'served':>7} {'load':>6} "
            f"{'cover':>6} {'kJ/MAP':>7} {'Mbit/J':>7} {'viol':>5} {'ms/slot':>8} "
            f"{'p95 ms':>8} {'fail':>5}"
        )
        lines = [head, "-" * len(head)]
        for name, s in self.policies.items():
            ci = "n/a" if s.ci95_mbps is None else f"{s.ci95_mbps:.1f}"
            served = "n/a" if s.served_fraction is None else f"{s.served_fraction:.3f}"
            fail = "-" if s.solver_failures is None else str(s.solver_failures)
            mbit_j = (
                "n/a" if s.bits_per_joule is None else f"{s.bits_per_joule / BITS_PER_MBIT:.2f}"
            )
            lines.append(
                f"{name:<28} {s.sum_rate_mbps:>10.1f} {ci:>8} {served:>7} {s.load:>6.3f} "
                f"{s.coverage:>6.3f} {s.energy_per_map_kj:>7.1f} {mbit_j:>7} "
                f"{s.violations:>5d} {s.decision_ms:>8.2f} {s.decision_ms_p95:>8.2f} {fail:>5}"
            )
        return "\n".join(lines)


def summarise(
    out_dir: str | os.PathLike,
    config: ScenarioConfig,
    policies: Iterable[str],
    runs: int,
    steps: int,
    seed: int,
    energy_model: RotaryWingConfig | None = None,
    preset: str | None = None,
) -> Summary:
    """Scores from the run files in ``out_dir`` (every (policy, run) must be there).

    Every file is validated first (see :func:`load_run`); one that fails raises
    :class:`StoredRunError`, a ``ValueError`` naming the file and the reason. The
    energy scores use ``energy_model`` (default ``RotaryWingConfig()``); ``preset`` is
    recorded as given.
    """
    out = as_path("out_dir", out_dir)
    validate("config", config, InstanceOf(ScenarioConfig))
    validate("energy_model", energy_model, Optional(InstanceOf(RotaryWingConfig)))
    validate("preset", preset, Optional(InstanceOf(str, "None or a preset name")))
    runs = validate("runs", runs, Integer(1))
    steps = validate("steps", steps, Integer(1))
    seed = validate("seed", seed, _SEED)
    if isinstance(policies, str) or not isinstance(policies, Iterable):
        raise invalid_type("policies", policies, "a list of policy strings")
    policies = list(policies)
    for i, policy in enumerate(policies):
        validate(f"policies[{i}]", policy, _POLICY)
    if not out.is_dir():
        raise invalid("out_dir", out_dir, "an existing sweep directory")
    energy_model = RotaryWingConfig() if energy_model is None else energy_model
    fingerprint = sweep_fingerprint(config, seed, steps)
    _check_manifest(out, config, seed, steps, fingerprint)
    for policy in policies:  # every run there before any is read (the first missing named)
        for r in range(runs):
            if not run_paths(out, policy, r)[1].is_file():
                raise invalid(
                    "runs", runs, f"at most the runs stored in {out} (no run {r} of {policy!r})"
                )
    scores: dict[str, Scores] = {}
    slots: dict[str, dict[str, np.ndarray]] = {}
    for policy in policies:
        stored = [
            read_run(out, policy, r, fingerprint=fingerprint, config=config, steps=steps)
            for r in range(runs)
        ]
        records, arrays = [rec for rec, _ in stored], [arr for _, arr in stored]
        scores[policy], slots[policy] = _score_policy(arrays, records, config, energy_model)
    return Summary(
        scores, slots, config, int(seed), int(steps), int(runs), out, energy_model, preset
    )


def _check_manifest(
    out: Path, config: ScenarioConfig, seed: int, steps: int, fingerprint: str
) -> None:
    """Refuse, naming the fields that differ, a config, seed or slot count other than those
    of the sweep whose ``sweep.json`` is in ``out`` (no manifest, or an unreadable one: the
    runs' own fingerprints decide)."""
    try:
        stored = loads_json((out / "sweep.json").read_text())
        if not isinstance(stored, dict) or stored.get("fingerprint") in (None, fingerprint):
            return
        # the config's fields by their own (dotted) names, as ScenarioConfig.replace takes them
        now = {**config_to_json(config), "seed": seed, "steps": steps}
        old = {
            **(stored.get("config") or {}),
            "seed": stored.get("seed"),
            "steps": stored.get("steps"),
        }
    except (OSError, ValueError, TypeError):
        return
    changes = [f"{k}={a!r} (stored: {b!r})" for k, a, b in _differences(now, old)]
    raise ValueError(
        f"{out} holds a sweep with another config, seed or steps: "
        + ("; ".join(changes[:5]) or "its fingerprint differs")
    )


def _differences(now: Any, old: Any, prefix: str = "") -> Iterable[tuple[str, Any, Any]]:
    """(dotted key, value now, value stored) of every leaf where two JSON trees differ."""
    if isinstance(now, dict) and isinstance(old, dict):
        for key in now:
            yield from _differences(now[key], old.get(key), f"{prefix}{key}.")
    elif now != old:
        yield prefix.rstrip("."), now, old


def write_outputs(
    summary: Summary, plots: bool = True, root: str | os.PathLike | None = None
) -> dict[str, Path]:
    """Write ``summary.json``, ``per_slot.csv`` and (``plots``) the figures; return the paths.

    Written through :mod:`mapopt.storage` with ``root`` (default ``summary.out_dir``) as
    the root: a link planted below it is refused, one at these names replaced, never
    followed."""
    validate("summary", summary, InstanceOf(Summary))
    plots = validate("plots", plots, Boolean())
    out = summary.out_dir
    root = out if root is None else as_path("root", root)
    files = {"summary": out / "summary.json", "per_slot": out / "per_slot.csv"}
    write_json(files["summary"], summary.to_dict(), root=root)
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(PER_SLOT_COLUMNS)
    for policy, cols in summary.per_slot.items():
        for t in range(summary.steps):
            writer.writerow([policy, t] + [repr(float(cols[c][t])) for c in PER_SLOT_COLUMNS[2:]])
    text = buf.getvalue()
    atomic_write(files["per_slot"], lambda f: f.write(text), binary=False, root=root)
    if plots:
        from evaluation import plots as figures

        tracks = {p: load_run(out, p, 0, config=summary.config) for p in summary.policies}
        files.update(figures.write_figures(summary, tracks, out, root=root))
    summary.files = files
    return files


# -- execution -----------------------------------------------------------------------------


def _execute(
    tasks: list[tuple],
    backend: str,
    jobs: int,
    address: str | None,
    on_result: Callable[[tuple[dict[str, Any], dict[str, np.ndarray]]], None],
) -> None:
    if not tasks:
        return
    if backend == "ray":
        _execute_ray(tasks, jobs, address, on_result)
    elif jobs == 1:
        for task in tasks:
            on_result(_task(*task))
    else:
        _execute_loky(tasks, jobs, on_result)


_THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
"""Environment variables that make the native thread pools of a fresh process single-threaded."""

PARENT_POLL_S = 0.5
"""How often a worker process checks that the process that started it is still alive."""


def _worker_init(parent_pid: int) -> None:
    """Initializer of every local worker process.

    A worker exits by itself when its parent dies (``kill -9`` included: nothing else
    would tell it, and an idle loky worker otherwise waits for work until its timeout): a
    daemon thread polls :func:`os.getppid`, which changes when the parent is gone and the
    worker is re-parented. Ctrl-C is left to the parent, which stops the workers itself
    (so that an interrupted sweep prints no traceback per worker). Native thread pools are
    limited to one thread (decision times are then those of one thread per planner).
    """
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="mapopt-parent-watch", daemon=True).start()


class _OneThread:
    """Native thread pools (BLAS, OpenMP, and torch's if it is loaded) limited to one thread
    while it is entered; the previous limits come back on exit.

    Every run is played under it, in this process, in a worker and on Ray alike, so that
    the decision times compare like with like whatever ``jobs`` and the machine's cores.
    Thread counts do not change the numbers of the planners here (they are measured equal
    across backends).
    """

    def __enter__(self) -> _OneThread:
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(limits=1)
        torch = sys.modules.get("torch")  # never imported here: only if a planner uses it
        self._torch_threads = None
        if torch is not None:
            self._torch_threads = torch.get_num_threads()
            torch.set_num_threads(1)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._torch_threads is not None:
            sys.modules["torch"].set_num_threads(self._torch_threads)
        self._limits.restore_original_limits()


DECISION_THREADS = 1
"""Native threads each planner's decisions are measured with (see :class:`_OneThread`)."""


@dataclass(frozen=True)
class SweepEstimate:
    """What a sweep will take, worked out before it starts (see :func:`estimate_sweep`)."""

    runs: int
    """(policy, run) pairs of the sweep."""
    cpu_s: float
    """CPU seconds of all its runs (``evaluation.cost.COST_MODEL``: a fit on 2 cores)."""
    wall_s: float
    """Wall seconds with :attr:`parallel` runs at once."""
    parallel: int
    memory_bytes: int
    """Peak memory of this process and its workers together, at most."""
    available_bytes: int | None
    """Memory the system has available now (None where it cannot tell)."""

    @property
    def fits(self) -> bool:
        return self.available_bytes is None or self.memory_bytes <= self.available_bytes

    def describe(self) -> str:
        """One line: runs, time and memory."""

        gib = 2.0**30
        have = (
            ""
            if self.available_bytes is None
            else f" ({self.available_bytes / gib:.1f} GiB available)"
        )
        return (
            f"{self.runs} runs: about {format_duration(self.cpu_s)} of CPU, "
            f"{format_duration(self.wall_s)} wall with {self.parallel} at once, "
            f"and up to {self.memory_bytes / gib:.1f} GiB of memory{have}"
        )


PROCESS_BYTES = 300 * 2**20
"""Memory of one Python process with the planners loaded (numpy, scipy, CasADi, torch)."""
ENV_BYTES_PER_LINK = 700
"""Working memory of one episode per UE and access point (M MAPs and the MBS), measured."""


RH_BYTES_PER_UE_MAP_STEP = 230_000
"""Receding horizon: memory of its NLP per UE, MAP and horizon step (3.4 MB per UE at
M = 3, H = 5: 0.34, 1.0 and 3.4 GB measured at K = 100, 300 and 1000)."""
CENTRALIZED_BYTES_PER_UE = 8_000
"""Centralized benchmark: clustering and path-search memory per UE (measured at K = 10^4)."""


def planner_bytes(policy: str, config: ScenarioConfig) -> int:
    """Working memory of one built and used planner of ``policy`` (a process keeps every
    policy's planner for the whole sweep); 0 for those whose memory does not grow with K."""
    spec = parse_policy(policy)
    k = config.mobility.max_ues or config.n_ues
    if spec.name == "receding-horizon":
        horizon = int(spec.options.get("horizon", 5))
        return RH_BYTES_PER_UE_MAP_STEP * k * config.n_maps * horizon
    if spec.name == "centralized":
        return CENTRALIZED_BYTES_PER_UE * k
    return 0


def run_bytes(config: ScenarioConfig, steps: int) -> int:
    """Bytes of one stored run's arrays (:data:`ARRAY_KEYS`) for ``steps`` slots."""
    k = config.mobility.max_ues or config.n_ues
    m = config.n_maps
    per_slot = 8 * 5 + 8 * m  # the (T,) series and load (T, M)
    per_position = 8 * 3 * m + (4 * 2 + 1) * k  # MAP positions, UE xy (float32) and mask
    return steps * per_slot + (steps + 1) * per_position


def estimate_sweep(
    config: ScenarioConfig,
    policies: list[str],
    runs: int,
    steps: int,
    jobs: int = 1,
    backend: str = "local",
) -> SweepEstimate:
    """Time and peak memory of a sweep (all its runs, as if none were done yet).

    Memory: each process running episodes holds :data:`PROCESS_BYTES`, the episode's
    working arrays (:data:`ENV_BYTES_PER_LINK` per UE and access point), its run twice
    (as collected and as stacked) and every policy's planner (:func:`planner_bytes`, the
    receding horizon's NLP above all); this process also holds, for the summary and the
    figures, the runs of one policy and the first run of every policy. Time: the cost
    model of ``mapopt reproduce`` (linear in M x K; large K costs more than it says).
    """

    k = config.mobility.max_ues or config.n_ues
    static = config.mobility.model == "static"
    stored = run_bytes(config, steps)
    tasks = runs * len(policies)
    in_process = jobs == 1 and backend == "local"
    parallel = 1 if in_process else max(1, min(tasks, cores() if jobs == -1 else jobs))
    # the environment's own estimate where it exceeds the per-link one: its M x M arrays
    # dominate at many MAPs (100 000 MAPs: 671 GiB, refused here, not inside run 0)
    links = ENV_BYTES_PER_LINK * (config.n_maps + 1) * k
    episode = max(links, env_bytes(config, 1)) + 2 * stored
    episode += sum(planner_bytes(p, config) for p in policies)
    driver = PROCESS_BYTES + (runs + len(policies)) * stored
    workers = episode if in_process else parallel * (PROCESS_BYTES + episode)
    speed = config.mobility.ue_speed_mps
    per_run = [COST_MODEL.run_cpu_s(p, config.n_maps, k, steps, speed, static) for p in policies]
    cpu = sum(per_run) * runs
    return SweepEstimate(
        runs=tasks,
        cpu_s=cpu,
        wall_s=cpu / parallel,
        parallel=parallel,
        memory_bytes=int(driver + workers),
        available_bytes=available_memory_bytes(),
    )


def check_fits(estimate: SweepEstimate) -> None:
    """Refuse (``ValueError``) a sweep whose estimated memory exceeds what is available."""
    if not estimate.fits:
        raise ValueError(
            f"this sweep does not fit in memory: {estimate.describe()}; use fewer MAPs, UEs, "
            "slots, runs or policies (the receding horizon's NLP grows with K), or fewer jobs"
        )


def _execute_loky(
    tasks: list[tuple],
    jobs: int,
    on_result: Callable[[tuple[dict[str, Any], dict[str, np.ndarray]]], None],
) -> None:
    """The tasks on a fresh pool of ``jobs`` loky worker processes (-1: one per core).

    One task per submission (a task is a whole episode: no batching), at most one per
    worker submitted at a time, and no idle timeout: a worker that is not needed waits
    (idle workers timing out while tasks were being given to the executor is what made
    joblib warn "A worker stopped while some jobs were given to the executor"). The pool
    is shut down before returning, and its workers killed on an error or Ctrl-C.
    """
    from concurrent.futures import FIRST_COMPLETED, wait

    from joblib.externals.loky import ProcessPoolExecutor

    workers = min(len(tasks), cores() if jobs == -1 else jobs)
    env = {name: "1" for name in _THREAD_VARIABLES}
    pool = ProcessPoolExecutor(
        max_workers=workers,
        timeout=None,
        initializer=_worker_init,
        initargs=(os.getpid(),),
        env=env,
    )
    clean = False
    try:
        queue = list(tasks)
        pending: set = set()
        while queue or pending:
            while queue and len(pending) < workers:  # none waits in the executor's queue
                pending.add(pool.submit(_task, *queue.pop(0)))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                on_result(future.result())
        clean = True
    finally:
        # on an error or Ctrl-C the workers are killed and the executor fails the queued
        # futures itself (cancelling them here first would make its manager thread raise)
        pool.shutdown(wait=True, kill_workers=not clean)


def cores() -> int:
    """CPU cores this process may run on (its affinity on Linux): what ``jobs=-1`` uses."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


RAY_WATCH_POLL_S = 0.5
"""How often the Ray watchdog notes the processes of the local Ray instance a sweep started."""

_RAY_WATCHDOG = r"""
import os, select, signal, sys, time

me, poll = os.getpid(), float(sys.argv[1])
roots = {int(p): s for p, s in (a.split(":") for a in sys.argv[2:])}


def table():
    # pid -> (parent pid, start time, state) from /proc/PID/stat (the name may hold spaces)
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat", "rb") as f:
                    rest = f.read().rsplit(b")", 1)[1].split()
            except (OSError, IndexError):
                continue
            out[int(name)] = (int(rest[1]), rest[19].decode(), rest[0].decode())
    return out


def tree(procs, known):
    # the known processes still alive (same start time: not a reused pid), and their children
    alive = {p: s for p, s in known.items() if p in procs and procs[p][1] == s}
    children = {}
    for pid, (ppid, _, _) in procs.items():
        children.setdefault(ppid, []).append(pid)
    stack = list(alive)
    while stack:
        for child in children.get(stack.pop(), ()):
            if child not in alive and child != me:
                alive[child] = procs[child][1]
                stack.append(child)
    return alive


signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's: it shuts Ray down
known = dict(roots)
while True:
    ready, _, _ = select.select([0], [], [], poll)
    if ready and not os.read(0, 4096):
        break  # the driver closed its end or died (kill -9 included)
    known = {**known, **tree(table(), known)}
for _ in range(3):  # what it started, and what those started meanwhile
    procs = table()
    left = {p: s for p, s in tree(procs, known).items() if procs[p][2] != "Z"}
    if not left:
        break
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    known = {**known, **left}
    time.sleep(0.2)
"""
"""Source of the Ray watchdog process (see :func:`_watch_ray`)."""


def _child_processes(parent: int) -> dict[int, str]:
    """pid -> start time of the running children of ``parent`` ({} where /proc is absent)."""
    out: dict[int, str] = {}
    try:
        names = os.listdir("/proc")
    except OSError:
        return out
    for name in names:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                rest = f.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(rest[1]) == parent and rest[0] != b"Z":
            out[int(name)] = rest[19].decode()
    return out


def _watch_ray(before: dict[int, str]) -> Any:
    """Start the watchdog of the local Ray instance this process just started (Linux).

    Ray's node processes are children of the driver, and its dashboard and runtime-env
    agents and workers are children of the raylet; after a ``kill -9`` of the driver the
    agents live on for a minute or two. The watchdog (a process of its own session, so
    that a signal to the terminal's group reaches it no earlier than the driver) holds the
    read end of a pipe: when the driver closes it or dies, it kills, by pid and start time,
    the driver's children that ``ray.init`` started (those not in ``before``) and every
    process below them it has seen. Returns the process (its stdin is the pipe), or None
    where there is no /proc.
    """
    import subprocess

    roots = {p: t for p, t in _child_processes(os.getpid()).items() if p not in before}
    if not roots or not os.path.isdir("/proc"):
        return None
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            _RAY_WATCHDOG,
            str(RAY_WATCH_POLL_S),
            *(f"{p}:{t}" for p, t in roots.items()),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        start_new_session=True,
    )


def _stop_watch(watchdog: Any) -> None:
    """Let the watchdog finish (it kills what ``ray.shutdown`` left) and reap it."""
    if watchdog is None:
        return
    import subprocess

    watchdog.stdin.close()
    try:
        watchdog.wait(timeout=10)
    except subprocess.TimeoutExpired:
        watchdog.kill()
        watchdog.wait()


def _execute_ray(
    tasks: list[tuple],
    jobs: int,
    address: str | None,
    on_result: Callable[[tuple[dict[str, Any], dict[str, np.ndarray]]], None],
) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the ray package (pip install ray)") from None
    started, watchdog = False, None
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is not None:
            kwargs["address"] = address
        elif jobs >= 1:
            kwargs["num_cpus"] = jobs
        before = _child_processes(os.getpid())
        try:
            ray.init(**kwargs)
        except Exception as err:  # unreachable cluster, bad address, ...
            text = " ".join(str(err).split())
            raise ValueError(f"cannot start or reach Ray ({type(err).__name__}: {text})") from None
        started = True
        if address is None:  # a local instance: its processes end with this one
            watchdog = _watch_ray(before)
    remote = ray.remote(num_cpus=1, max_retries=0)(_task_in)
    cwd = os.getcwd()
    limit = len(tasks) if jobs < 1 else jobs
    queue = list(tasks)
    in_flight: list[Any] = []
    try:
        while queue or in_flight:
            while queue and len(in_flight) < limit:
                in_flight.append(remote.remote(cwd, *queue.pop(0)))
            ready, in_flight = ray.wait(in_flight, num_returns=1)
            try:
                result = ray.get(ready[0])
            except PolicyError as err:  # Ray's task error is also an instance of the cause
                raise PlannerRunError(_ray_cause(err)) from None
            except ray.exceptions.RayError as err:  # a worker that died, a lost object, ...
                text = " ".join(_ray_cause(err).split())
                raise PlannerRunError(f"a Ray task failed: {type(err).__name__}: {text}") from None
            on_result(result)
    finally:
        try:
            for ref in in_flight:
                ray.cancel(ref, force=True)
        finally:
            if started:
                try:
                    ray.shutdown()
                finally:
                    _stop_watch(watchdog)


def _ray_cause(err: BaseException) -> str:
    cause = getattr(err, "cause", None)
    if isinstance(cause, BaseException):
        return str(cause)
    return str(err).strip().splitlines()[-1]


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
) -> Summary:
    """Run every policy on ``runs`` common seeded realisations of ``steps`` slots; score them.

    Finished runs already in ``out_dir`` (from an interrupted sweep with the
    same config, seed and steps) are kept, not run again, if they pass
    validation; one that fails (damaged, truncated, impossible numbers, an
    older layout) is named on stderr and computed again. ``jobs``: runs at
    once (1: in this process; -1: all cores, or no cap on Ray). Writes the
    outputs (see the module docstring) and returns the :class:`Summary`.
    ``energy_model`` (default ``RotaryWingConfig()``) scores the propulsion energy;
    ``preset``, the name of the ``ScenarioConfig.preset`` that ``config`` was built
    from, is recorded in ``sweep.json`` and ``summary.json`` (metadata: the runs are
    keyed on ``config`` alone). ``write_root`` (default ``out_dir``): a directory holding
    ``out_dir`` from which every write (the lock included) walks without following a link,
    so a link planted at or below ``out_dir`` while the sweep runs is refused, not followed.

    One sweep at a time writes to ``out_dir``: it holds the lock
    ``out_dir/.lock`` until it returns (the system drops it if the process
    dies), and a second sweep on the same directory raises
    :class:`~evaluation.store.DirectoryBusy` (a ``ValueError`` naming the
    directory and the holder's pid) instead of waiting.

    Raises ``ValueError`` (a :class:`~evaluation.policies.PolicyError` for
    policies) on bad arguments, on a planner that cannot be built or fails,
    and on an ``out_dir`` that holds another sweep's runs or is in use.
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    validate("energy_model", energy_model, Optional(InstanceOf(RotaryWingConfig)))
    energy_model = RotaryWingConfig() if energy_model is None else energy_model
    preset = validate("preset", preset, Optional(InstanceOf(str, "None or a preset name")))
    runs = validate("runs", runs, Integer(1))
    steps = validate("steps", steps, Integer(1))
    seed = validate("seed", seed, Integer(0))
    validate("backend", backend, Options(BACKENDS))
    jobs = validate("jobs", jobs, AnyOf(Integer(1), Options((-1,))))
    if address is not None and backend != "ray":
        raise invalid("address", address, "None unless backend is 'ray'")
    names = [s.text for s in parse_policies(policies)]
    check_fits(estimate_sweep(config, names, runs, steps, jobs, backend))
    sweep = uuid.uuid4().hex
    # fail fast, before any run; in this process the runs reuse them
    identities = {name: planner_identity(_planner(name, sweep)) for name in names}
    out = as_path("out_dir", out_dir)
    root = out if write_root is None else as_path("write_root", write_root)
    make_directory(out, root=root)  # out_dir below write_root, no link between them
    with DirectoryLock(out, root=root):  # one writer per directory, from here on
        fingerprint = sweep_fingerprint(config, seed, steps)
        manifest = out / "sweep.json"
        if manifest.is_file():
            try:
                previous = loads_json(manifest.read_text()).get("fingerprint")
            except (OSError, ValueError, AttributeError):  # unreadable, or not an object
                previous = None
            if previous is not None and previous != fingerprint:
                raise ValueError(
                    f"{out} holds a sweep with another config, seed or steps; "
                    "use a fresh output directory"
                )
        for name in names:  # a link planted at runs/ or runs/<slug> is refused before any run
            make_directory(out / "runs" / policy_slug(name), root=root)
        write_json(
            manifest,
            {
                "fingerprint": fingerprint,
                "config": config_to_json(config),
                "preset": preset,
                "seed": seed,
                "steps": steps,
            },
            root=root,
        )
        # run-major order: an interrupted sweep holds every policy for its first runs
        all_tasks = [(r, p) for r in range(runs) for p in names]
        pending = [
            (config, p, r, seed, steps, fingerprint, sweep)
            for r, p in all_tasks
            if not _is_done(out, p, r, fingerprint, config, steps, identities[p])
        ]
        from tqdm.auto import tqdm

        bar = tqdm(
            total=len(all_tasks),
            initial=len(all_tasks) - len(pending),
            desc="runs",
            unit="run",
            disable=not progress,
            file=sys.stderr,
            dynamic_ncols=True,
        )
        try:

            def done(result: tuple[dict[str, Any], dict[str, np.ndarray]]) -> None:
                record, arrays = result
                save_run(out, record, arrays, root)
                bar.set_postfix_str(f"{record['policy']} #{record['run']}", refresh=False)
                bar.update(1)

            _execute(pending, backend, jobs, address, done)
        finally:
            bar.close()
            _built["sweep"], _built["planners"] = None, {}  # free this process's planners
        summary = summarise(out, config, names, runs, steps, seed, energy_model, preset)
        write_outputs(summary, plots=plots, root=root)
        return summary


__all__ = [
    "BACKENDS",
    "PER_SLOT_COLUMNS",
    "SUMMARY_KEYS",
    "PlannerRunError",
    "Scores",
    "Summary",
    "energy_model_to_json",
    "planner_identity",
    "planner_seed",
    "run_energy_j",
    "run_episode",
    "run_sweep",
    "scenario_seed",
    "summarise",
    "write_outputs",
]
