"""The comparison harness: every planner on the same seeded realisations, scored alike.

:func:`run_sweep` drives each policy through ``runs`` seeded episodes of
``steps`` slots. Run ``r`` uses the scenario seed :func:`scenario_seed`
``(seed, r)`` for every policy (common random numbers: the MAP deployment,
the UE trajectories, the demands and the channel draws depend on that seed
alone, see :class:`mapopt.env.VectorEnv`), and the planner's generator is
seeded separately by :func:`planner_seed` ``(seed, r)``.

Each finished (policy, run) is written at once, atomically (temporary file,
then :func:`os.replace`), to ``DIR/runs/<policy-slug>/run_NNNNN.npz`` with
its record ``run_NNNNN.json`` beside it; the record is written last and marks
the run done. A sweep that is interrupted and started again with the same
arguments computes only the missing runs, and its final numbers equal those of
an uninterrupted sweep. The summary is always computed from the files. Runs
are keyed on the config, the seed, the slot count and the policy string (a
directory that holds another config's runs is refused); after changing a
planner's code or weights, use a fresh directory.

Runs execute in this process (``jobs=1``), in joblib's loky worker processes
(``jobs > 1``, or ``-1`` for all cores), or as Ray tasks (``backend="ray"``,
on the cluster at ``address`` or on a local instance); the numbers are the
same in every case, only the decision times differ. Each process builds a
policy's planner once per sweep and reuses it for all its runs: every run
starts with ``planner.reset``, which must forget the previous episode.
Every episode is one :func:`mapopt.planning.rollout`.

Outputs in ``DIR``: ``summary.json``, ``per_slot.csv`` and the figures of
:mod:`evaluation.plots` (``sum_rate.png``, ``load.png``, ``trajectories.png``).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import sys
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from evaluation._io import atomic_write
from evaluation.policies import PolicyError, parse_policies, parse_policy
from mapopt.config import ScenarioConfig
from mapopt.planning import Planner, Rollout, rollout
from mapopt.units import BPS_PER_MBPS, MS_PER_S
from mapopt.validation import AnyOf, InstanceOf, Integer, Options, invalid, validate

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
)
"""Keys every entry of ``summary.json``'s ``policies`` has (more follow them)."""
PER_SLOT_COLUMNS = (
    "policy",
    "t",
    "sum_rate_mbps_mean",
    "sum_rate_mbps_ci95",
    "load_mean",
    "coverage_mean",
)


class PlannerRunError(PolicyError):
    """A planner failed (raised, or returned malformed moves) during a run."""


# -- seeds -------------------------------------------------------------------------------


def scenario_seed(seed: int, run: int) -> int:
    """Scenario seed of run ``run`` of a sweep seeded ``seed``: the same for every policy.

    >>> scenario_seed(0, 3) == scenario_seed(0, 3) != scenario_seed(0, 4)
    True
    """
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(run), 0))
    return int(ss.generate_state(1, np.uint64)[0])


def planner_seed(seed: int, run: int) -> int:
    """Seed of the planner's generator in run ``run``: independent of the scenario's."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(run), 1))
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
    return rollout(planner, config, int(scenario_seed), steps, planner_seed=int(planner_seed))


# -- one task: (policy, run) ---------------------------------------------------------------

_ARRAY_KEYS = (  # the fields of a Rollout kept in a run's .npz
    "sum_rate_bps",
    "total_demand_bps",
    "load",
    "coverage",
    "violations",
    "decision_s",
    "map_positions_m",
    "ue_xy_m",
    "ue_mask",
)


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
        out = run_episode(planner, config, s_seed, p_seed, steps)
    except Exception as err:
        text = " ".join(str(err).split()) or type(err).__name__
        raise PlannerRunError(
            f"policy {policy!r} failed in run {run}: {type(err).__name__}: {text}"
        ) from None
    wall = time.perf_counter() - wall
    arrays = {key: getattr(out, key) for key in _ARRAY_KEYS}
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
    }
    return record, arrays


def _task_in(cwd: str, *task: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """:func:`_task` in the driver's working directory (a Ray worker starts elsewhere), so
    that relative paths in policy options mean the same as in this process."""
    if os.path.isdir(cwd):
        os.chdir(cwd)
    return _task(*task)


# -- files ---------------------------------------------------------------------------------


def policy_slug(policy: str) -> str:
    """File-system name of a policy string: readable, and unique through a short hash.

    >>> policy_slug("centralized:tau=10")
    'centralized_tau-10-...'
    """
    readable = re.sub(r"[^A-Za-z0-9.-]+", "_", policy.replace("=", "-")).strip("_") or "policy"
    digest = hashlib.sha1(policy.encode()).hexdigest()[:8]
    return f"{readable[:60]}-{digest}"


def run_paths(out_dir: str | os.PathLike, policy: str, run: int) -> tuple[Path, Path]:
    """(npz, json) paths of one (policy, run) of the sweep in ``out_dir``."""
    base = Path(out_dir) / "runs" / policy_slug(policy) / f"run_{run:05d}"
    return base.with_suffix(".npz"), base.with_suffix(".json")


def _write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2, default=_json_default)
    atomic_write(path, lambda f: f.write(text + "\n"), binary=False)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _save_run(out_dir: Path, record: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    npz, js = run_paths(out_dir, record["policy"], record["run"])
    atomic_write(npz, lambda f: np.savez_compressed(f, **arrays))
    _write_json(js, record)  # last: its presence marks the run done


def load_run(out_dir: str | os.PathLike, policy: str, run: int) -> dict[str, np.ndarray]:
    """The per-slot arrays of one finished (policy, run), named as the fields of
    :class:`~mapopt.planning.Rollout`."""
    npz, _ = run_paths(out_dir, policy, run)
    with np.load(npz) as data:
        return {key: data[key] for key in data.files}


def load_record(out_dir: str | os.PathLike, policy: str, run: int) -> dict[str, Any]:
    """The JSON record of one finished (policy, run)."""
    _, js = run_paths(out_dir, policy, run)
    return json.loads(js.read_text())


def _is_done(out_dir: Path, policy: str, run: int, fingerprint: str) -> bool:
    npz, js = run_paths(out_dir, policy, run)
    if not (npz.is_file() and js.is_file()):
        return False
    try:
        record = json.loads(js.read_text())
        with np.load(npz) as data:
            complete = all(key in data.files for key in _ARRAY_KEYS)
    except (OSError, ValueError, EOFError):  # torn or corrupt: compute it again
        return False
    if record.get("fingerprint") != fingerprint or record.get("policy") != policy:
        raise ValueError(f"{js} belongs to another sweep; use a fresh output directory")
    return complete


def sweep_fingerprint(config: ScenarioConfig, seed: int, steps: int) -> str:
    """What makes two sweeps' runs interchangeable: the config, the seed and the slot count."""
    text = json.dumps(
        {"config": config.to_dict(), "seed": int(seed), "steps": int(steps)},
        sort_keys=True,
        default=_json_default,
    )
    return hashlib.sha256(text.encode()).hexdigest()


# -- scores --------------------------------------------------------------------------------


def ci95_halfwidth(samples: np.ndarray, axis: int = 0) -> np.ndarray | float:
    """Half-width of the 95 % t confidence interval of the mean (NaN with fewer than 2)."""
    from scipy import stats

    x = np.asarray(samples, dtype=float)
    n = x.shape[axis]
    if n < 2:
        shape = np.delete(np.asarray(x.shape), axis)
        return float("nan") if shape.size == 0 else np.full(tuple(shape), np.nan)
    half = stats.t.ppf(0.975, n - 1) * x.std(axis=axis, ddof=1) / math.sqrt(n)
    return float(half) if np.ndim(half) == 0 else half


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

    def to_dict(self) -> dict[str, Any]:
        """The JSON form, keys in field order (tuples as lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out


def _score_policy(
    runs: list[dict[str, np.ndarray]], records: list[dict[str, Any]]
) -> tuple[Scores, dict[str, np.ndarray]]:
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
        decision_ms_p95=float(np.percentile(decision_ms, 95)) if decision_ms.size else 0.0,
        solver_failures=int(sum(failures)) if failures else None,
        sum_rate_std_mbps=float(per_run.std(ddof=1)) if len(runs) > 1 else None,
        demand_mbps=float(demand.mean()),
        load_per_map=tuple(load.mean(axis=(0, 1)).tolist()),
        per_run_sum_rate_mbps=tuple(per_run.tolist()),
    )
    slots = {
        "sum_rate_mbps_mean": rate.mean(axis=0),
        "sum_rate_mbps_ci95": np.asarray(ci95_halfwidth(rate, axis=0)),
        "load_mean": load.mean(axis=(0, 2)),
        "coverage_mean": coverage.mean(axis=0),
    }
    return scores, slots


@dataclass
class Summary:
    """Scores of a finished sweep (what ``summary.json`` and ``per_slot.csv`` hold)."""

    policies: dict[str, Scores]
    """Per policy string, as given: its scores."""
    per_slot: dict[str, dict[str, np.ndarray]]
    """Per policy: (T,) arrays ``sum_rate_mbps_mean``, ``sum_rate_mbps_ci95``, ``load_mean``,
    ``coverage_mean``."""
    config: ScenarioConfig
    seed: int
    steps: int
    runs: int
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)
    """Name -> path of every output written (summary, per_slot, figures)."""

    def to_dict(self) -> dict[str, Any]:
        """The content of ``summary.json``."""
        return {
            "policies": {p: s.to_dict() for p, s in self.policies.items()},
            "config": self.config.to_dict(),
            "seed": self.seed,
            "steps": self.steps,
            "runs": self.runs,
        }

    def table(self) -> str:
        """A plain-text table of the scores, one row per policy."""
        head = (
            f"{'policy':<28} {'R [Mbps]':>10} {'±95%':>8} {'served':>7} {'load':>6} "
            f"{'cover':>6} {'viol':>5} {'ms/slot':>8} {'p95 ms':>8} {'fail':>5}"
        )
        lines = [head, "-" * len(head)]
        for name, s in self.policies.items():
            ci = "n/a" if s.ci95_mbps is None else f"{s.ci95_mbps:.1f}"
            served = "n/a" if s.served_fraction is None else f"{s.served_fraction:.3f}"
            fail = "-" if s.solver_failures is None else str(s.solver_failures)
            lines.append(
                f"{name:<28} {s.sum_rate_mbps:>10.1f} {ci:>8} {served:>7} {s.load:>6.3f} "
                f"{s.coverage:>6.3f} {s.violations:>5d} {s.decision_ms:>8.2f} "
                f"{s.decision_ms_p95:>8.2f} {fail:>5}"
            )
        return "\n".join(lines)


def summarise(
    out_dir: str | os.PathLike,
    config: ScenarioConfig,
    policies: Iterable[str],
    runs: int,
    steps: int,
    seed: int,
) -> Summary:
    """Scores from the run files in ``out_dir`` (every (policy, run) must be there)."""
    out = Path(out_dir)
    scores: dict[str, Scores] = {}
    slots: dict[str, dict[str, np.ndarray]] = {}
    for policy in policies:
        arrays = [load_run(out, policy, r) for r in range(runs)]
        records = [load_record(out, policy, r) for r in range(runs)]
        scores[policy], slots[policy] = _score_policy(arrays, records)
    return Summary(scores, slots, config, int(seed), int(steps), int(runs), out)


def write_outputs(summary: Summary, plots: bool = True) -> dict[str, Path]:
    """Write ``summary.json``, ``per_slot.csv`` and (``plots``) the figures; return the paths."""
    out = summary.out_dir
    files = {"summary": out / "summary.json", "per_slot": out / "per_slot.csv"}
    _write_json(files["summary"], summary.to_dict())
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(PER_SLOT_COLUMNS)
    for policy, cols in summary.per_slot.items():
        for t in range(summary.steps):
            writer.writerow([policy, t] + [repr(float(cols[c][t])) for c in PER_SLOT_COLUMNS[2:]])
    text = buf.getvalue()
    atomic_write(files["per_slot"], lambda f: f.write(text), binary=False)
    if plots:
        from evaluation import plots as figures

        tracks = {p: load_run(out, p, 0) for p in summary.policies}
        files.update(figures.write_figures(summary, tracks, out))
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
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered")
        for result in parallel(delayed(_task)(*task) for task in tasks):
            on_result(result)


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
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is not None:
            kwargs["address"] = address
        elif jobs >= 1:
            kwargs["num_cpus"] = jobs
        try:
            ray.init(**kwargs)
        except Exception as err:  # unreachable cluster, bad address, ...
            text = " ".join(str(err).split())
            raise ValueError(f"cannot start or reach Ray ({type(err).__name__}: {text})") from None
        started = True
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
        for ref in in_flight:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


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
) -> Summary:
    """Run every policy on ``runs`` common seeded realisations of ``steps`` slots; score them.

    Finished runs already in ``out_dir`` (from an interrupted sweep with the
    same config, seed and steps) are kept, not run again. ``jobs``: runs at
    once (1: in this process; -1: all cores, or no cap on Ray). Writes the
    outputs (see the module docstring) and returns the :class:`Summary`.

    Raises ``ValueError`` (a :class:`~evaluation.policies.PolicyError` for
    policies) on bad arguments, on a planner that cannot be built or fails,
    and on an ``out_dir`` that holds another sweep's runs.
    """
    validate("config", config, InstanceOf(ScenarioConfig))
    runs = validate("runs", runs, Integer(1))
    steps = validate("steps", steps, Integer(1))
    seed = validate("seed", seed, Integer(0))
    validate("backend", backend, Options(BACKENDS))
    jobs = validate("jobs", jobs, AnyOf(Integer(1), Options((-1,))))
    if address is not None and backend != "ray":
        raise invalid("address", address, "None unless backend is 'ray'")
    names = [s.text for s in parse_policies(policies)]
    sweep = uuid.uuid4().hex
    for name in names:  # fail fast, before any run; in this process the runs reuse them
        _planner(name, sweep)
    out = Path(out_dir)
    fingerprint = sweep_fingerprint(config, seed, steps)
    manifest = out / "sweep.json"
    if manifest.is_file():
        try:
            previous = json.loads(manifest.read_text()).get("fingerprint")
        except (OSError, ValueError):
            previous = None
        if previous is not None and previous != fingerprint:
            raise ValueError(
                f"{out} holds a sweep with another config, seed or steps; "
                "use a fresh output directory"
            )
    out.mkdir(parents=True, exist_ok=True)
    _write_json(
        manifest,
        {"fingerprint": fingerprint, "config": config.to_dict(), "seed": seed, "steps": steps},
    )
    # run-major order: an interrupted sweep holds every policy for its first runs
    all_tasks = [(r, p) for r in range(runs) for p in names]
    pending = [
        (config, p, r, seed, steps, fingerprint, sweep)
        for r, p in all_tasks
        if not _is_done(out, p, r, fingerprint)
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
            _save_run(out, record, arrays)
            bar.set_postfix_str(f"{record['policy']} #{record['run']}", refresh=False)
            bar.update(1)

        _execute(pending, backend, jobs, address, done)
    finally:
        bar.close()
        _built["sweep"], _built["planners"] = None, {}  # free this process's planners
    summary = summarise(out, config, names, runs, steps, seed)
    write_outputs(summary, plots=plots)
    return summary


__all__ = [
    "BACKENDS",
    "PER_SLOT_COLUMNS",
    "SUMMARY_KEYS",
    "PlannerRunError",
    "Scores",
    "Summary",
    "ci95_halfwidth",
    "load_record",
    "load_run",
    "planner_seed",
    "policy_slug",
    "run_episode",
    "run_paths",
    "run_sweep",
    "scenario_seed",
    "summarise",
    "sweep_fingerprint",
    "write_outputs",
]
