"""``mapopt reproduce``: the result figures of the paper's Section IV, and more, from one command.

Every experiment is a :func:`evaluation.harness.run_sweep` in its own
directory ``DIR/sweeps/<name>`` (so an interrupted reproduction resumes where
it stopped, and a later one with the same sizes reuses the finished runs), on
the harness's common random numbers: run ``r`` of an experiment has the same
MAP deployment, UE trajectories, demands and channel draws for every planner.

Figures (``--figures``), numbered as in the paper (its Figs. 1 and 2 are
diagrams), each a PNG with the CSV behind it in ``DIR/figures``:

* ``3``: learning convergence, per-agent training reward r_i and Gompertz
  delta_i of DA-PPO against SA-PPO, from two training ``metrics.csv`` files
  (default: the shipped curves in ``learned/checkpoints``; ``fig:reward2``);
* ``4``: instantaneous sum-rate R(t), static and moving UEs, the centralized
  benchmark with tau_c = 200 against DA-PPO (``fig:static_200``);
* ``5``: R(t) over a long episode of moving UEs with tau_c = 1 and 200 and
  DA-PPO, and the MAP load L(t) (``fig:moving_1000``);
* ``6``: the time-averaged sum-rate against tau_c in :data:`TAU_VALUES` for the
  centralized benchmark, DA-PPO as a horizontal line with its 95 % CI
  (``fig:hist``);
* ``extra``: a table of every planner (sum-rate with 95 % CI, served
  fraction, compute per decision) on the long moving experiment, and a
  generalisation grid (M, K, UE speed) of DA-PPO against hover and the
  centralized benchmark with tau_c = 1, without re-training;
* ``scale``: a table of the planners that fit in time (hover, the centralized
  benchmark with tau_c = 1, DA-PPO, the receding horizon configured for scale,
  :attr:`Settings.scale_rh_policy`) at scale, (M, K) = (20, 1000) with moving
  UEs, over fewer runs (:attr:`Settings.scale_runs` x
  :attr:`Settings.scale_steps`: 3 x 100 by default; ``--quick``: (M, K) =
  (4, 40), 2 x 20).

Beyond the paper, figures 4-6 also show the receding-horizon optimizer and the
demand bound (the total demand of the active UEs, which no planner can exceed).

Every experiment's config starts from ``ScenarioConfig.preset(Settings.preset)``
(``paper``, the default, is ``ScenarioConfig()``: its sweeps, fingerprints and commands
are those of before presets existed; another preset adds ``--preset`` to the printed
``mapopt compare`` commands). :attr:`Settings.extra_policies` adds planners to the table
and the grid (``mapopt robustness`` adds the DA-PPO retrained on the realistic model).

``DIR/results.md`` describes each figure, its CSV, the command and seed that
produced it, and the table; its prose is ``report_template.md`` beside this
module, filled from the results. ``DIR/reproduce.json`` holds the settings and
the wall time of each experiment. Links are relative (``figures/...``), so a
full run's output becomes the project's document with
``cp DIR/results.md docs/results.md && cp -r DIR/figures docs/figures``.

Sizes: the defaults are the paper's (50 deployments, 1000 slots; figure 4 over
300 slots; the grid 20 deployments of 300 slots per cell). The CPU time is
estimated first (:class:`CostModel`; ``--estimate`` prints only that);
:func:`quick_settings` (``--quick``) is a smoke test of every figure at tiny
sizes. Measured wall times of both are in ``docs/performance.md``.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import functools
import importlib.resources
import io
import math
import os
import platform
import re
import shlex
import string
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from baselines.receding_horizon import SCALE_OPTIONS
from evaluation.cost import COST_MODEL, CostModel
from evaluation.cost import format_duration as _duration
from evaluation.harness import Summary, cores, planner_identity, run_sweep
from evaluation.policies import (
    LEARNED,
    PolicyError,
    PolicySpec,
    parse_policies,
    parse_policy,
    render_policy,
)
from evaluation.stats import FAILS, HOLDS, at_least, paired
from evaluation.store import dumps_json, load_run, run_is_stored, run_paths
from mapopt.config import MAX_COUNT, MAX_SLOTS, PRESETS, MobilityConfig, ScenarioConfig
from mapopt.storage import as_path, atomic_write, make_directory
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS
from mapopt.validation import (
    REJECT,
    AnyOf,
    Boolean,
    Constraint,
    InstanceOf,
    Integer,
    Options,
    Validated,
    Vector,
    invalid,
    invalid_type,
    validate,
)

FIGURE_KEYS = ("3", "4", "5", "6", "extra", "scale")
"""What ``--figures`` may name: the paper's figure numbers, and ``extra``."""
_FIGURES_ALLOWED = (
    f"a comma-separated list of {', '.join(FIGURE_KEYS)} (the paper's figure numbers: "
    "its Figs. 1-2 are diagrams), each once"
)
_UE_SPEED = MobilityConfig._parameter_constraints["ue_speed_mps"]
SCENARIOS = ("static", "moving")
"""The UE scenarios of :func:`scenario_config` (``mapopt compare --scenario``)."""
TAU_VALUES = (1, 10, 50, 200, 1000)
"""The clustering periods tau_c of figure 6 (and of the table)."""
DEFAULT_DA_POLICY = "da-ppo"
"""DA-PPO as drawn: the shipped checkpoint acting greedily (argmax, the paper's Algorithm 2).
The paper-faithful agent was drawn sampled, because its argmax stalled in a few deployments
(two MAPs mirroring each other); the shipped agent, which reads the link state, does not,
and its argmax is as good as sampling or better (learned/README.md). The table has both
modes, and ``docs/results.md`` the numbers."""
DEFAULT_SA_POLICY = "sa-ppo"
"""SA-PPO as drawn: greedy, as DA-PPO (the shipped recipe's argmax does not stall)."""
DEFAULT_PAPER_POLICIES = (
    "da-ppo-paper:greedy=false",
    "da-ppo-paper",
    "sa-ppo-paper:greedy=false",
    "sa-ppo-paper",
)
"""The paper-faithful DA-PPO and SA-PPO (position messages only, trained on static UEs) in
the table, both execution modes, so that the shipped agents' numbers stand beside the
paper's."""
DEFAULT_RH_POLICY = "receding-horizon"
DEFAULT_SCALE_RH_POLICY = render_policy("receding-horizon", SCALE_OPTIONS)
DEFAULT_PRESET = "paper"
"""The scenario preset of a reproduction without ``--preset``: ``ScenarioConfig()``."""
PRESET_DESCRIPTIONS = {
    "paper": "the paper's model (`ScenarioConfig()`)",
    "realistic": "the paper's model with spatially consistent shadowing, the MBS band shared "
    "among its UEs, the TR 36.777 UMi-AV air-to-ground model and MAPs at 25 m or higher "
    "(docs/model.md, section 20)",
}
"""One line per preset of :data:`mapopt.config.PRESETS`, for the reports."""
CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "learned" / "checkpoints"
DEFAULT_DA_METRICS = CHECKPOINT_DIR / "da-ppo-metrics.csv"
DEFAULT_SA_METRICS = CHECKPOINT_DIR / "sa-ppo-metrics.csv"
SMOOTHING_WINDOW = 5
"""Moving-average window (training updates) of figure 3."""
MBPS_PER_GBPS = BPS_PER_GBPS / BPS_PER_MBPS
"""Scores are in Mbps, figures and prose in Gbps."""


# -- settings ------------------------------------------------------------------------------

_POLICY_STRING = InstanceOf(str, "a policy string")
_PATH = InstanceOf((str, os.PathLike), "a path")


class _FigureList(Constraint):
    """A figure selection (see :func:`parse_figures`), stored as a tuple of keys."""

    def convert(self, value: Any) -> Any:
        try:
            return parse_figures(value)
        except (TypeError, ValueError):
            return REJECT

    def describe(self) -> str:
        return _FIGURES_ALLOWED


@dataclass(frozen=True)
class Settings(Validated):
    """Sizes and choices of one reproduction (the defaults are the paper's sizes)."""

    runs: int = 50
    """Seeded deployments per planner in figures 4-6 and the table (paper: 50)."""
    steps: int = 1000
    """Slots of the long moving experiment (figures 5, 6, the table; paper: t in [0, 1000])."""
    fig4_steps: int = 300
    """Slots of figure 4's static and moving experiments."""
    grid_runs: int = 20
    grid_steps: int = 300
    grid_maps: tuple[int, ...] = (2, 4, 6)
    grid_ues: tuple[int, ...] = (10, 50, 100)
    grid_speeds: tuple[float, ...] = (0.8, 3.0)
    scale_maps: int = 20
    scale_ues: int = 1000
    """(M, K) of the table at scale (moving UEs at 0.8 m/s)..."""
    scale_runs: int = 3
    scale_steps: int = 100
    """... its runs and slots: fewer than the paper's, as one run there costs minutes."""
    seed: int = 0
    preset: str = DEFAULT_PRESET
    """``ScenarioConfig.preset(preset)`` is every experiment's base config (the paper's:
    ``ScenarioConfig()``)."""
    extra_policies: tuple[str, ...] = ()
    """More planners for the table of every planner and the generalisation grid (e.g. a
    DA-PPO retrained on another preset, ``da-ppo-realistic``)."""
    paper_policies: tuple[str, ...] = DEFAULT_PAPER_POLICIES
    """The paper-faithful learned agents, in the table of every planner beside the shipped
    ones (``()``: leave them out)."""
    jobs: int = -1
    """Runs at once (joblib processes; -1: all cores; 1: in this process)."""
    figures: tuple[str, ...] = FIGURE_KEYS
    da_policy: str = DEFAULT_DA_POLICY
    sa_policy: str = DEFAULT_SA_POLICY
    rh_policy: str = DEFAULT_RH_POLICY
    scale_rh_policy: str = DEFAULT_SCALE_RH_POLICY
    """The receding horizon of the table at scale: the optimizer configured for
    (20, 1000) (:data:`baselines.receding_horizon.SCALE_OPTIONS`), so that it decides
    within half a slot there."""
    da_metrics: str = str(DEFAULT_DA_METRICS)
    sa_metrics: str = str(DEFAULT_SA_METRICS)
    quick: bool = False
    """Marks a smoke-test run (the sizes are then those of :func:`quick_settings`)."""

    _parameter_constraints: ClassVar[dict[str, Constraint]] = {
        # the bounds of ScenarioConfig's own fields (docs/model.md section 2.1): an
        # absurd size is refused here, before an estimate or a sweep is attempted
        "runs": Integer(1, MAX_COUNT),
        "steps": Integer(1, MAX_SLOTS),
        "fig4_steps": Integer(1, MAX_SLOTS),
        "grid_runs": Integer(1, MAX_COUNT),
        "grid_steps": Integer(1, MAX_SLOTS),
        "grid_maps": Vector(None, Integer(1, MAX_COUNT)),
        "grid_ues": Vector(None, Integer(1, MAX_COUNT)),
        "grid_speeds": Vector(None, _UE_SPEED),
        "scale_maps": Integer(1, MAX_COUNT),
        "scale_ues": Integer(1, MAX_COUNT),
        "scale_runs": Integer(1, MAX_COUNT),
        "scale_steps": Integer(1, MAX_SLOTS),
        "seed": Integer(0),
        "preset": Options(PRESETS),
        "extra_policies": Vector(None, _POLICY_STRING),
        "paper_policies": Vector(None, _POLICY_STRING),
        "jobs": AnyOf(Integer(1), Options((-1,))),
        "da_policy": _POLICY_STRING,
        "sa_policy": _POLICY_STRING,
        "rh_policy": _POLICY_STRING,
        "scale_rh_policy": _POLICY_STRING,
        "da_metrics": _PATH,
        "sa_metrics": _PATH,
        "quick": Boolean(),
        "figures": _FigureList(),
    }
    _POLICY_KINDS: ClassVar[tuple[tuple[str, tuple[str, ...]], ...]] = (
        ("da_policy", ("da-ppo", "da-ppo-paper")),
        ("sa_policy", ("sa-ppo", "sa-ppo-paper")),
        ("rh_policy", ("receding-horizon",)),
        ("scale_rh_policy", ("receding-horizon",)),
    )
    """Which planners each policy setting may name."""

    def _check(self) -> None:
        for name in ("grid_maps", "grid_ues", "grid_speeds"):
            if not getattr(self, name):
                raise invalid(name, getattr(self, name), "a non-empty list")
        for name, kind in self._POLICY_KINDS:
            value = getattr(self, name)
            try:
                given = parse_policy(value).name
            except PolicyError as err:
                raise PolicyError(f"{name}: {err}") from None
            if given not in kind:
                raise invalid(name, value, f"a {' or '.join(kind)} policy string")
        for field_name in ("extra_policies", "paper_policies"):
            for value in getattr(self, field_name):
                try:
                    parse_policy(value)
                except PolicyError as err:
                    raise PolicyError(f"{field_name}: {err}") from None

    def replace(self, **changes: Any) -> Settings:
        return dataclasses.replace(self, **changes)


_SETTINGS = InstanceOf(Settings, "a reproduce Settings")


def quick_settings(**changes: Any) -> Settings:
    """The ``--quick`` sizes: a smoke test of every figure, a few short runs each."""
    base = Settings(
        runs=2,
        steps=60,
        fig4_steps=60,
        grid_runs=2,
        grid_steps=30,
        grid_maps=(2, 4),
        grid_ues=(10, 50),
        grid_speeds=(3.0,),
        scale_maps=4,
        scale_ues=40,
        scale_runs=2,
        scale_steps=20,
        quick=True,
    )
    return base.replace(**changes)


def parse_figures(figures: str | Iterable[str]) -> tuple[str, ...]:
    """The figure keys of ``"3,4,extra"`` (or a sequence of keys), in :data:`FIGURE_KEYS` order.

    >>> parse_figures("extra, 4")
    ('4', 'extra')
    >>> parse_figures("7")
    Traceback (most recent call last):
    ...
    ValueError: figures='7' is invalid: must be a comma-separated list of 3, 4, 5, 6, ...scale ...
    """
    if isinstance(figures, str):
        items = figures.split(",")
    elif isinstance(figures, Iterable):
        items = list(figures)
    else:
        raise invalid_type("figures", figures, _FIGURES_ALLOWED)
    keys = [str(item).strip().lower() for item in items]
    if not keys or any(k not in FIGURE_KEYS for k in keys) or len(set(keys)) != len(keys):
        raise invalid("figures", figures, _FIGURES_ALLOWED)
    return tuple(k for k in FIGURE_KEYS if k in keys)


# -- policies ------------------------------------------------------------------------------


def centralized_policy(tau_c: int) -> str:
    """The policy string of the centralized benchmark re-clustering every ``tau_c`` slots."""
    return "centralized" if tau_c == 1 else f"centralized:tau={tau_c}"


def _tau_c(spec: PolicySpec) -> int:
    """The clustering period of a centralized policy (its planner's default: 1)."""
    return int(spec.options.get("tau_c", 1))


def _greedy_twin(policy: str) -> str | None:
    """The other execution mode (argmax / sampled) of a learned policy string, else None.

    >>> _greedy_twin("da-ppo"), _greedy_twin("sa-ppo:greedy=false"), _greedy_twin("hover")
    ('da-ppo:greedy=false', 'sa-ppo', None)
    """
    spec = parse_policy(policy)
    if spec.name not in LEARNED:
        return None
    options = dict(spec.options)
    if options.pop("greedy", True):
        options["greedy"] = False
    return render_policy(spec.name, options)


def _unique(items: Iterable[str | None]) -> tuple[str, ...]:
    out: list[str] = []
    for item in items:
        if item is not None and item not in out:
            out.append(item)
    return tuple(out)


def fig4_policies(s: Settings) -> tuple[str, ...]:
    return (centralized_policy(200), s.da_policy, s.rh_policy)


def fig4_sweep_policies(s: Settings) -> tuple[str, ...]:
    """Figure 4's planners, and what :func:`learned_goals` needs beside them: the
    centralized benchmark with tau_c = 1 and DA-PPO's other execution mode."""
    return _unique([*fig4_policies(s), centralized_policy(1), _greedy_twin(s.da_policy)])


def fig5_policies(s: Settings) -> tuple[str, ...]:
    return (centralized_policy(1), centralized_policy(200), s.da_policy, s.rh_policy)


def fig6_policies(s: Settings) -> tuple[str, ...]:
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
            *s.paper_policies,
            *s.extra_policies,
        ]
    )


def grid_policies(s: Settings) -> tuple[str, ...]:
    return _unique([s.da_policy, "hover", centralized_policy(1), *s.extra_policies])


def scale_policies(s: Settings) -> tuple[str, ...]:
    """The planners of the table at scale: those whose runs there fit in time."""
    validate("s", s, _SETTINGS)
    return ("hover", centralized_policy(1), s.da_policy, s.scale_rh_policy)


def label(policy: str) -> str:
    """A readable name of a policy string for legends and tables.

    >>> label("centralized:tau=200"), label("da-ppo:greedy=false"), label("receding-horizon")
    ('Centralized Ben. (τc = 200)', 'DA-PPO (sampled)', 'Receding horizon')
    >>> label("da-ppo-realistic:greedy=false")
    'DA-PPO retrained, realistic (sampled)'
    """
    spec = parse_policy(policy)
    opts = spec.options
    if spec.name == "centralized":
        return f"Centralized Ben. (τc = {_tau_c(spec)})"
    mode = "greedy" if opts.get("greedy", True) else "sampled"
    if spec.name == "da-ppo-realistic":
        return f"DA-PPO retrained, realistic ({mode})"
    if spec.name in ("da-ppo-paper", "sa-ppo-paper"):
        return f"{spec.name.removesuffix('-paper').upper()} paper ({mode})"
    if spec.name in ("da-ppo", "sa-ppo"):
        extra = ", own checkpoint" if "checkpoint" in opts else ""
        return f"{spec.name.upper()} ({mode}{extra})"
    if spec.name == "receding-horizon":
        given = ", ".join(f"{k}={v}" for k, v in opts.items())
        return "Receding horizon" + (f" ({given})" if given else "")
    return {"hover": "Hover", "random": "Random"}.get(spec.name, policy)


DEMAND_LABEL = "Demand bound (total demand)"


# -- experiments -------------------------------------------------------------------------


def scenario_config(
    scenario: str,
    steps: int,
    maps: int = 3,
    ues: int = 25,
    speed_mps: float = 0.8,
    preset: str = DEFAULT_PRESET,
) -> ScenarioConfig:
    """The config ``mapopt compare --preset P --scenario S --maps M --ues K --ue-speed-mps V
    --steps T`` uses (area 200 m, full band on the MAP tier), so that its sweeps and ours
    are interchangeable."""
    scenario = validate("scenario", scenario, Options(SCENARIOS))
    steps = validate("steps", steps, Integer(1, MAX_SLOTS))
    # MobilityConfig's own constraint, named here by this function's argument
    speed_mps = validate("speed_mps", speed_mps, _UE_SPEED)
    return ScenarioConfig.preset(preset).replace(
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
    preset: str = DEFAULT_PRESET
    """The ``ScenarioConfig.preset`` its config starts from."""

    @property
    def config(self) -> ScenarioConfig:
        return scenario_config(
            self.scenario, self.steps, self.maps, self.ues, self.speed_mps, self.preset
        )

    def compare_command(self, out_dir: str | os.PathLike) -> str:
        """The ``mapopt compare`` command that runs (and resumes) the same sweep."""
        # the paper's commands stay as they were: --preset only where it changes the config
        preset = {} if self.preset == DEFAULT_PRESET else {"--preset": self.preset}
        options = {
            **preset,
            "--scenario": self.scenario,
            "--maps": self.maps,
            "--ues": self.ues,
            "--ue-speed-mps": f"{self.speed_mps:g}",
            "--runs": self.runs,
            "--steps": self.steps,
            "--seed": self.seed,
            "--policies": ",".join(self.policies),
            "--out": Path(out_dir) / "sweeps" / self.name,
        }
        argv = [str(x) for pair in options.items() for x in pair]
        return shlex.join(["mapopt", "compare", *argv, "--no-plots"])


FIG4_SWEEPS = ("fig4-static", "fig4-moving")
"""Figure 4's sweeps (static and moving UEs)."""
LONG_SWEEP = "moving-long"
"""The long moving sweep of figures 5 and 6 and the table."""


def grid_name(maps: int, ues: int, speed: float) -> str:
    return f"grid-M{maps}-K{ues}-v{speed:g}"


def scale_name(s: Settings) -> str:
    """The sweep of the table at scale, named by its size."""
    return f"scale-M{s.scale_maps}-K{s.scale_ues}"


def plan(s: Settings) -> list[Experiment]:
    """The experiments (sweeps) the selected figures need, in the order they run."""
    validate("s", s, _SETTINGS)
    out: list[Experiment] = []
    if "4" in s.figures:
        for name in FIG4_SWEEPS:
            scenario = name.removeprefix("fig4-")
            policies = fig4_sweep_policies(s)
            out.append(
                Experiment(
                    name, scenario, 3, 25, 0.8, policies, s.runs, s.fig4_steps, s.seed, s.preset
                )
            )
    long_policies: list[str] = []
    if "5" in s.figures:
        long_policies += fig5_policies(s)
    if "6" in s.figures:
        long_policies += fig6_policies(s)
    if "extra" in s.figures:
        long_policies += table_policies(s)
    if long_policies:
        # the table's order when it is drawn, else the figures'
        order = table_policies(s) if "extra" in s.figures else _unique(long_policies)
        policies = tuple(p for p in order if p in long_policies)
        out.append(
            Experiment(
                LONG_SWEEP, "moving", 3, 25, 0.8, policies, s.runs, s.steps, s.seed, s.preset
            )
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
                            s.preset,
                        )
                    )
    if "scale" in s.figures:
        out.append(
            Experiment(
                scale_name(s),
                "moving",
                s.scale_maps,
                s.scale_ues,
                0.8,
                scale_policies(s),
                s.scale_runs,
                s.scale_steps,
                s.seed,
                s.preset,
            )
        )
    return out


# -- cost estimate -------------------------------------------------------------------------


def _identity(policy: str, known: dict[str, Any]) -> Any:
    """The planner identity of ``policy`` (built once per estimate; None if it cannot be
    built: the sweep reports that)."""
    if policy not in known:
        try:
            known[policy] = planner_identity(parse_policy(policy).make())
        except PolicyError:
            known[policy] = None
    return known[policy]


def estimate(
    experiments: Sequence[Experiment],
    out_dir: str | os.PathLike,
    jobs: int,
    model: CostModel = COST_MODEL,
) -> dict[str, Any]:
    """Runs still to compute, their CPU seconds, and the wall seconds with ``jobs`` at once."""
    out = as_path("out_dir", out_dir)
    if isinstance(experiments, str) or not isinstance(experiments, Iterable):
        raise invalid_type("experiments", experiments, "a list of Experiment (plan's)")
    experiments = list(experiments)
    for i, exp in enumerate(experiments):
        validate(f"experiments[{i}]", exp, InstanceOf(Experiment))
    jobs = validate("jobs", jobs, AnyOf(Integer(1), Options((-1,))))
    validate("model", model, InstanceOf(CostModel))
    per_exp: dict[str, float] = {}
    pending_per_exp: dict[str, int] = {}
    identities: dict[str, Any] = {}
    total = 0
    for exp in experiments:
        cpu = 0.0
        pending = 0
        static = exp.scenario == "static"
        for policy in exp.policies:
            cost = model.run_cpu_s(policy, exp.maps, exp.ues, exp.steps, exp.speed_mps, static)
            identity = _identity(policy, identities)
            sweep = out / "sweeps" / exp.name
            # look only at the records there are: a sweep of a million runs not yet started
            # costs no million look-ups
            runs_dir = run_paths(sweep, policy, 0)[1].parent
            names = {p.name for p in runs_dir.glob("run_*.json")} if runs_dir.is_dir() else set()
            runs = [int(n[4:-5]) for n in names if n[4:-5].isdigit()]
            stored = sum(
                1
                for r in runs
                if r < exp.runs
                and run_paths(sweep, policy, r)[1].name in names
                and run_is_stored(sweep, policy, r, identity)
            )
            total += exp.runs
            pending += exp.runs - stored
            cpu += cost * (exp.runs - stored)
        per_exp[exp.name], pending_per_exp[exp.name] = cpu, pending
    parallel = cores() if jobs == -1 else min(jobs, cores())
    wall = model.reproduce_start_s
    # parallel sweeps run one experiment at a time: a small one cannot fill every core
    for exp in experiments:
        at_once = max(1, min(parallel, pending_per_exp[exp.name] or 1))
        wall += per_exp[exp.name] / at_once + model.sweep_s
    return {
        "runs_total": total,
        "runs_pending": sum(pending_per_exp.values()),
        "cpu_s": sum(per_exp.values()),
        "wall_s": wall,
        "parallel": parallel,
        "per_experiment_cpu_s": per_exp,
    }


# -- small helpers -------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value)) if math.isfinite(value) else "nan"
    return str(value)


def write_csv(
    path: Path,
    header: Sequence[str],
    rows: Iterable[Sequence[Any]],
    *,
    root: str | os.PathLike,
) -> Path:
    """A CSV written atomically to ``path`` through :mod:`mapopt.storage`, every directory
    from ``root`` (the output directory) down walked without following a link."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_fmt(v) for v in row])
    text = buf.getvalue()
    atomic_write(path, lambda f: f.write(text), binary=False, root=root)
    return path


def write_text(path: Path, text: str, *, root: str | os.PathLike) -> Path:
    """``text`` written atomically to ``path`` through :mod:`mapopt.storage` (``root``: the
    output directory the write must stay in: every directory from it down is walked without
    following a link, and a link at the name is replaced, not followed)."""
    atomic_write(path, lambda f: f.write(text), binary=False, root=root)
    return path


def _gbps(rate_mbps: Any) -> Any:
    """A rate (or array of rates) in Mbps, in Gbps."""
    return rate_mbps / MBPS_PER_GBPS


def _nan(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def demand_per_slot_mbps(summary: Summary) -> np.ndarray:
    """(T,) total demand of the active UEs, mean across runs (the same for every planner)."""
    policy = next(iter(summary.policies))
    demand_bps = np.stack(
        [load_run(summary.out_dir, policy, r)["total_demand_bps"] for r in range(summary.runs)]
    )
    return demand_bps.mean(axis=0) / BPS_PER_MBPS


def _colour_map(policies: Sequence[str]) -> dict[str, Any]:
    from evaluation.plots import policy_colours  # the same colours as mapopt compare's figures

    return policy_colours(policies)


def _line_style(policy: str) -> str:
    """Dash-dot for the optimizer beyond the paper, solid for the paper's planners."""
    return "-." if parse_policy(policy).name == "receding-horizon" else "-"


def _draw_rate(ax: Any, summary: Summary, policies: Sequence[str], colours: dict[str, Any]):
    from evaluation.plots import draw_band, time_label

    for p in policies:
        cols = summary.per_slot[p]
        mean, ci = _gbps(cols["sum_rate_mbps_mean"]), _gbps(cols["sum_rate_mbps_ci95"])
        draw_band(ax, mean, ci, colours[p], label=label(p), ls=_line_style(p))
    demand = _gbps(demand_per_slot_mbps(summary))
    ax.plot(np.arange(demand.size), demand, color="k", lw=1.0, ls="--", label=DEMAND_LABEL)
    ax.set_xlabel(time_label(summary.config))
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


_PER_SLOT_HEADER = tuple(
    "policy planner t sum_rate_mbps_mean sum_rate_mbps_ci95 load_mean coverage_mean "
    "demand_mbps_mean".split()
)


# -- figures -------------------------------------------------------------------------------


def figure3(s: Settings, fig_dir: Path) -> dict[str, Path]:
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
        sources,
        fig_dir / "fig3_learning.png",
        window=SMOOTHING_WINDOW,
        d0_delta=ref,
        root=fig_dir.parent,
    )
    csv_path = write_csv(
        fig_dir / "fig3_learning.csv",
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
        root=fig_dir.parent,
    )
    return {"fig3_png": Path(png), "fig3_csv": csv_path}


def _trailing_mean(y: np.ndarray, window: int = SMOOTHING_WINDOW) -> np.ndarray:
    c = np.cumsum(np.insert(np.asarray(y, float), 0, 0.0))
    idx = np.arange(1, y.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def figure4(s: Settings, static: Summary, moving: Summary, fig_dir: Path) -> dict[str, Path]:
    """R(t), static and moving UEs: centralized tau_c = 200, DA-PPO, receding horizon, demand."""
    from evaluation.plots import legend_below, new_figure, save_png

    policies = list(fig4_policies(s))
    colours = _colour_map(policies)
    fig = new_figure(11, 4.2)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, (name, summary) in zip(axes, (("Static", static), ("Moving", moving)), strict=True):
        _draw_rate(ax, summary, policies, colours)
        ax.set_title(f"{name} UEs: mean of {summary.runs} deployments, 95 % CI")
    legend_below(fig, *axes[0].get_legend_handles_labels())
    png = save_png(fig, fig_dir / "fig4_sum_rate_static_moving.png", root=fig_dir.parent)
    rows = [
        *_per_slot_rows(static, policies, ("static",)),
        *_per_slot_rows(moving, policies, ("moving",)),
    ]
    csv_path = write_csv(
        fig_dir / "fig4_sum_rate_static_moving.csv",
        ("scenario", *_PER_SLOT_HEADER),
        rows,
        root=fig_dir.parent,
    )
    return {"fig4_png": png, "fig4_csv": csv_path}


def figure5(s: Settings, long: Summary, fig_dir: Path) -> dict[str, Path]:
    """R(t) over the long moving episode (tau_c = 1, 200, DA-PPO, receding horizon), and L(t)."""
    from evaluation.plots import draw_band, legend_right, new_figure, save_png, time_label

    policies = list(fig5_policies(s))
    colours = _colour_map(policies)
    fig = new_figure(11, 7)
    ax_r, ax_l = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    _draw_rate(ax_r, long, policies, colours)
    ax_r.set_xlabel("")
    ax_r.set_title(f"Moving UEs: mean of {long.runs} deployments, 95 % CI")
    legend_right(ax_r)
    for p in policies:
        cols = long.per_slot[p]
        ci = cols.get("load_ci95", np.full(cols["load_mean"].shape, np.nan))
        draw_band(ax_l, cols["load_mean"], ci, colours[p], label=label(p), ls=_line_style(p))
    ax_l.set_ylabel("MAP load L(t) = mean_i L_i(t)\n[fraction of UEs]")
    ax_l.set_xlabel(time_label(long.config))
    ax_l.set_ylim(bottom=0)
    ax_l.grid(alpha=0.3)
    png = save_png(fig, fig_dir / "fig5_sum_rate_long.png", root=fig_dir.parent)
    csv_path = write_csv(
        fig_dir / "fig5_sum_rate_long.csv",
        _PER_SLOT_HEADER,
        _per_slot_rows(long, policies),
        root=fig_dir.parent,
    )
    return {"fig5_png": png, "fig5_csv": csv_path}


def figure6(s: Settings, long: Summary, fig_dir: Path) -> dict[str, Path]:
    """Time-averaged R against tau_c (centralized), DA-PPO and receding horizon as lines."""
    from evaluation.plots import legend_right, new_figure, save_png

    cent = [centralized_policy(t) for t in TAU_VALUES]
    colours = _colour_map([*cent, s.da_policy, s.rh_policy])
    fig = new_figure(10.5, 4.5)
    ax = fig.add_subplot()
    x = np.arange(len(TAU_VALUES))
    means = _gbps(np.array([long.policies[p].sum_rate_mbps for p in cent]))
    cis = _gbps(np.array([_nan(long.policies[p].ci95_mbps) for p in cent]))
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
    for p in (s.da_policy, s.rh_policy):
        mean = _gbps(long.policies[p].sum_rate_mbps)
        ci = _gbps(_nan(long.policies[p].ci95_mbps))
        ax.axhline(mean, color=colours[p], lw=1.6, ls=_line_style(p), label=label(p), zorder=3)
        if math.isfinite(ci):
            ax.axhspan(mean - ci, mean + ci, color=colours[p], alpha=0.18, lw=0, zorder=1)
    demand_mbps = long.policies[cent[0]].demand_mbps
    ax.axhline(_gbps(demand_mbps), color="k", lw=1.0, ls="--", label=DEMAND_LABEL, zorder=3)
    ax.set_xticks(x, [str(t) for t in TAU_VALUES])
    ax.set_xlabel("clustering period τc [slots]")
    ax.set_ylabel("time-averaged sum-rate R [Gbps]")
    ax.set_title(f"Moving UEs, {long.steps} slots, mean of {long.runs} deployments with 95 % CI")
    ax.set_ylim(0, _gbps(demand_mbps) * 1.08)
    ax.grid(alpha=0.3, axis="y", zorder=0)
    legend_right(ax)
    png = save_png(fig, fig_dir / "fig6_sum_rate_vs_tau.png", root=fig_dir.parent)
    rows = []
    for p in [*cent, s.da_policy, s.rh_policy]:
        spec = parse_policy(p)
        tau_c = _tau_c(spec) if spec.name == "centralized" else None
        sc = long.policies[p]
        rows.append([p, label(p), tau_c, sc.sum_rate_mbps, sc.ci95_mbps, sc.runs])
    rows.append(["demand", DEMAND_LABEL, None, demand_mbps, None, None])
    csv_path = write_csv(
        fig_dir / "fig6_sum_rate_vs_tau.csv",
        ("policy", "planner", "tau_c", "sum_rate_mbps", "ci95_mbps", "runs"),
        rows,
        root=fig_dir.parent,
    )
    return {"fig6_png": png, "fig6_csv": csv_path}


TABLE_HEADER = tuple(
    "planner policy sum_rate_mbps ci95_mbps worst_run_sum_rate_mbps served_fraction "
    "coverage load decision_ms decision_ms_p95 violations solver_failures runs steps".split()
)


def table(s: Settings, long: Summary, fig_dir: Path) -> dict[str, Path]:
    """Every planner on the long moving experiment: CSV and markdown."""
    csv_path, md_path = _planner_table(long, table_policies(s), fig_dir / "table_planners")
    return {"table_csv": csv_path, "table_md": md_path}


def scale_table(s: Settings, summary: Summary, fig_dir: Path) -> dict[str, Path]:
    """The planners of :func:`scale_policies` at (scale_maps, scale_ues): CSV and markdown."""
    csv_path, md_path = _planner_table(summary, scale_policies(s), fig_dir / "table_scale")
    return {"scale_csv": csv_path, "scale_md": md_path}


def _planner_table(summary: Summary, policies: Sequence[str], stem: Path) -> tuple[Path, Path]:
    """``stem``.csv (:data:`TABLE_HEADER`) and ``stem``.md (:func:`table_markdown`)."""
    rows = []
    for p in policies:
        sc = summary.policies[p]
        worst_mbps = min(sc.per_run_sum_rate_mbps)
        row = {"planner": label(p), "policy": p, "worst_run_sum_rate_mbps": worst_mbps}
        row["steps"] = summary.steps
        rows.append([row[c] if c in row else getattr(sc, c) for c in TABLE_HEADER])
    csv_path = write_csv(stem.with_suffix(".csv"), TABLE_HEADER, rows, root=stem.parent.parent)
    md_path = write_text(
        stem.with_suffix(".md"), table_markdown(summary, policies) + "\n", root=stem.parent.parent
    )
    return csv_path, md_path


def table_markdown(long: Summary, policies: Sequence[str]) -> str:
    demand_mbps = long.policies[policies[0]].demand_mbps
    lines = [
        "| planner | policy string | R [Mbps] | ±95 % CI | worst run [Mbps] | served fraction "
        "| MAP load | MAP coverage | ms per decision | p95 ms | violations |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in policies:
        sc = long.policies[p]
        ci = "n/a" if sc.ci95_mbps is None else f"{sc.ci95_mbps:.0f}"
        served = "n/a" if sc.served_fraction is None else f"{sc.served_fraction:.3f}"
        lines.append(
            f"| {label(p)} | `{p}` | {sc.sum_rate_mbps:.0f} | {ci} | "
            f"{min(sc.per_run_sum_rate_mbps):.0f} | {served} | {sc.load:.3f} | "
            f"{sc.coverage:.3f} | {sc.decision_ms:.2f} | {sc.decision_ms_p95:.2f} | "
            f"{sc.violations} |"
        )
    lines.append(f"| {DEMAND_LABEL} | | {demand_mbps:.0f} | | | 1 | | | | | |")
    return "\n".join(lines)


GRID_HEADER = tuple(
    "maps ues speed_mps planner policy sum_rate_mbps ci95_mbps served_fraction "
    "coverage decision_ms ratio_to_centralized demand_mbps runs steps".split()
)


def grid(s: Settings, summaries: dict[tuple[int, int, float], Summary], fig_dir: Path):
    """Generalisation grid: DA-PPO, hover and centralized tau_c = 1 per (M, K, speed)."""
    from evaluation.plots import legend_below, new_figure, save_png

    policies = list(grid_policies(s))
    ref = centralized_policy(1)
    rows = []
    for (m, k, v), summary in summaries.items():
        base = summary.policies[ref].sum_rate_mbps
        for p in policies:
            sc = summary.policies[p]
            ratio = sc.sum_rate_mbps / base if base > 0 else None
            row = {"maps": m, "ues": k, "speed_mps": v, "planner": label(p), "policy": p}
            row.update(ratio_to_centralized=ratio, steps=summary.steps)
            rows.append([row[c] if c in row else getattr(sc, c) for c in GRID_HEADER])
    csv_path = write_csv(
        fig_dir / "grid_generalisation.csv", GRID_HEADER, rows, root=fig_dir.parent
    )
    colours = _colour_map(policies)
    speeds, maps_, ues = s.grid_speeds, s.grid_maps, s.grid_ues
    fig = new_figure(3.6 * len(maps_) + 0.6, 3.2 * len(speeds) + 0.6)
    axes = np.atleast_2d(fig.subplots(len(speeds), len(maps_), squeeze=False))
    width = 0.8 / len(policies)
    for a, v in enumerate(speeds):
        for b, m in enumerate(maps_):
            ax = axes[a, b]
            x = np.arange(len(ues))
            cell = [summaries[(m, k, v)] for k in ues]
            for j, p in enumerate(policies):
                means = np.array([c.policies[p].sum_rate_mbps for c in cell])
                cis = np.array([_nan(c.policies[p].ci95_mbps) for c in cell])
                ax.bar(
                    x + (j - (len(policies) - 1) / 2) * width,
                    _gbps(means),
                    width,
                    yerr=_gbps(np.where(np.isfinite(cis), cis, 0.0)),
                    capsize=2,
                    error_kw={"ecolor": "0.25", "elinewidth": 0.8},
                    color=colours[p],
                    label=label(p),
                )
            demand = [_gbps(c.policies[ref].demand_mbps) for c in cell]
            ax.hlines(demand, x - 0.45, x + 0.45, colors="k", linestyles="--", lw=1.0)
            ax.plot([], [], "k--", lw=1.0, label=DEMAND_LABEL)
            ax.set_xticks(x, [f"K={k}" for k in ues])
            ax.set_title(f"M = {m}, UEs at {v:g} m/s", fontsize="medium")
            ax.grid(alpha=0.3, axis="y")
            ax.set_ylim(bottom=0)
            if b == 0:
                ax.set_ylabel("time-averaged R [Gbps]")
    legend_below(fig, *axes[0, 0].get_legend_handles_labels())
    fig.suptitle(
        "Generalisation without re-training\n(DA-PPO trained with M = 3, K = 25 only)",
        fontsize="medium",
    )
    png = save_png(fig, fig_dir / "grid_generalisation.png", root=fig_dir.parent)
    md = grid_markdown(s, summaries)
    md_path = write_text(fig_dir / "grid_generalisation.md", md + "\n", root=fig_dir.parent)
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
            ci = "" if sc.ci95_mbps is None else f" ± {sc.ci95_mbps:.0f}"
            cells.append(f"{sc.sum_rate_mbps:.0f}{ci}")
        base = summary.policies[ref].sum_rate_mbps
        da = summary.policies[s.da_policy].sum_rate_mbps
        ratio = da / base if base > 0 else float("nan")
        lines.append(
            f"| {m} | {k} | {v:g} m/s | " + " | ".join(cells) + f" | {ratio:.2f} | "
            f"{summary.policies[ref].demand_mbps:.0f} |"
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
    sweeps_root: Path | None = None
    """The directory whose ``sweeps/`` holds the experiments (None: :attr:`out_dir`)."""

    def sweep_dir(self, name: str) -> Path:
        """Where the experiment ``name``'s sweep is: ``<sweeps root>/sweeps/<name>``."""
        return (self.out_dir if self.sweeps_root is None else self.sweeps_root) / "sweeps" / name


def check(s: Settings) -> None:
    """Fail before any run on what cannot work: missing metrics files, unknown planners or
    options. Builds no planner: each sweep builds its own before its first run."""
    validate("s", s, _SETTINGS)
    if "3" in s.figures:
        for flag, path in (("--da-metrics", s.da_metrics), ("--sa-metrics", s.sa_metrics)):
            if not Path(path).is_file():
                raise ValueError(f"{flag} {path}: no such file")
    needed = _unique(p for exp in plan(s) for p in exp.policies)
    for spec in parse_policies(list(needed)) if needed else []:
        spec.check_options()


def reproduce(
    s: Settings,
    out_dir: str | os.PathLike,
    *,
    progress: bool = True,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
    sweeps_root: str | os.PathLike | None = None,
) -> Reproduction:
    """Run the experiments of ``s.figures`` (resuming finished runs) and draw them into
    ``out_dir``; returns what was written. ``command``: the command line, for results.md.

    ``sweeps_root``: the directory whose ``sweeps/<name>`` holds each experiment's sweep
    (default ``out_dir``; ``mapopt robustness --paper-dir`` names an existing paper
    reproduction, so that its sweeps are resumed there). It is the write root of the
    sweeps: a link planted at ``sweeps`` or ``sweeps/<name>`` below it is refused
    (:class:`~mapopt.storage.UnsafePathError`), never followed.
    """
    validate("s", s, _SETTINGS)
    say = log if log is not None else (lambda text: print(text, file=sys.stderr, flush=True))
    started = time.perf_counter()
    check(s)
    out = as_path("out_dir", out_dir)
    root = out if sweeps_root is None else as_path("sweeps_root", sweeps_root)
    fig_dir = out / "figures"
    make_directory(fig_dir, root=out)  # a link planted at figures/ is refused, not followed
    experiments = plan(s)
    result = Reproduction(out, s, sweeps_root=None if sweeps_root is None else root)
    for exp in experiments:  # a link planted at sweeps/ or sweeps/<name>: refused up front
        make_directory(result.sweep_dir(exp.name), root=root)
    result.estimate = estimate(experiments, root, s.jobs)
    est = result.estimate
    say(
        f"mapopt reproduce: {len(experiments)} sweeps, {est['runs_pending']} of "
        f"{est['runs_total']} runs to compute; estimated {_duration(est['cpu_s'])} of CPU, "
        f"about {_duration(est['wall_s'])} with {est['parallel']} at once"
    )

    def finish() -> None:
        result.wall_s["total"] = time.perf_counter() - started
        write_report(result, command)

    if "3" in s.figures:
        t0 = time.perf_counter()
        result.files.update(figure3(s, fig_dir))
        result.wall_s["figure 3"] = time.perf_counter() - t0
        say(f"figure 3: {result.files['fig3_png']}")
    for exp in experiments:
        t0 = time.perf_counter()
        say(
            f"sweep {exp.name}: {len(exp.policies)} planners x {exp.runs} runs x "
            f"{exp.steps} slots (M={exp.maps}, K={exp.ues}, {exp.scenario}, "
            f"{exp.speed_mps:g} m/s)"
        )
        # checked again just before the sweep opens it (a link planted meanwhile is refused)
        sweep_dir = make_directory(result.sweep_dir(exp.name), root=root)
        result.summaries[exp.name] = run_sweep(
            exp.config,
            list(exp.policies),
            runs=exp.runs,
            steps=exp.steps,
            seed=exp.seed,
            out_dir=sweep_dir,
            jobs=s.jobs,
            progress=progress,
            plots=False,
            write_root=root,  # every write walks from here: a link planted later is refused
        )
        result.wall_s[exp.name] = time.perf_counter() - t0
        _draw_ready(s, result, fig_dir, say)
        finish()  # results.md grows as the figures come in
    finish()
    return result


def _draw_ready(s: Settings, result: Reproduction, fig_dir: Path, say) -> None:
    """Draw every figure whose sweeps are all done and that is not drawn yet."""
    done, files = result.summaries, result.files
    if "4" in s.figures and "fig4_png" not in files and set(FIG4_SWEEPS) <= set(done):
        files.update(figure4(s, *(done[n] for n in FIG4_SWEEPS), fig_dir))
        say(f"figure 4: {files['fig4_png']}")
    if LONG_SWEEP in done:
        long = done[LONG_SWEEP]
        if "5" in s.figures and "fig5_png" not in files:
            files.update(figure5(s, long, fig_dir))
            say(f"figure 5: {files['fig5_png']}")
        if "6" in s.figures and "fig6_png" not in files:
            files.update(figure6(s, long, fig_dir))
            say(f"figure 6: {files['fig6_png']}")
        if "extra" in s.figures and "table_csv" not in files:
            files.update(table(s, long, fig_dir))
            say(f"table: {files['table_md']}")
    if "extra" in s.figures and "grid_png" not in files:
        keys = [(m, k, float(v)) for v in s.grid_speeds for m in s.grid_maps for k in s.grid_ues]
        names = {key: grid_name(*key) for key in keys}
        if all(n in done for n in names.values()):
            files.update(grid(s, {key: done[n] for key, n in names.items()}, fig_dir))
            say(f"generalisation grid: {files['grid_png']}")
    if "scale" in s.figures and "scale_csv" not in files and scale_name(s) in done:
        files.update(scale_table(s, done[scale_name(s)], fig_dir))
        say(f"table at scale: {files['scale_md']}")


# -- results.md ----------------------------------------------------------------------------


def changed_argv(s: Settings, pairs: Sequence[tuple[str, str]]) -> list[str]:
    """``--quick``, then each ``(flag, field)`` of ``pairs`` whose value differs from the
    defaults (``seed`` always), then the grid lists that differ: the part of a command
    line that gives ``s``'s sizes (shared by reproduce and robustness)."""
    base = quick_settings() if s.quick else Settings()
    argv = ["--quick"] if s.quick else []
    for flag, name in pairs:
        value = getattr(s, name)
        if name == "seed" or value != getattr(base, name):
            argv += [flag, str(value)]
    for flag, name in (("--grid-maps", "grid_maps"), ("--grid-ues", "grid_ues")):
        if getattr(s, name) != getattr(base, name):
            argv += [flag, ",".join(str(v) for v in getattr(s, name))]
    if s.grid_speeds != base.grid_speeds:
        argv += ["--grid-speeds", ",".join(f"{v:g}" for v in s.grid_speeds)]
    return argv


def settings_argv(s: Settings, figures: Sequence[str] | None = None) -> list[str]:
    """Arguments of ``mapopt reproduce`` that give ``s`` (``figures``: a subset instead)."""
    validate("s", s, _SETTINGS)
    if figures is not None:
        parse_figures(figures)  # refuses what is not a figure selection, naming it
    pairs = [
        ("--runs", "runs"),
        ("--steps", "steps"),
        ("--fig4-steps", "fig4_steps"),
        ("--grid-runs", "grid_runs"),
        ("--grid-steps", "grid_steps"),
        ("--seed", "seed"),
        ("--preset", "preset"),
        ("--da-policy", "da_policy"),
        ("--sa-policy", "sa_policy"),
        ("--rh-policy", "rh_policy"),
        ("--scale-rh-policy", "scale_rh_policy"),
        ("--da-metrics", "da_metrics"),
        ("--sa-metrics", "sa_metrics"),
    ]
    argv = changed_argv(s, pairs)
    if s.extra_policies:
        argv += ["--extra-policies", ",".join(s.extra_policies)]
    if s.paper_policies != DEFAULT_PAPER_POLICIES:
        argv += ["--paper-policies", ",".join(s.paper_policies) or "none"]
    chosen = s.figures if figures is None else tuple(figures)
    if tuple(chosen) != FIGURE_KEYS:
        argv += ["--figures", ",".join(chosen)]
    return argv


def versions() -> dict[str, str]:
    """Versions of mapopt, Python and the libraries behind the numbers (for the reports)."""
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


def relative_path(path: Path, out: Path) -> str:
    """``path`` relative to the output directory ``out`` (as given if it lies elsewhere)."""
    try:
        return path.relative_to(out).as_posix()
    except ValueError:
        return path.as_posix()


def template_blocks(filename: str) -> dict[str, string.Template]:
    """The blocks of a report template of this package (``<!-- block: name -->`` lines
    open each), by name."""
    text = importlib.resources.files("evaluation").joinpath(filename).read_text()
    parts = re.split(r"^<!-- block: ([a-z0-9_]+) -->\n", text, flags=re.MULTILINE)
    names, bodies = parts[1::2], parts[2::2]
    return {n: string.Template(b.strip("\n")) for n, b in zip(names, bodies, strict=True)}


@functools.cache
def report_template() -> dict[str, string.Template]:
    """The blocks of ``report_template.md``, by name (see the comment at its top)."""
    return template_blocks("report_template.md")


def _block(name: str, **fields: Any) -> str:
    """One block of the template, filled (a missing field is a KeyError, not a blank)."""
    return report_template()[name].substitute(fields)


def _scores_line(summary: Summary, policies: Sequence[str]) -> str:
    parts = []
    for p in policies:
        sc = summary.policies[p]
        ci = "" if sc.ci95_mbps is None else f" ± {_gbps(sc.ci95_mbps):.2f}"
        parts.append(f"{label(p)} {_gbps(sc.sum_rate_mbps):.2f}{ci}")
    demand = _gbps(summary.policies[policies[0]].demand_mbps)
    return "; ".join(parts) + f"; demand {demand:.2f} Gbps"


SETTLED_FROM_SLOT = 100
"""Where the settled phase of a run starts (for runs shorter than 300 slots: a third in)."""


def settled_start(steps: int) -> int:
    """The first slot of the settled phase of a run of ``steps`` slots.

    >>> settled_start(1000), settled_start(60)
    (100, 20)
    """
    return min(SETTLED_FROM_SLOT, steps // 3)


def _phases_line(summary: Summary, policies: Sequence[str]) -> str:
    """Per policy: the settled sum-rate over slot windows, when it is first reached (95 %),
    the early peak and the settled load; the numbers the verdicts of ``docs/results.md`` cite.

    The settled phase starts at slot 100 (a third of the run for shorter runs); runs of 400
    slots or more are split in two halves to show a drift.
    """
    steps = summary.steps
    start = settled_start(steps)
    windows = [(start, steps // 2), (steps // 2, steps)] if steps >= 400 else [(start, steps)]
    load_from = min(50, steps // 3)
    parts = []
    for p in policies:
        rate_gbps = _gbps(summary.per_slot[p]["sum_rate_mbps_mean"])
        load = summary.per_slot[p]["load_mean"]
        means = [f"{rate_gbps[a:b].mean():.2f} over slots {a}-{b - 1}" for a, b in windows]
        settled = rate_gbps[start:].mean()
        reached = int(np.argmax(rate_gbps >= 0.95 * settled))
        peak = int(np.argmax(rate_gbps[:start])) if start > 0 else 0
        parts.append(
            f"{label(p)}: {', '.join(means)} Gbps; 95 % of its settled rate first at slot "
            f"{reached}; highest of slots 0-{start - 1} at slot {peak}; mean MAP load "
            f"{load[load_from:].mean():.3f} over slots {load_from}-{steps - 1}"
        )
    return "; ".join(parts)


def _crossover(s: Settings, long: Summary) -> str:
    """Where the centralized benchmark stops matching DA-PPO (overlapping 95 % CIs = match)."""
    da = long.policies[s.da_policy]
    da_low_mbps = da.sum_rate_mbps - (da.ci95_mbps or 0.0)
    matching = []
    for tau_c in TAU_VALUES:
        sc = long.policies[centralized_policy(tau_c)]
        if sc.sum_rate_mbps + (sc.ci95_mbps or 0.0) >= da_low_mbps:
            matching.append(tau_c)
    if not matching:
        return _block("fig6_matches_none")
    if matching == list(TAU_VALUES):
        return _block("fig6_matches_all")
    return _block("fig6_matches_some", matching=matching)


GOAL_RH_RATIO = 0.97
"""Learned planner's target against the receding horizon on moving UEs (ratio of means)."""
GOAL_LOWEST_DEPLOYMENT = 0.9
"""No deployment below this share of the centralized benchmark's rate on it."""
GOAL_MODE_GAP = 0.01
"""Greedy and sampled within this relative gap of each other."""
GOAL_DRIFT = 0.01
"""No drift: the second half of the long run at most this much below the first."""
GOAL_SWEEPS = ("fig4-static", LONG_SWEEP)


@dataclass(frozen=True)
class Goal:
    """One target of the learned planner, as measured (a row of :func:`goals_markdown`)."""

    goal: str
    sweep: str
    measured: str
    verdict: str
    """:data:`~evaluation.stats.HOLDS`, ``FAILS`` or ``UNSEPARATED``: a ratio of means is
    judged by its paired 95 % interval (:func:`~evaluation.stats.at_least`), a count or an
    extreme of the runs by its value."""

    @property
    def holds(self) -> bool:
        return self.verdict == HOLDS


def _met(condition: bool) -> str:
    """The verdict of a goal on a count or an extreme of the runs (no interval to read)."""
    return HOLDS if condition else FAILS


def paired_ratio(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """``mean(a) / mean(b)`` of paired runs and its 95 % CI from the paired differences.

    >>> [round(v, 3) for v in paired_ratio([11.0, 12.0, 13.0], [10.0, 11.0, 12.0])]
    [1.091, 1.091, 1.091]
    """
    diff, ref = paired(a, b), float(np.mean(b))
    return float(np.mean(a)) / ref, 1.0 + diff.lo / ref, 1.0 + diff.hi / ref


def learned_goals(s: Settings, done: dict[str, Summary]) -> list[Goal]:
    """The learned planner's targets on the finished sweeps: DA-PPO (both modes) against the
    centralized benchmark with tau_c = 1 (ratio >= 1, static and moving) and the receding
    horizon (>= :data:`GOAL_RH_RATIO`, moving), per deployment, between its modes, over time,
    and in every cell of the generalisation grid."""
    modes = _unique([s.da_policy, _greedy_twin(s.da_policy)])
    central = centralized_policy(1)
    goals: list[Goal] = []

    def runs(summary: Summary, p: str) -> np.ndarray:
        return np.asarray(summary.policies[p].per_run_sum_rate_mbps, dtype=float)

    for name in (n for n in GOAL_SWEEPS if n in done):
        summary = done[name]
        have = [p for p in modes if p in summary.policies]
        targets = [(central, 1.0)] + ([(s.rh_policy, GOAL_RH_RATIO)] if name == LONG_SWEEP else [])
        for p in have:
            for ref, target in (t for t in targets if t[0] in summary.policies):
                ratio, low, high = paired_ratio(runs(summary, p), runs(summary, ref))
                goals.append(
                    Goal(
                        f"{label(p)} >= {target:g} x {label(ref)}",
                        name,
                        f"{ratio:.3f} [{low:.3f}, {high:.3f}]",
                        at_least(low, high, target),
                    )
                )
            if central in summary.policies:
                share = runs(summary, p) / runs(summary, central)
                below = int((share < GOAL_LOWEST_DEPLOYMENT).sum())
                goals.append(
                    Goal(
                        f"{label(p)}: no deployment below {GOAL_LOWEST_DEPLOYMENT:g} x "
                        f"{label(central)}",
                        name,
                        f"lowest {share.min():.3f}; {below} of {share.size} below",
                        _met(below == 0),
                    )
                )
            if name == LONG_SWEEP:
                rate = summary.per_slot[p]["sum_rate_mbps_mean"]
                start, half = settled_start(summary.steps), summary.steps // 2
                early, late = rate[start:half].mean(), rate[half:].mean()
                change = late / early - 1.0
                goals.append(
                    Goal(
                        f"{label(p)}: no drift (slots {half}-{summary.steps - 1} at most "
                        f"{GOAL_DRIFT:.0%} below slots {start}-{half - 1})",
                        name,
                        f"{_gbps(early):.2f} then {_gbps(late):.2f} Gbps ({change:+.1%})",
                        _met(change >= -GOAL_DRIFT),
                    )
                )
        if len(have) == 2:
            a, b = (summary.policies[p].sum_rate_mbps for p in have)
            gap = abs(a - b) / max(a, b)
            goals.append(
                Goal(
                    f"{label(have[0])} and {label(have[1])} within {GOAL_MODE_GAP:.0%}",
                    name,
                    f"{gap:.2%} apart",
                    _met(gap <= GOAL_MODE_GAP),
                )
            )
    cells = {
        n: sm.policies[s.da_policy].sum_rate_mbps / sm.policies[central].sum_rate_mbps
        for n, sm in done.items()
        if n.startswith("grid-") and {s.da_policy, central} <= set(sm.policies)
    }
    if cells:
        worst = min(cells, key=cells.__getitem__)
        below = sum(v < 1.0 for v in cells.values())
        goals.append(
            Goal(
                f"{label(s.da_policy)} >= {label(central)} in every grid cell",
                "grid-*",
                f"lowest {cells[worst]:.3f} ({worst}); {below} of {len(cells)} cells below",
                _met(below == 0),
            )
        )
    return goals


def goals_markdown(goals: Sequence[Goal]) -> str:
    """The goals as a markdown table (ratios of mean sum-rates; CIs of paired differences)."""
    lines = ["| goal | sweep | measured | verdict |", "|---|---|---|---|"]
    for g in goals:
        verdict = f"**{g.verdict}**" if g.verdict == FAILS else g.verdict
        lines.append(f"| {g.goal} | `{g.sweep}` | {g.measured} | {verdict} |")
    return "\n".join(lines)


def _learning_summary(csv_path: Path) -> str:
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


def _report_markdown(result: Reproduction, cmd: str, commit: str | None) -> str:
    """results.md for what has been done so far: template blocks filled from ``result``."""
    s, out, files, done = result.settings, result.out_dir, result.files, result.summaries
    exps = {e.name: e for e in plan(s)}
    common = {  # the fields every block may use
        **{f.name: getattr(s, f.name) for f in dataclasses.fields(s)},
        "jobs": s.jobs if s.jobs != -1 else "all cores",
        "grid_maps": list(s.grid_maps),
        "grid_ues": list(s.grid_ues),
        "grid_speeds": [float(v) for v in s.grid_speeds],
        "da_metrics": _pretty(s.da_metrics),
        "sa_metrics": _pretty(s.sa_metrics),
        "preset_text": PRESET_DESCRIPTIONS.get(s.preset, "see `ScenarioConfig.preset`"),
        "extra_policies": ", ".join(f"`{p}`" for p in s.extra_policies) or "none",
        "paper_policies": ", ".join(f"`{p}`" for p in s.paper_policies) or "none",
        "tau_values": list(TAU_VALUES),
        "window": SMOOTHING_WINDOW,
    }

    def fig_cmd(figs: Sequence[str]) -> str:
        return shlex.join(["mapopt", "reproduce", *settings_argv(s, figs), "--out", str(out)])

    def sweeps(names: Sequence[str]) -> str:
        lines = []
        for n in names:
            wall = result.wall_s.get(n)
            took = "" if wall is None else f" ({_duration(wall)} wall)"
            where = relative_path(result.sweep_dir(n), out)
            command = exps[n].compare_command(result.sweep_dir(n).parent.parent)
            lines.append(_block("sweep", dir=where, took=took, command=command))
        return "\n".join(lines)

    def image(key: str, title: str) -> str:
        png, csv_path = files.get(f"{key}_png"), files.get(f"{key}_csv")
        if png is None:
            return _block("image_pending")
        return _block(
            "image", title=title, png=relative_path(png, out), csv=relative_path(csv_path, out)
        )

    def figure(key: str, **fields: Any) -> str:  # a figure's block, with the settings' fields
        figure_command = fig_cmd([key])
        return _block(f"fig{key}", **common, figure_command=figure_command, **fields)

    total_s, est = result.wall_s.get("total"), result.estimate
    computed_here = ""
    if est and est["runs_pending"] != est["runs_total"]:
        computed_here = _block(
            "computed_here", pending=est["runs_pending"], total=est["runs_total"]
        )
    blocks = [_block("title")] + ([_block("quick")] if s.quick else [])
    blocks.append(
        _block(
            "intro",
            **common,
            command=cmd,
            when=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            took="" if total_s is None else f" in {_duration(total_s)}",
            computed_here=computed_here,
            commit=commit or "unknown",
            versions=", ".join(f"{k} {v}" for k, v in versions().items()),
            cores=cores(),
        )
    )
    if "3" in s.figures:
        blocks.append(figure("3", image=image("fig3", "Figure 3")))
        if "fig3_csv" in files:
            summary = _learning_summary(files["fig3_csv"])
            blocks.append(_block("fig3_measured", learning_summary=summary))
    if "4" in s.figures:
        blocks.append(figure("4", image=image("fig4", "Figure 4"), sweeps=sweeps(FIG4_SWEEPS)))
        policies = fig4_policies(s)
        for n in (n for n in FIG4_SWEEPS if n in done):
            scores, phases = _scores_line(done[n], policies), _phases_line(done[n], policies)
            scenario = exps[n].scenario
            blocks.append(_block("fig4_measured", scenario=scenario, scores=scores, phases=phases))
    if "5" in s.figures:
        blocks.append(figure("5", image=image("fig5", "Figure 5"), sweeps=sweeps([LONG_SWEEP])))
        if LONG_SWEEP in done:
            long, policies = done[LONG_SWEEP], fig5_policies(s)
            scores, phases = _scores_line(long, policies), _phases_line(long, policies)
            blocks.append(_block("fig5_measured", scores=scores, phases=phases))
    if "6" in s.figures:
        blocks.append(figure("6", image=image("fig6", "Figure 6")))
        if LONG_SWEEP in done:
            blocks.append(_crossover(s, done[LONG_SWEEP]))
    if "extra" in s.figures:
        blocks.append(_block("table", **common))
        if "table_md" in files:
            table_md = Path(files["table_md"]).read_text().strip()
            blocks.append(
                _block("table_done", table=table_md, csv=relative_path(files["table_csv"], out))
            )
        else:
            blocks.append(_block("table_pending"))
        grid_image = image("grid", "Generalisation grid")
        blocks.append(_block("grid", **common, figure_command=fig_cmd(["extra"]), image=grid_image))
        if "grid_md" in files:
            blocks.append(_block("grid_done", table=Path(files["grid_md"]).read_text().strip()))
        example = sweeps([n for n in exps if n.startswith("grid-")][:1])
        blocks.append(_block("grid_command", figure_command=fig_cmd(["extra"]), sweeps=example))
        goals = learned_goals(s, done)
        if goals:
            blocks.append(_block("goals", table=goals_markdown(goals)))
    if "scale" in s.figures:
        blocks.append(_block("scale", **common, sweeps=sweeps([scale_name(s)])))
        if "scale_md" in files:
            table_md = Path(files["scale_md"]).read_text().strip()
            blocks.append(
                _block("table_done", table=table_md, csv=relative_path(files["scale_csv"], out))
            )
        else:
            blocks.append(_block("table_pending"))
    return "\n\n".join(blocks).rstrip() + "\n"


def write_report(result: Reproduction, command: str | None) -> dict[str, Path]:
    """Write ``results.md`` and ``reproduce.json`` for what has been done so far."""
    from learned.policy import git_commit  # one implementation of the code version

    s, out, files = result.settings, result.out_dir, result.files
    commit = git_commit()
    cmd = command or shlex.join(["mapopt", "reproduce", *settings_argv(s), "--out", str(out)])
    md = write_text(out / "results.md", _report_markdown(result, cmd, commit), root=out)
    meta = {
        "command": cmd,
        "settings": dataclasses.asdict(s),
        "commit": commit,
        "versions": versions(),
        "cores": cores(),
        "wall_s": result.wall_s,
        "estimate": result.estimate,
        "experiments": {
            e.name: {
                "policies": list(e.policies),
                "runs": e.runs,
                "steps": e.steps,
                "maps": e.maps,
                "ues": e.ues,
                "speed_mps": e.speed_mps,
                "scenario": e.scenario,
                "preset": e.preset,
                "dir": str(result.sweep_dir(e.name)),
                "done": e.name in result.summaries,
            }
            for e in plan(s)
        },
        "files": {k: relative_path(v, out) for k, v in files.items()},
    }
    js = write_text(
        out / "reproduce.json", dumps_json(meta, indent=2, default=str) + "\n", root=out
    )
    files["results_md"], files["reproduce_json"] = md, js
    return {"results_md": md, "reproduce_json": js}


__all__ = [
    "COST_MODEL",
    "DEFAULT_DA_POLICY",
    "DEFAULT_PRESET",
    "PRESET_DESCRIPTIONS",
    "FIGURE_KEYS",
    "TAU_VALUES",
    "CostModel",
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
    "scale_policies",
    "scenario_config",
    "settings_argv",
    "write_report",
]
