"""``mapopt reproduce``: the figures of the paper's Section IV, and more, from one command.

Every experiment is a :func:`evaluation.harness.run_sweep` in its own
directory ``DIR/sweeps/<name>`` (so an interrupted reproduction resumes where
it stopped, and a later one with the same sizes reuses the finished runs), on
the harness's common random numbers: run ``r`` of an experiment has the same
MAP deployment, UE trajectories, demands and channel draws for every planner.

Figures (``--figures``, each a PNG with the CSV behind it in ``DIR/figures``):

* ``1``: learning convergence, per-agent training reward r_i and Gompertz
  delta_i of DA-PPO against SA-PPO, from two training ``metrics.csv`` files
  (default: the shipped curves in ``learned/checkpoints``; the paper's
  ``fig:reward2``);
* ``2``: instantaneous sum-rate R(t), static and moving UEs, the centralized
  benchmark with tau_c = 200 against DA-PPO (``fig:static_200``);
* ``3``: R(t) over a long episode of moving UEs with tau_c = 1 and 200 and
  DA-PPO, and the MAP load L(t) (``fig:moving_1000``);
* ``4``: the time-averaged sum-rate against tau_c in :data:`TAU_VALUES` for the
  centralized benchmark, DA-PPO as a horizontal line with its 95 % CI
  (``fig:hist``);
* ``extra``: a table of every planner (sum-rate with 95 % CI, served
  fraction, compute per decision) on the long moving experiment, and a
  generalisation grid (M, K, UE speed) of DA-PPO against hover and the
  centralized benchmark with tau_c = 1, without re-training.

Beyond the paper, figures 2-4 also show the receding-horizon optimizer and the
demand bound (the total demand of the active UEs, which no planner can exceed).

``DIR/results.md`` describes each figure, its CSV, the command and seed that
produced it, and the table; ``DIR/reproduce.json`` holds the settings and the
wall time of each experiment. Its links are relative (``figures/...``), so a full
run's output becomes the project's document with
``cp DIR/results.md docs/results.md && cp -r DIR/figures docs/figures``.

Sizes: the defaults are the paper's (50 deployments, 1000 slots; figure 2 over
300 slots; the grid 20 deployments of 300 slots per cell), about two CPU-hours
on the development machine (an estimate is printed first, and ``--estimate``
prints only that); :func:`quick_settings` (``--quick``) is a smoke test of
every figure in under a minute on 2 cores.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import io
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation._io import atomic_write
from evaluation.harness import Summary, load_run, run_paths, run_sweep
from evaluation.policies import PolicyError, parse_policies, parse_policy
from mapopt.config import ScenarioConfig

FIGURE_KEYS = ("1", "2", "3", "4", "extra")
"""What ``--figures`` may name."""
TAU_VALUES = (1, 10, 50, 200, 1000)
"""The clustering periods tau_c of figure 4 (and of the table)."""
DEFAULT_DA_POLICY = "da-ppo:greedy=false"
"""DA-PPO as drawn: the shipped checkpoint, sampling its stochastic policy (the policy PPO
trained). Argmax actions are as good in most deployments but stall in a few (two MAPs
that mirror each other with nothing to break the tie), which lowers their mean and widens
its CI; the table has both modes, and ``docs/results.md`` the numbers."""
DEFAULT_SA_POLICY = "sa-ppo:greedy=false"
DEFAULT_RH_POLICY = "receding-horizon"
CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "learned" / "checkpoints"
DEFAULT_DA_METRICS = CHECKPOINT_DIR / "da-ppo-metrics.csv"
DEFAULT_SA_METRICS = CHECKPOINT_DIR / "sa-ppo-metrics.csv"
SMOOTHING_WINDOW = 5
"""Moving-average window (training updates) of figure 1."""


# -- settings ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Settings:
    """Sizes and choices of one reproduction (the defaults are the paper's sizes)."""

    runs: int = 50
    """Seeded deployments per planner in figures 2-4 and the table (paper: 50)."""
    steps: int = 1000
    """Slots of the long moving experiment (figures 3, 4, the table; paper: t in [0, 1000])."""
    fig2_steps: int = 300
    """Slots of figure 2's static and moving experiments."""
    grid_runs: int = 20
    grid_steps: int = 300
    grid_maps: tuple[int, ...] = (2, 4, 6)
    grid_ues: tuple[int, ...] = (10, 50, 100)
    grid_speeds: tuple[float, ...] = (0.8, 3.0)
    seed: int = 0
    jobs: int = -1
    """Runs at once (joblib processes; -1: all cores; 1: in this process)."""
    figures: tuple[str, ...] = FIGURE_KEYS
    da_policy: str = DEFAULT_DA_POLICY
    sa_policy: str = DEFAULT_SA_POLICY
    rh_policy: str = DEFAULT_RH_POLICY
    da_metrics: str = str(DEFAULT_DA_METRICS)
    sa_metrics: str = str(DEFAULT_SA_METRICS)
    quick: bool = False
    """Marks a smoke-test run (the sizes are then those of :func:`quick_settings`)."""

    def __post_init__(self) -> None:
        for name in ("runs", "steps", "fig2_steps", "grid_runs", "grid_steps"):
            _check_int(name, getattr(self, name), 1)
        _check_int("seed", self.seed, 0)
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs == 0:
            raise ValueError(f"jobs={self.jobs!r} is invalid: must be an integer >= 1, or -1")
        if self.jobs < -1:
            raise ValueError(f"jobs={self.jobs!r} is invalid: must be an integer >= 1, or -1")
        for name in ("grid_maps", "grid_ues"):
            values = getattr(self, name)
            if not values:
                raise ValueError(f"{name} must not be empty")
            for v in values:
                _check_int(name, v, 1)
        if not self.grid_speeds or any(
            not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0
            for v in self.grid_speeds
        ):
            raise ValueError(f"grid_speeds={self.grid_speeds!r} must be finite numbers >= 0")
        object.__setattr__(self, "figures", parse_figures(self.figures))

    def replace(self, **changes: Any) -> Settings:
        return dataclasses.replace(self, **changes)


def quick_settings(**changes: Any) -> Settings:
    """The ``--quick`` sizes: a smoke test of every figure in a few minutes on 2 cores."""
    base = Settings(
        runs=2,
        steps=60,
        fig2_steps=60,
        grid_runs=2,
        grid_steps=30,
        grid_maps=(2, 4),
        grid_ues=(10, 50),
        grid_speeds=(3.0,),
        quick=True,
    )
    return base.replace(**changes)


def _check_int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name}={value!r} is invalid: must be an integer >= {lo}")
    return int(value)


def parse_figures(figures: str | Iterable[str]) -> tuple[str, ...]:
    """The figure keys of ``"1,2,extra"`` (or a sequence of keys), in :data:`FIGURE_KEYS` order.

    >>> parse_figures("extra, 2")
    ('2', 'extra')
    >>> parse_figures("5")
    Traceback (most recent call last):
    ...
    ValueError: unknown figure '5' (known: 1, 2, 3, 4, extra)
    """
    items = figures.split(",") if isinstance(figures, str) else list(figures)
    keys = [str(item).strip().lower() for item in items]
    if not keys or any(not k for k in keys):
        raise ValueError(f"empty item in figure list {figures!r}")
    for key in keys:
        if key not in FIGURE_KEYS:
            raise ValueError(f"unknown figure {key!r} (known: {', '.join(FIGURE_KEYS)})")
    if len(set(keys)) != len(keys):
        raise ValueError(f"a figure is named twice in {figures!r}")
    return tuple(k for k in FIGURE_KEYS if k in keys)


# -- experiments -------------------------------------------------------------------------


def scenario_config(
    scenario: str, steps: int, maps: int = 3, ues: int = 25, speed_mps: float = 0.8
) -> ScenarioConfig:
    """The config ``mapopt compare --scenario S --maps M --ues K --ue-speed-mps V --steps T``
    uses (area 200 m, full band), so that its sweeps and ours are interchangeable."""
    return ScenarioConfig().replace(
        n_maps=maps,
        n_ues=ues,
        area_size_m=200.0,
        episode_length_slots=steps,
        **{
            "mobility.model": "group_random_waypoint" if scenario == "moving" else "static",
            "mobility.ue_speed_mps": float(speed_mps),
            "link.bandwidth_mode": "full",
        },
    )


@dataclass(frozen=True)
class Experiment:
    """One sweep: a scenario, the planners run on it, its sizes and its directory name."""

    name: str
    """Directory under ``DIR/sweeps``."""
    scenario: str
    """``static`` or ``moving``."""
    maps: int
    ues: int
    speed_mps: float
    policies: tuple[str, ...]
    runs: int
    steps: int
    seed: int

    @property
    def config(self) -> ScenarioConfig:
        return scenario_config(self.scenario, self.steps, self.maps, self.ues, self.speed_mps)

    def compare_command(self, out_dir: str | os.PathLike) -> str:
        """The ``mapopt compare`` command that runs (and resumes) the same sweep."""
        argv = [
            "mapopt",
            "compare",
            "--scenario",
            self.scenario,
            "--maps",
            str(self.maps),
            "--ues",
            str(self.ues),
            "--ue-speed-mps",
            f"{self.speed_mps:g}",
            "--runs",
            str(self.runs),
            "--steps",
            str(self.steps),
            "--seed",
            str(self.seed),
            "--policies",
            ",".join(self.policies),
            "--out",
            str(Path(out_dir) / "sweeps" / self.name),
            "--no-plots",
        ]
        return shlex.join(argv)


def _greedy_twin(policy: str) -> str | None:
    """The other execution mode (argmax / sampled) of a learned policy string, else None.

    >>> _greedy_twin("da-ppo"), _greedy_twin("sa-ppo:greedy=false"), _greedy_twin("hover")
    ('da-ppo:greedy=false', 'sa-ppo', None)
    """
    spec = parse_policy(policy)
    if spec.name not in ("da-ppo", "sa-ppo"):
        return None
    options = dict(spec.options)
    greedy = bool(options.pop("greedy", True))
    if greedy:
        options["greedy"] = "false"
    items = [f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in options.items()]
    return spec.name + (":" + ",".join(items) if items else "")


def centralized_policy(tau: int) -> str:
    return "centralized" if tau == 1 else f"centralized:tau={tau}"


def _unique(items: Iterable[str]) -> tuple[str, ...]:
    out: list[str] = []
    for item in items:
        if item is not None and item not in out:
            out.append(item)
    return tuple(out)


def fig2_policies(s: Settings) -> tuple[str, ...]:
    return (centralized_policy(200), s.da_policy, s.rh_policy)


def fig3_policies(s: Settings) -> tuple[str, ...]:
    return (centralized_policy(1), centralized_policy(200), s.da_policy, s.rh_policy)


def fig4_policies(s: Settings) -> tuple[str, ...]:
    return (*(centralized_policy(t) for t in TAU_VALUES), s.da_policy, s.rh_policy)


def table_policies(s: Settings) -> tuple[str, ...]:
    return _unique(
        [
            "hover",
            "random",
            *(centralized_policy(t) for t in TAU_VALUES),
            s.rh_policy,
            s.da_policy,
            _greedy_twin(s.da_policy),
            s.sa_policy,
            _greedy_twin(s.sa_policy),
        ]
    )


def grid_policies(s: Settings) -> tuple[str, ...]:
    return (s.da_policy, "hover", centralized_policy(1))


def grid_name(maps: int, ues: int, speed: float) -> str:
    return f"grid-M{maps}-K{ues}-v{speed:g}"


def plan(s: Settings) -> list[Experiment]:
    """The experiments (sweeps) the selected figures need, in the order they run."""
    out: list[Experiment] = []
    if "2" in s.figures:
        for scenario in ("static", "moving"):
            out.append(
                Experiment(
                    f"fig2-{scenario}",
                    scenario,
                    3,
                    25,
                    0.8,
                    fig2_policies(s),
                    s.runs,
                    s.fig2_steps,
                    s.seed,
                )
            )
    long_policies: list[str] = []
    if "3" in s.figures:
        long_policies += fig3_policies(s)
    if "4" in s.figures:
        long_policies += fig4_policies(s)
    if "extra" in s.figures:
        long_policies += table_policies(s)
    if long_policies:
        # the table's order when it is drawn, else the figures'
        order = table_policies(s) if "extra" in s.figures else _unique(long_policies)
        policies = tuple(p for p in order if p in long_policies)
        out.append(
            Experiment("moving-long", "moving", 3, 25, 0.8, policies, s.runs, s.steps, s.seed)
        )
    if "extra" in s.figures:
        for speed in s.grid_speeds:
            for m in s.grid_maps:
                for k in s.grid_ues:
                    out.append(
                        Experiment(
                            grid_name(m, k, speed),
                            "moving",
                            m,
                            k,
                            float(speed),
                            grid_policies(s),
                            s.grid_runs,
                            s.grid_steps,
                            s.seed,
                        )
                    )
    return out


# -- cost estimate -------------------------------------------------------------------------

# CPU cost model of one run, fitted to single-thread measurements on the development
# machine (2 cores; each run measured alone with ``time.process_time``): the environment
# step with the harness's bookkeeping, and each planner's decisions. The centralized
# benchmark's Dijkstra searches are long while a MAP is far from its target (the first
# slots, and after each re-clustering of a stale plan), short once it is near.
_ENV_MS, _ENV_MS_PER_LINK = 0.5, 0.007  # per slot, and per MAP-UE pair per slot
_CENTRALIZED_TRANSIENT_S = 0.6  # per MAP: the flight to the first targets, re-planned each slot
_CENTRALIZED_STEADY_MS = 1.7  # per MAP and slot with tau_c = 1 (KMeans + short searches)
_CENTRALIZED_FAR_REPLAN_S = 0.11  # per MAP: one re-plan towards far targets
_RH_FIXED_S = 1.5  # NLP build and the multi-started first slot (M = 3, K = 25, H = 5)
_RH_MS = {"moving": 34.0, "static": 15.0}  # warm step, M = 3, K = 25, H = 5
_LEARNED_FIXED_S = 0.2  # loading the checkpoint
_START_S = 8.0  # imports, building every planner once, figure 1
_SWEEP_S = 2.0  # per sweep: workers, summaries, figures


def _run_seconds(
    policy: str, maps: int, ues: int, steps: int, speed_mps: float = 0.8, static: bool = False
) -> float:
    """Estimated CPU seconds of one run of ``policy`` (see the constants above)."""
    spec = parse_policy(policy)
    seconds = 0.05 + steps * (_ENV_MS + _ENV_MS_PER_LINK * maps * ues) / 1e3
    if spec.name == "centralized":
        tau = int(spec.options.get("tau", spec.options.get("tau_c", 1)))
        if tau <= 1:
            pace = 1.0 + (0.0 if static else 0.15 * max(0.0, speed_mps - 0.8))
            seconds += maps * (
                _CENTRALIZED_TRANSIENT_S + steps * _CENTRALIZED_STEADY_MS * pace / 1e3
            )
        else:
            replans = math.ceil(steps / tau)
            far = _CENTRALIZED_FAR_REPLAN_S
            per = far if tau >= 100 or static else min(far, 0.0033 * (tau / 10) ** 0.8)
            seconds += maps * (far + (replans - 1) * per)
    elif spec.name == "receding-horizon":
        horizon = int(spec.options.get("horizon", 5))
        every = max(1, int(spec.options.get("replan_every", 1)))
        scale = (maps / 3) ** 1.5 * (ues / 25) ** 0.5 * horizon / 5
        per_ms = _RH_MS["static" if static else "moving"] * scale / every
        seconds += _RH_FIXED_S * scale + steps * per_ms / 1e3
    elif spec.name in ("da-ppo", "sa-ppo"):
        seconds += _LEARNED_FIXED_S + steps * max(0.3, 0.3 * maps - 0.2) / 1e3
    return seconds


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def estimate(
    experiments: Sequence[Experiment], out_dir: str | os.PathLike, jobs: int
) -> dict[str, Any]:
    """Runs still to compute, their CPU seconds, and the wall seconds with ``jobs`` at once."""
    out = Path(out_dir)
    per_exp: dict[str, float] = {}
    pending = total = 0
    for exp in experiments:
        cpu = 0.0
        for policy in exp.policies:
            cost = _run_seconds(
                policy, exp.maps, exp.ues, exp.steps, exp.speed_mps, exp.scenario == "static"
            )
            for r in range(exp.runs):
                total += 1
                if not run_paths(out / "sweeps" / exp.name, policy, r)[1].is_file():
                    pending += 1
                    cpu += cost
        per_exp[exp.name] = cpu
    parallel = _cores() if jobs == -1 else min(jobs, _cores())
    cpu_s = sum(per_exp.values())
    wall = _START_S
    # parallel sweeps run one experiment at a time: a small one cannot fill every core
    for exp in experiments:
        n_pending = sum(
            not run_paths(out / "sweeps" / exp.name, p, r)[1].is_file()
            for p in exp.policies
            for r in range(exp.runs)
        )
        wall += per_exp[exp.name] / max(1, min(parallel, n_pending or 1)) + _SWEEP_S
    return {
        "runs_total": total,
        "runs_pending": pending,
        "cpu_s": cpu_s,
        "wall_s": wall,
        "parallel": parallel,
        "per_experiment_cpu_s": per_exp,
    }


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


# -- labels --------------------------------------------------------------------------------


def label(policy: str) -> str:
    """A readable name of a policy string for legends and tables.

    >>> label("centralized:tau=200"), label("da-ppo:greedy=false"), label("receding-horizon")
    ('Centralized Ben. (τc = 200)', 'DA-PPO (sampled)', 'Receding horizon')
    """
    spec = parse_policy(policy)
    opts = spec.options
    if spec.name == "centralized":
        tau = opts.get("tau", opts.get("tau_c", 1))
        return f"Centralized Ben. (τc = {tau})"
    if spec.name in ("da-ppo", "sa-ppo"):
        mode = "greedy" if opts.get("greedy", True) else "sampled"
        extra = ", own checkpoint" if "checkpoint" in opts else ""
        return f"{spec.name.upper()} ({mode}{extra})"
    if spec.name == "receding-horizon":
        rest = {k: v for k, v in opts.items()}
        return "Receding horizon" + (
            f" ({', '.join(f'{k}={v}' for k, v in rest.items())})" if rest else ""
        )
    return {"hover": "Hover", "random": "Random"}.get(spec.name, policy)


DEMAND_LABEL = "Demand bound (total demand)"


# -- small helpers -------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value)) if math.isfinite(value) else "nan"
    return str(value)


def _write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_fmt(v) for v in row])
    text = buf.getvalue()
    atomic_write(path, lambda f: f.write(text), binary=False)
    return path


def _write_text(path: Path, text: str) -> Path:
    atomic_write(path, lambda f: f.write(text), binary=False)
    return path


def demand_per_slot_mbps(summary: Summary) -> np.ndarray:
    """(T,) total demand of the active UEs, mean across runs (the same for every planner)."""
    policy = next(iter(summary.policies))
    demand = np.stack(
        [load_run(summary.out_dir, policy, r)["total_demand_bps"] for r in range(summary.runs)]
    )
    return demand.mean(axis=0) / 1e6


def _colour_map(policies: Sequence[str]) -> dict[str, Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    fixed = {
        "centralized": 0,
        "receding-horizon": 2,
        "da-ppo": 3,
        "sa-ppo": 4,
        "hover": 7,
        "random": 5,
    }
    out: dict[str, Any] = {}
    taus = [p for p in policies if parse_policy(p).name == "centralized"]
    blues = colormaps["Blues"]
    for p in policies:
        name = parse_policy(p).name
        if name == "centralized" and len(taus) > 1:
            out[p] = blues(0.45 + 0.5 * taus.index(p) / max(1, len(taus) - 1))
        else:
            out[p] = cmap(fixed.get(name, 9))
    return out


def _figure(width: float, height: float):
    from evaluation.plots import _figure as figure

    return figure(width, height)


def _save(fig: Any, path: Path) -> Path:
    from evaluation.plots import _save as save

    return save(fig, path)


def _draw_rate(ax: Any, summary: Summary, policies: Sequence[str], colours: dict[str, Any]):
    for p in policies:
        cols = summary.per_slot[p]
        mean, ci = cols["sum_rate_mbps_mean"] / 1e3, cols["sum_rate_mbps_ci95"] / 1e3
        t = np.arange(mean.size)
        ls = "-" if parse_policy(p).name != "receding-horizon" else "-."
        ax.plot(t, mean, color=colours[p], lw=1.3, ls=ls, label=label(p))
        if np.all(np.isfinite(ci)):
            ax.fill_between(t, mean - ci, mean + ci, color=colours[p], alpha=0.15, lw=0)
    demand = demand_per_slot_mbps(summary) / 1e3
    ax.plot(np.arange(demand.size), demand, color="k", lw=1.0, ls="--", label=DEMAND_LABEL)
    ax.set_xlabel("time slot t")
    ax.set_ylabel("sum-rate R(t) [Gbps]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)


def _per_slot_rows(summary: Summary, policies: Sequence[str], prefix: Sequence[Any] = ()):
    demand = demand_per_slot_mbps(summary)
    for p in policies:
        cols = summary.per_slot[p]
        for t in range(summary.steps):
            yield [
                *prefix,
                p,
                label(p),
                t,
                cols["sum_rate_mbps_mean"][t],
                cols["sum_rate_mbps_ci95"][t],
                cols["load_mean"][t],
                cols["coverage_mean"][t],
                demand[t],
            ]


_PER_SLOT_HEADER = (
    "policy",
    "planner",
    "t",
    "sum_rate_mbps_mean",
    "sum_rate_mbps_ci95",
    "load_mean",
    "coverage_mean",
    "demand_mbps_mean",
)


# -- figures -------------------------------------------------------------------------------


def figure1(s: Settings, fig_dir: Path) -> dict[str, Path]:
    """Learning convergence from the two training CSVs (reward and Gompertz delta per agent)."""
    from learned.plots import plot_training_rewards, read_metrics
    from mapopt.env import gompertz_delta

    sources = {"DA-PPO": s.da_metrics, "SA-PPO": s.sa_metrics}
    rows = []
    for algo, path in sources.items():
        m = read_metrics(path)
        agents = sorted(int(c.rsplit("_", 1)[1]) for c in m if c.startswith("reward_agent_"))
        for i in agents:
            reward, delta = m[f"reward_agent_{i}"], m[f"delta_agent_{i}"]
            r_s, d_s = _trailing_mean(reward), _trailing_mean(delta)
            for u in range(reward.size):
                rows.append(
                    [
                        algo,
                        int(m["update"][u]) if "update" in m else u + 1,
                        int(m["runs_done"][u]),
                        i,
                        reward[u],
                        delta[u],
                        r_s[u],
                        d_s[u],
                    ]
                )
    r = ScenarioConfig().reward
    ref = float(gompertz_delta(np.array(r.d0_m), r.d0_m, r.gompertz_drop, r.gompertz_slope_per_m))
    png = plot_training_rewards(
        sources, fig_dir / "fig1_learning.png", window=SMOOTHING_WINDOW, d0_delta=ref
    )
    csv_path = _write_csv(
        fig_dir / "fig1_learning.csv",
        (
            "algo",
            "update",
            "runs_done",
            "agent",
            "reward",
            "delta",
            f"reward_smoothed_{SMOOTHING_WINDOW}",
            f"delta_smoothed_{SMOOTHING_WINDOW}",
        ),
        rows,
    )
    return {"fig1_png": Path(png), "fig1_csv": csv_path}


def _trailing_mean(y: np.ndarray, window: int = SMOOTHING_WINDOW) -> np.ndarray:
    c = np.cumsum(np.insert(np.asarray(y, float), 0, 0.0))
    idx = np.arange(1, y.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def figure2(s: Settings, static: Summary, moving: Summary, fig_dir: Path) -> dict[str, Path]:
    """R(t), static and moving UEs: centralized tau_c = 200, DA-PPO, receding horizon, demand."""
    policies = list(fig2_policies(s))
    colours = _colour_map(policies)
    fig = _figure(11, 4.2)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, (name, summary) in zip(axes, (("Static", static), ("Moving", moving)), strict=True):
        _draw_rate(ax, summary, policies, colours)
        ax.set_title(f"{name} UEs: mean of {summary.runs} deployments, 95 % CI")
    axes[0].legend(fontsize="small", loc="lower right")
    png = _save(fig, fig_dir / "fig2_sum_rate_static_moving.png")
    rows = [
        *_per_slot_rows(static, policies, ("static",)),
        *_per_slot_rows(moving, policies, ("moving",)),
    ]
    csv_path = _write_csv(
        fig_dir / "fig2_sum_rate_static_moving.csv", ("scenario", *_PER_SLOT_HEADER), rows
    )
    return {"fig2_png": png, "fig2_csv": csv_path}


def figure3(s: Settings, long: Summary, fig_dir: Path) -> dict[str, Path]:
    """R(t) over the long moving episode (tau_c = 1, 200, DA-PPO, receding horizon), and L(t)."""
    policies = list(fig3_policies(s))
    colours = _colour_map(policies)
    fig = _figure(9, 7)
    ax_r, ax_l = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    _draw_rate(ax_r, long, policies, colours)
    ax_r.set_xlabel("")
    ax_r.set_title(f"Moving UEs: mean of {long.runs} deployments, 95 % CI")
    ax_r.legend(fontsize="small", loc="lower right")
    for p in policies:
        load = long.per_slot[p]["load_mean"]
        ls = "-" if parse_policy(p).name != "receding-horizon" else "-."
        ax_l.plot(np.arange(load.size), load, color=colours[p], lw=1.2, ls=ls, label=label(p))
    ax_l.set_ylabel("MAP load L(t) = mean_i L_i(t)")
    ax_l.set_xlabel("time slot t")
    ax_l.set_ylim(bottom=0)
    ax_l.grid(alpha=0.3)
    png = _save(fig, fig_dir / "fig3_sum_rate_long.png")
    csv_path = _write_csv(
        fig_dir / "fig3_sum_rate_long.csv", _PER_SLOT_HEADER, _per_slot_rows(long, policies)
    )
    return {"fig3_png": png, "fig3_csv": csv_path}


def figure4(s: Settings, long: Summary, fig_dir: Path) -> dict[str, Path]:
    """Time-averaged R against tau_c (centralized), DA-PPO and receding horizon as lines."""
    cent = [centralized_policy(t) for t in TAU_VALUES]
    colours = _colour_map([*cent, s.da_policy, s.rh_policy])
    fig = _figure(8, 4.5)
    ax = fig.add_subplot()
    x = np.arange(len(TAU_VALUES))
    means = np.array([long.policies[p]["sum_rate_mbps"] for p in cent]) / 1e3
    cis = np.array([_nan(long.policies[p]["ci95_mbps"]) for p in cent]) / 1e3
    ax.bar(
        x,
        means,
        yerr=np.where(np.isfinite(cis), cis, 0.0),
        color=[colours[p] for p in cent],
        capsize=4,
        error_kw={"ecolor": "0.25", "elinewidth": 1.0},
        label="Centralized Ben.",
        zorder=2,
    )
    for p, ls in ((s.da_policy, "-"), (s.rh_policy, "-.")):
        mean = long.policies[p]["sum_rate_mbps"] / 1e3
        ci = _nan(long.policies[p]["ci95_mbps"]) / 1e3
        ax.axhline(mean, color=colours[p], lw=1.6, ls=ls, label=label(p), zorder=3)
        if math.isfinite(ci):
            ax.axhspan(mean - ci, mean + ci, color=colours[p], alpha=0.18, lw=0, zorder=1)
    demand = long.policies[cent[0]]["demand_mbps"] / 1e3
    ax.axhline(demand, color="k", lw=1.0, ls="--", label=DEMAND_LABEL, zorder=3)
    ax.set_xticks(x, [str(t) for t in TAU_VALUES])
    ax.set_xlabel("clustering period τc [slots]")
    ax.set_ylabel("time-averaged sum-rate R [Gbps]")
    ax.set_title(f"Moving UEs, {long.steps} slots, mean of {long.runs} deployments with 95 % CI")
    ax.set_ylim(0, demand * 1.08)
    ax.grid(alpha=0.3, axis="y", zorder=0)
    ax.legend(fontsize="small", loc="lower left")
    png = _save(fig, fig_dir / "fig4_sum_rate_vs_tau.png")
    rows = []
    for p in [*cent, s.da_policy, s.rh_policy]:
        sp = parse_policy(p)
        tau = sp.options.get("tau", 1) if sp.name == "centralized" else None
        sc = long.policies[p]
        rows.append([p, label(p), tau, sc["sum_rate_mbps"], sc["ci95_mbps"], sc["runs"]])
    rows.append(["demand", DEMAND_LABEL, None, long.policies[cent[0]]["demand_mbps"], None, None])
    csv_path = _write_csv(
        fig_dir / "fig4_sum_rate_vs_tau.csv",
        ("policy", "planner", "tau_c", "sum_rate_mbps", "ci95_mbps", "runs"),
        rows,
    )
    return {"fig4_png": png, "fig4_csv": csv_path}


def _nan(value: float | None) -> float:
    return float("nan") if value is None else float(value)


TABLE_HEADER = (
    "planner",
    "policy",
    "sum_rate_mbps",
    "ci95_mbps",
    "worst_run_sum_rate_mbps",
    "served_fraction",
    "coverage",
    "load",
    "decision_ms",
    "decision_ms_p95",
    "violations",
    "solver_failures",
    "runs",
    "steps",
)


def table(s: Settings, long: Summary, fig_dir: Path) -> dict[str, Path]:
    """Every planner on the long moving experiment: CSV and markdown."""
    rows = []
    for p in table_policies(s):
        sc = long.policies[p]
        rows.append(
            [
                label(p),
                p,
                sc["sum_rate_mbps"],
                sc["ci95_mbps"],
                min(sc["per_run_sum_rate_mbps"]),
                sc["served_fraction"],
                sc["coverage"],
                sc["load"],
                sc["decision_ms"],
                sc["decision_ms_p95"],
                sc["violations"],
                sc["solver_failures"],
                sc["runs"],
                long.steps,
            ]
        )
    csv_path = _write_csv(fig_dir / "table_planners.csv", TABLE_HEADER, rows)
    md = table_markdown(long, table_policies(s))
    md_path = _write_text(fig_dir / "table_planners.md", md + "\n")
    return {"table_csv": csv_path, "table_md": md_path}


def _computed_here(estimate: dict[str, Any] | None) -> str:
    """How much of the work this invocation did (the rest was resumed from earlier ones)."""
    if not estimate or estimate["runs_pending"] == estimate["runs_total"]:
        return ""
    return (
        f" (this invocation computed {estimate['runs_pending']} of {estimate['runs_total']} "
        "runs; the rest were finished by earlier ones)"
    )


def _phases_line(summary: Summary, policies: Sequence[str]) -> str:
    """Per policy: the settled sum-rate over slot windows, when it is first reached (95 %),
    the early peak and the settled load; the numbers the verdicts of ``docs/results.md`` cite.

    The settled phase starts at slot 100 (a third of the run for shorter runs); runs of 400
    slots or more are split in two halves to show a drift.
    """
    steps = summary.steps
    start = min(100, steps // 3)
    windows = [(start, steps // 2), (steps // 2, steps)] if steps >= 400 else [(start, steps)]
    load_from = min(50, steps // 3)
    parts = []
    for p in policies:
        rate = summary.per_slot[p]["sum_rate_mbps_mean"] / 1e3
        load = summary.per_slot[p]["load_mean"]
        means = [f"{rate[a:b].mean():.2f} over slots {a}-{b - 1}" for a, b in windows]
        settled = rate[start:].mean()
        reached = int(np.argmax(rate >= 0.95 * settled))
        peak = int(np.argmax(rate[:start])) if start > 0 else 0
        parts.append(
            f"{label(p)}: {', '.join(means)} Gbps; 95 % of its settled rate first at slot "
            f"{reached}; highest of slots 0-{start - 1} at slot {peak}; mean MAP load "
            f"{load[load_from:].mean():.3f} over slots {load_from}-{steps - 1}"
        )
    return "; ".join(parts)


def table_markdown(long: Summary, policies: Sequence[str]) -> str:
    demand = long.policies[policies[0]]["demand_mbps"]
    lines = [
        "| planner | policy string | R [Mbps] | ±95 % CI | worst run [Mbps] | served fraction "
        "| MAP load | MAP coverage | ms per decision | p95 ms | violations |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in policies:
        sc = long.policies[p]
        ci = "n/a" if sc["ci95_mbps"] is None else f"{sc['ci95_mbps']:.0f}"
        served = "n/a" if sc["served_fraction"] is None else f"{sc['served_fraction']:.3f}"
        lines.append(
            f"| {label(p)} | `{p}` | {sc['sum_rate_mbps']:.0f} | {ci} | "
            f"{min(sc['per_run_sum_rate_mbps']):.0f} | {served} | {sc['load']:.3f} | "
            f"{sc['coverage']:.3f} | {sc['decision_ms']:.2f} | {sc['decision_ms_p95']:.2f} | "
            f"{sc['violations']} |"
        )
    lines.append(f"| {DEMAND_LABEL} | | {demand:.0f} | | | 1 | | | | | |")
    return "\n".join(lines)


GRID_HEADER = (
    "maps",
    "ues",
    "speed_mps",
    "planner",
    "policy",
    "sum_rate_mbps",
    "ci95_mbps",
    "served_fraction",
    "coverage",
    "decision_ms",
    "ratio_to_centralized",
    "demand_mbps",
    "runs",
    "steps",
)


def grid(s: Settings, summaries: dict[tuple[int, int, float], Summary], fig_dir: Path):
    """Generalisation grid: DA-PPO, hover and centralized tau_c = 1 per (M, K, speed)."""
    policies = list(grid_policies(s))
    ref = centralized_policy(1)
    rows = []
    for (m, k, v), summary in summaries.items():
        base = summary.policies[ref]["sum_rate_mbps"]
        for p in policies:
            sc = summary.policies[p]
            rows.append(
                [
                    m,
                    k,
                    v,
                    label(p),
                    p,
                    sc["sum_rate_mbps"],
                    sc["ci95_mbps"],
                    sc["served_fraction"],
                    sc["coverage"],
                    sc["decision_ms"],
                    sc["sum_rate_mbps"] / base if base > 0 else None,
                    sc["demand_mbps"],
                    sc["runs"],
                    summary.steps,
                ]
            )
    csv_path = _write_csv(fig_dir / "grid_generalisation.csv", GRID_HEADER, rows)
    colours = _colour_map(policies)
    speeds, maps_, ues = s.grid_speeds, s.grid_maps, s.grid_ues
    fig = _figure(3.6 * len(maps_) + 0.6, 3.2 * len(speeds) + 0.6)
    axes = np.atleast_2d(fig.subplots(len(speeds), len(maps_), squeeze=False))
    width = 0.8 / len(policies)
    for a, v in enumerate(speeds):
        for b, m in enumerate(maps_):
            ax = axes[a, b]
            x = np.arange(len(ues))
            for j, p in enumerate(policies):
                means = np.array([summaries[(m, k, v)].policies[p]["sum_rate_mbps"] for k in ues])
                cis = np.array([_nan(summaries[(m, k, v)].policies[p]["ci95_mbps"]) for k in ues])
                ax.bar(
                    x + (j - (len(policies) - 1) / 2) * width,
                    means / 1e3,
                    width,
                    yerr=np.where(np.isfinite(cis), cis, 0.0) / 1e3,
                    capsize=2,
                    error_kw={"ecolor": "0.25", "elinewidth": 0.8},
                    color=colours[p],
                    label=label(p),
                )
            demand = [summaries[(m, k, v)].policies[ref]["demand_mbps"] / 1e3 for k in ues]
            ax.hlines(demand, x - 0.45, x + 0.45, colors="k", linestyles="--", lw=1.0)
            ax.plot([], [], "k--", lw=1.0, label=DEMAND_LABEL)
            ax.set_xticks(x, [f"K={k}" for k in ues])
            ax.set_title(f"M = {m}, UEs at {v:g} m/s", fontsize="medium")
            ax.grid(alpha=0.3, axis="y")
            ax.set_ylim(bottom=0)
            if b == 0:
                ax.set_ylabel("time-averaged R [Gbps]")
    axes[0, 0].legend(fontsize="x-small", loc="best")
    fig.suptitle(
        "Generalisation without re-training\n(DA-PPO trained with M = 3, K = 25, static UEs)",
        fontsize="medium",
    )
    png = _save(fig, fig_dir / "grid_generalisation.png")
    md = grid_markdown(s, summaries)
    md_path = _write_text(fig_dir / "grid_generalisation.md", md + "\n")
    return {"grid_png": png, "grid_csv": csv_path, "grid_md": md_path}


def grid_markdown(s: Settings, summaries: dict[tuple[int, int, float], Summary]) -> str:
    policies = list(grid_policies(s))
    ref = centralized_policy(1)
    head = "| M | K | UE speed | " + " | ".join(f"{label(p)} [Mbps]" for p in policies)
    head += " | DA-PPO / centralized | demand [Mbps] |"
    lines = [head, "|" + "---:|" * (3 + len(policies) + 2)]
    for (m, k, v), summary in summaries.items():
        cells = []
        for p in policies:
            sc = summary.policies[p]
            ci = "" if sc["ci95_mbps"] is None else f" ± {sc['ci95_mbps']:.0f}"
            cells.append(f"{sc['sum_rate_mbps']:.0f}{ci}")
        base = summary.policies[ref]["sum_rate_mbps"]
        ratio = summary.policies[s.da_policy]["sum_rate_mbps"] / base if base > 0 else float("nan")
        lines.append(
            f"| {m} | {k} | {v:g} m/s | " + " | ".join(cells) + f" | {ratio:.2f} | "
            f"{summary.policies[ref]['demand_mbps']:.0f} |"
        )
    return "\n".join(lines)


# -- the command ---------------------------------------------------------------------------


@dataclass
class Reproduction:
    """What :func:`reproduce` made."""

    out_dir: Path
    settings: Settings
    files: dict[str, Path] = field(default_factory=dict)
    summaries: dict[str, Summary] = field(default_factory=dict)
    wall_s: dict[str, float] = field(default_factory=dict)
    estimate: dict[str, Any] = field(default_factory=dict)


def check(s: Settings) -> None:
    """Fail before any run on what cannot work: missing metrics files, unbuildable planners."""
    if "1" in s.figures:
        for flag, path in (("--da-metrics", s.da_metrics), ("--sa-metrics", s.sa_metrics)):
            if not Path(path).is_file():
                raise ValueError(f"{flag} {path}: no such file")
    for flag, policy, name in (
        ("--da-policy", s.da_policy, "da-ppo"),
        ("--sa-policy", s.sa_policy, "sa-ppo"),
        ("--rh-policy", s.rh_policy, "receding-horizon"),
    ):
        if parse_policy(policy).name != name:
            raise PolicyError(f"{flag} {policy!r} is not a {name} policy")
    needed: list[str] = []
    for exp in plan(s):
        needed += exp.policies
    for spec in parse_policies(list(_unique(needed))) if needed else []:
        spec.make()


def reproduce(
    s: Settings,
    out_dir: str | os.PathLike,
    *,
    progress: bool = True,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
) -> Reproduction:
    """Run the experiments of ``s.figures`` (resuming finished runs) and draw them into
    ``out_dir``; returns what was written. ``command``: the command line, for results.md."""
    say = log if log is not None else (lambda text: print(text, file=sys.stderr, flush=True))
    started = time.perf_counter()
    check(s)
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    experiments = plan(s)
    result = Reproduction(out, s)
    result.estimate = estimate(experiments, out, s.jobs)
    est = result.estimate
    say(
        f"mapopt reproduce: {len(experiments)} sweeps, {est['runs_pending']} of "
        f"{est['runs_total']} runs to compute; estimated {_duration(est['cpu_s'])} of CPU, "
        f"about {_duration(est['wall_s'])} with {est['parallel']} at once"
    )

    def finish() -> None:
        result.wall_s["total"] = time.perf_counter() - started
        write_report(result, command)

    if "1" in s.figures:
        t0 = time.perf_counter()
        result.files.update(figure1(s, fig_dir))
        result.wall_s["figure 1"] = time.perf_counter() - t0
        say(f"figure 1: {result.files['fig1_png']}")
    for exp in experiments:
        t0 = time.perf_counter()
        say(
            f"sweep {exp.name}: {len(exp.policies)} planners x {exp.runs} runs x "
            f"{exp.steps} slots (M={exp.maps}, K={exp.ues}, {exp.scenario}, "
            f"{exp.speed_mps:g} m/s)"
        )
        result.summaries[exp.name] = run_sweep(
            exp.config,
            list(exp.policies),
            runs=exp.runs,
            steps=exp.steps,
            seed=exp.seed,
            out_dir=out / "sweeps" / exp.name,
            jobs=s.jobs,
            progress=progress,
            plots=False,
        )
        result.wall_s[exp.name] = time.perf_counter() - t0
        _draw_ready(s, result, fig_dir, say)
        finish()  # results.md grows as the figures come in
    finish()
    return result


def _draw_ready(s: Settings, result: Reproduction, fig_dir: Path, say) -> None:
    """Draw every figure whose sweeps are all done and that is not drawn yet."""
    done, files = result.summaries, result.files
    if "2" in s.figures and "fig2_png" not in files and {"fig2-static", "fig2-moving"} <= set(done):
        files.update(figure2(s, done["fig2-static"], done["fig2-moving"], fig_dir))
        say(f"figure 2: {files['fig2_png']}")
    if "moving-long" in done:
        long = done["moving-long"]
        if "3" in s.figures and "fig3_png" not in files:
            files.update(figure3(s, long, fig_dir))
            say(f"figure 3: {files['fig3_png']}")
        if "4" in s.figures and "fig4_png" not in files:
            files.update(figure4(s, long, fig_dir))
            say(f"figure 4: {files['fig4_png']}")
        if "extra" in s.figures and "table_csv" not in files:
            files.update(table(s, long, fig_dir))
            say(f"table: {files['table_md']}")
    if "extra" in s.figures and "grid_png" not in files:
        keys = [(m, k, float(v)) for v in s.grid_speeds for m in s.grid_maps for k in s.grid_ues]
        names = {key: grid_name(*key) for key in keys}
        if all(n in done for n in names.values()):
            files.update(grid(s, {key: done[n] for key, n in names.items()}, fig_dir))
            say(f"generalisation grid: {files['grid_png']}")


# -- results.md ----------------------------------------------------------------------------


def settings_argv(s: Settings, figures: Sequence[str] | None = None) -> list[str]:
    """Arguments of ``mapopt reproduce`` that give ``s`` (``figures``: a subset instead)."""
    base = quick_settings() if s.quick else Settings()
    argv = ["--quick"] if s.quick else []
    pairs = [
        ("--runs", "runs"),
        ("--steps", "steps"),
        ("--fig2-steps", "fig2_steps"),
        ("--grid-runs", "grid_runs"),
        ("--grid-steps", "grid_steps"),
        ("--seed", "seed"),
        ("--da-policy", "da_policy"),
        ("--sa-policy", "sa_policy"),
        ("--rh-policy", "rh_policy"),
        ("--da-metrics", "da_metrics"),
        ("--sa-metrics", "sa_metrics"),
    ]
    for flag, name in pairs:
        value = getattr(s, name)
        if name == "seed" or value != getattr(base, name):
            argv += [flag, str(value)]
    for flag, name in (("--grid-maps", "grid_maps"), ("--grid-ues", "grid_ues")):
        if getattr(s, name) != getattr(base, name):
            argv += [flag, ",".join(str(v) for v in getattr(s, name))]
    if s.grid_speeds != base.grid_speeds:
        argv += ["--grid-speeds", ",".join(f"{v:g}" for v in s.grid_speeds)]
    chosen = s.figures if figures is None else tuple(figures)
    if tuple(chosen) != FIGURE_KEYS:
        argv += ["--figures", ",".join(chosen)]
    return argv


def _versions() -> dict[str, str]:
    import matplotlib

    import mapopt

    out = {
        "mapopt": mapopt.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "matplotlib": matplotlib.__version__,
    }
    torch = sys.modules.get("torch")
    if torch is not None:
        out["torch"] = torch.__version__
    return out


def _pretty(path: str | os.PathLike) -> str:
    """``path`` relative to the repository root when it lies inside it."""
    root = Path(__file__).resolve().parents[1]
    try:
        return Path(path).resolve().relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _rel(path: Path, out: Path) -> str:
    try:
        return path.relative_to(out).as_posix()
    except ValueError:
        return path.as_posix()


def _scores_line(summary: Summary, policies: Sequence[str]) -> str:
    parts = []
    for p in policies:
        sc = summary.policies[p]
        ci = "" if sc["ci95_mbps"] is None else f" ± {sc['ci95_mbps'] / 1e3:.2f}"
        parts.append(f"{label(p)} {sc['sum_rate_mbps'] / 1e3:.2f}{ci}")
    demand = summary.policies[policies[0]]["demand_mbps"] / 1e3
    return "; ".join(parts) + f"; demand {demand:.2f} Gbps"


def write_report(result: Reproduction, command: str | None) -> dict[str, Path]:
    """Write ``results.md`` and ``reproduce.json`` for what has been done so far."""
    s, out, files, done = result.settings, result.out_dir, result.files, result.summaries
    from learned.policy import git_commit  # one implementation of the code version

    commit = git_commit()
    cmd = command or shlex.join(["mapopt", "reproduce", *settings_argv(s), "--out", str(out)])
    exps = {e.name: e for e in plan(s)}

    def fig_cmd(figs: Sequence[str]) -> str:
        return shlex.join(["mapopt", "reproduce", *settings_argv(s, figs), "--out", str(out)])

    def sweeps_of(names: Sequence[str]) -> list[str]:
        lines = []
        for n in names:
            if n in exps:
                wall = result.wall_s.get(n)
                took = "" if wall is None else f" ({_duration(wall)} wall)"
                lines.append(
                    f"- `{_rel(out / 'sweeps' / n, out)}`{took}: `{exps[n].compare_command(out)}`"
                )
        return lines

    def image(key: str, title: str) -> list[str]:
        png, csv_key = files.get(f"{key}_png"), files.get(f"{key}_csv")
        if png is None:
            return ["*Not produced yet (its sweeps are not finished).*"]
        return [
            f"![{title}]({_rel(png, out)})",
            "",
            f"Data: [`{_rel(csv_key, out)}`]({_rel(csv_key, out)})",
        ]

    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    total = result.wall_s.get("total")
    lines = [
        "# Results: Section IV of the paper, reproduced",
        "",
    ]
    if s.quick:
        lines += [
            "> **Quick mode**: a smoke test with a few short runs. The numbers below are far "
            "too noisy for any conclusion; run `mapopt reproduce` without `--quick` for the "
            "paper's sizes.",
            "",
        ]
    versions = ", ".join(f"{k} {v}" for k, v in _versions().items())
    lines += [
        f"Produced by `{cmd}`",
        f"on {when}"
        + (f" in {_duration(total)}" if total is not None else "")
        + _computed_here(result.estimate)
        + f" (commit {commit or 'unknown'}; {versions}; {_cores()} CPU cores, "
        f"runs at once: {s.jobs if s.jobs != -1 else 'all cores'}).",
        "",
        f"Seed {s.seed}. Every experiment is one `evaluation.harness.run_sweep` with this seed: "
        "run r uses the scenario seed `evaluation.harness.scenario_seed(seed, r)` for every "
        "planner (common random numbers: same MAP deployment, UE trajectories, demands and "
        "channel draws) and the planner seed `planner_seed(seed, r)`. Its runs are kept under "
        "`sweeps/<name>/`; running the same command again computes only missing runs.",
        "",
        "Sum-rates are time-averaged over the slots of a run (the P1 objective), then averaged "
        "over the runs, with the 95 % t confidence interval of that mean across runs; per-slot "
        "curves show the mean across runs with the 95 % band. The demand bound is the total "
        "demand of the active UEs (no planner can serve more). Decision times are wall times "
        "of one `act` call (all MAPs of one slot), measured while the runs shared the cores.",
        "",
        "| setting | value |",
        "|---|---|",
        f"| runs per planner (figures 2-4, table) | {s.runs} |",
        f"| slots, figure 2 | {s.fig2_steps} |",
        f"| slots, figures 3-4 and table | {s.steps} |",
        f"| DA-PPO as drawn | `{s.da_policy}` |",
        f"| SA-PPO | `{s.sa_policy}` |",
        f"| receding horizon | `{s.rh_policy}` |",
        "| scenario | M = 3 MAPs, K = 25 UEs in M clusters of 25 m, 200 m x 200 m, "
        "full band (`mapopt compare` defaults) |",
        "| moving UEs | group random waypoint, 0.8 m/s |",
        f"| generalisation grid | M in {list(s.grid_maps)}, K in {list(s.grid_ues)}, "
        f"speed in {[float(v) for v in s.grid_speeds]} m/s, {s.grid_runs} runs x "
        f"{s.grid_steps} slots |",
        "",
    ]
    if "1" in s.figures:
        lines += [
            "## Figure 1: learning convergence",
            "",
            "The paper's `fig:reward2`. Paper: both methods converge to a positive reward for "
            "every agent; DA-PPO ends higher than SA-PPO (no cooperation between SA-PPO agents).",
            "",
            "Per-agent training reward r_i (top) and Gompertz delta_i (bottom) against the "
            f"training runs, DA-PPO solid and SA-PPO dashed, moving average over "
            f"{SMOOTHING_WINDOW} updates; the dotted line is delta at d = d_0.",
            "",
            *image("fig1", "Figure 1"),
            "",
            f"Training curves: DA-PPO `{_pretty(s.da_metrics)}`, SA-PPO `{_pretty(s.sa_metrics)}`.",
            "",
            f"Command: `{fig_cmd(['1'])}`",
            "",
        ]
        if "fig1_csv" in files:
            lines += [_fig1_summary(files["fig1_csv"]), ""]
    if "2" in s.figures:
        lines += [
            "## Figure 2: instantaneous sum-rate, static and moving UEs",
            "",
            "The paper's `fig:static_200`. Paper: with static UEs DA-PPO matches the centralized "
            "benchmark (tau_c = 200) after about 10 slots of negotiation; with moving UEs it "
            "follows the network where the benchmark's plan ages.",
            "",
            f"R(t) over {s.fig2_steps} slots for the centralized benchmark with tau_c = 200, "
            "DA-PPO and the receding-horizon optimizer, static UEs (left) and moving UEs "
            f"(right), mean of {s.runs} deployments.",
            "",
            *image("fig2", "Figure 2"),
            "",
            f"Command: `{fig_cmd(['2'])}`; sweeps:",
            "",
            *sweeps_of(["fig2-static", "fig2-moving"]),
            "",
        ]
        for n in ("fig2-static", "fig2-moving"):
            if n in done:
                lines += [
                    f"Time-averaged R, {n[5:]} [Gbps]: {_scores_line(done[n], fig2_policies(s))}.",
                    "",
                    f"Phases, {n[5:]}: {_phases_line(done[n], fig2_policies(s))}.",
                    "",
                ]
    if "3" in s.figures:
        lines += [
            "## Figure 3: sum-rate and load over a long episode",
            "",
            "The paper's `fig:moving_1000`. Paper: tau_c = 1 tracks the UEs at a high "
            "complexity; with tau_c = 200 the benchmark drops after about 30 slots; DA-PPO keeps "
            "its sum-rate and load without a drop, trading about 20 % of the load.",
            "",
            f"R(t) and the mean MAP load L(t) over t in [0, {s.steps}) with moving UEs, for "
            "the centralized benchmark with tau_c = 1 and 200, DA-PPO and the receding-horizon "
            f"optimizer, mean of {s.runs} deployments.",
            "",
            *image("fig3", "Figure 3"),
            "",
            f"Command: `{fig_cmd(['3'])}`; sweep:",
            "",
            *sweeps_of(["moving-long"]),
            "",
        ]
        if "moving-long" in done:
            lines += [
                f"Time-averaged R [Gbps]: {_scores_line(done['moving-long'], fig3_policies(s))}.",
                "",
                f"Phases: {_phases_line(done['moving-long'], fig3_policies(s))}.",
                "",
            ]
    if "4" in s.figures:
        lines += [
            "## Figure 4: average sum-rate against the clustering period",
            "",
            "The paper's `fig:hist`. Paper: the benchmark depends strongly on tau_c and must "
            "re-cluster every tau_c = 10 slots to match DA-PPO.",
            "",
            f"Time-averaged R over {s.steps} slots for the centralized benchmark with tau_c in "
            f"{list(TAU_VALUES)} (bars, 95 % CI), DA-PPO and the receding-horizon optimizer "
            "(horizontal lines with their 95 % CI bands) and the demand bound.",
            "",
            *image("fig4", "Figure 4"),
            "",
            f"Command: `{fig_cmd(['4'])}` (the same sweep as figure 3).",
            "",
        ]
        if "moving-long" in done:
            lines += [_crossover(s, done["moving-long"]), ""]
    if "extra" in s.figures:
        lines += [
            "## Every planner",
            "",
            f"Moving UEs, {s.steps} slots, {s.runs} deployments (the sweep of figures 3-4).",
            "",
        ]
        if "table_md" in files:
            lines += [
                Path(files["table_md"]).read_text().strip(),
                "",
                f"Data: [`{_rel(files['table_csv'], out)}`]({_rel(files['table_csv'], out)})",
                "",
            ]
        else:
            lines += ["*Not produced yet.*", ""]
        lines += [
            f"Command: `{fig_cmd(['extra'])}` (also runs the grid below).",
            "",
            "## Generalisation without re-training",
            "",
            "DA-PPO (trained with M = 3, K = 25 and static UEs) against hover and the "
            "centralized benchmark with tau_c = 1 on other numbers of MAPs and UEs and faster "
            f"UEs, {s.grid_runs} deployments of {s.grid_steps} slots each.",
            "",
            *image("grid", "Generalisation grid"),
            "",
        ]
        if "grid_md" in files:
            lines += [Path(files["grid_md"]).read_text().strip(), ""]
        lines += [
            f"Command: `{fig_cmd(['extra'])}`; sweeps `sweeps/grid-M<M>-K<K>-v<speed>/`, e.g.:",
            "",
            *sweeps_of([n for n in exps if n.startswith("grid-")][:1]),
            "",
        ]
    md = _write_text(out / "results.md", "\n".join(lines).rstrip() + "\n")
    meta = {
        "command": cmd,
        "settings": dataclasses.asdict(s),
        "commit": commit,
        "versions": _versions(),
        "cores": _cores(),
        "wall_s": result.wall_s,
        "estimate": result.estimate,
        "experiments": {
            n: {
                "policies": list(e.policies),
                "runs": e.runs,
                "steps": e.steps,
                "maps": e.maps,
                "ues": e.ues,
                "speed_mps": e.speed_mps,
                "scenario": e.scenario,
                "dir": str(out / "sweeps" / n),
                "done": n in done,
            }
            for n, e in exps.items()
        },
        "files": {k: _rel(v, out) for k, v in files.items()},
    }
    js = _write_text(out / "reproduce.json", json.dumps(meta, indent=2, default=str) + "\n")
    files["results_md"], files["reproduce_json"] = md, js
    return {"results_md": md, "reproduce_json": js}


def _crossover(s: Settings, long: Summary) -> str:
    """Where the centralized benchmark stops matching DA-PPO (overlapping 95 % CIs = match)."""
    da = long.policies[s.da_policy]
    da_lo = da["sum_rate_mbps"] - (da["ci95_mbps"] or 0.0)
    matching = []
    for tau in TAU_VALUES:
        sc = long.policies[centralized_policy(tau)]
        if sc["sum_rate_mbps"] + (sc["ci95_mbps"] or 0.0) >= da_lo:
            matching.append(tau)
    if not matching:
        return "Measured: the centralized benchmark is below DA-PPO at every tau_c."
    if matching == list(TAU_VALUES):
        return "Measured: the centralized benchmark reaches DA-PPO at every tau_c drawn."
    return (
        "Measured: the centralized benchmark reaches DA-PPO (upper end of its 95 % CI at or "
        f"above the lower end of DA-PPO's) for tau_c in {matching}."
    )


def _fig1_summary(csv_path: Path) -> str:
    """One line: mean reward and delta per algorithm over the last updates."""
    with Path(csv_path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    parts = []
    for algo in ("DA-PPO", "SA-PPO"):
        mine = [r for r in rows if r["algo"] == algo]
        if not mine:
            continue
        last_update = max(int(r["update"]) for r in mine)
        tail = [r for r in mine if int(r["update"]) > last_update - SMOOTHING_WINDOW]
        runs = max(int(r["runs_done"]) for r in mine)
        reward = np.mean([float(r["reward"]) for r in tail])
        delta = np.mean([float(r["delta"]) for r in tail])
        parts.append(
            f"{algo}: {runs} training runs, mean r_i {reward:.3f} and delta_i {delta:.3f} "
            f"over the last {SMOOTHING_WINDOW} updates"
        )
    return "; ".join(parts) + "."


__all__ = [
    "DEFAULT_DA_POLICY",
    "FIGURE_KEYS",
    "TAU_VALUES",
    "Experiment",
    "Reproduction",
    "Settings",
    "check",
    "estimate",
    "label",
    "parse_figures",
    "plan",
    "quick_settings",
    "reproduce",
    "scenario_config",
    "settings_argv",
    "write_report",
]
