"""``mapopt reproduce`` and ``mapopt robustness``: one runner over the declarations
``evaluation/studies/<study>.toml`` and the prose beside them; sweeps resume in ``DIR/sweeps``."""

from __future__ import annotations

import dataclasses
import datetime
import functools
import importlib.resources
import itertools
import math
import os
import re
import shlex
import string
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from baselines.receding_horizon import SCALE_OPTIONS
from evaluation import harness, plots, policies, stats, store
from evaluation.policies import LEARNED, PolicyError, parse_policy, render_policy
from evaluation.stats import FAILS, HOLDS, UNSEPARATED, Interval, interval, paired
from mapopt import validation as mv
from mapopt.config import MAX_COUNT, MAX_SLOTS, PRESETS, MobilityConfig, ScenarioConfig
from mapopt.storage import as_path, atomic_write, make_directory
from mapopt.units import BITS_PER_MBIT, BPS_PER_GBPS, BPS_PER_MBPS, MS_PER_S
from mapopt.validation import invalid, validate

__all__ = ["STUDIES", "Experiment", "StudyResult", "StudySettings", "combine", "estimate"]
__all__ += ["label", "learned_goals", "options", "orderings", "parse_figures", "plan", "run"]
__all__ += ["scenario_config", "settled_start", "study_settings"]

STUDIES: tuple[str, ...] = ("reproduce", "robustness")
NOT_APPLICABLE = "n/a"  # beside stats' HOLDS, FAILS and UNSEPARATED
_REPO = Path(__file__).resolve().parents[1]
_FILES = importlib.resources.files("evaluation").joinpath("studies")


@functools.cache
def _decl(study: str) -> dict[str, Any]:
    """The declaration ``evaluation/studies/<study>.toml``."""
    validate("study", study, mv.Options(STUDIES))
    return tomllib.loads(_FILES.joinpath(f"{study}.toml").read_text())


REP, ROB = _decl("reproduce"), _decl("robustness")
FIGURE_KEYS: tuple[str, ...] = tuple(REP["settings"]["figures"][0])
TAU_VALUES: tuple[int, ...] = tuple(REP["tau_values"])
DEMAND_LABEL: str = REP["demand_label"]
BOUND_LABEL: str = REP["bound_label"]
_TEXT, _LONG = {**REP["text"], **ROB["text"]}, "moving-long"  # the long moving experiment
_FIGURES_OK = f"a comma-separated list of {', '.join(FIGURE_KEYS)} {REP['text']['figures_ok']}"


def _say(key: str, **fields: Any) -> str:
    return _TEXT[key].format(**fields)


def parse_figures(figures: str | Iterable[str]) -> tuple[str, ...]:
    """The figure keys of ``"3,4,extra"`` (or a sequence of keys), in :data:`FIGURE_KEYS` order."""
    if not isinstance(figures, str | Iterable):
        raise mv.invalid_type("figures", figures, _FIGURES_OK)
    items = figures.split(",") if isinstance(figures, str) else list(figures)
    keys = [str(item).strip().lower() for item in items]
    if not keys or any(k not in FIGURE_KEYS for k in keys) or len(set(keys)) != len(keys):
        raise invalid("figures", figures, _FIGURES_OK)
    return tuple(k for k in FIGURE_KEYS if k in keys)


class _FigureList(mv.Constraint):
    def convert(self, value: Any) -> Any:
        try:
            return parse_figures(value)
        except (TypeError, ValueError):
            return mv.REJECT

    def describe(self) -> str:
        return _FIGURES_OK


# the constraints [settings] names (the sizes: ScenarioConfig's own bounds)
_SIZE, _SLOTS = mv.Integer(1, MAX_COUNT), mv.Integer(1, MAX_SLOTS)
_POLICY, _PATH = mv.InstanceOf(str, "a policy string"), mv.InstanceOf((str, os.PathLike), "a path")
_SPEED = MobilityConfig._parameter_constraints["ue_speed_mps"]
_NAMED = dict(size=_SIZE, slots=_SLOTS, sizes=mv.Vector(None, _SIZE), bool=mv.Boolean())
_NAMED.update(seed=mv.Integer(0), preset=mv.Options(PRESETS), speeds=mv.Vector(None, _SPEED))
_NAMED.update(policy=_POLICY, policies=mv.Vector(None, _POLICY), figures=_FigureList())
_NAMED.update(jobs=mv.AnyOf(mv.Integer(1), mv.Options((-1,))), path=_PATH)
_NAMED["optional_path"] = mv.Optional(_PATH)
_NAMED["bound_slots"] = mv.Integer(0, MAX_SLOTS)  # 0: no certified bound


def _default(value: Any) -> Any:
    if value == "$scale_options":
        return render_policy("receding-horizon", SCALE_OPTIONS)
    if isinstance(value, str) and value.startswith("$repo/"):
        return str(_REPO / value.removeprefix("$repo/"))
    return tuple(value) if isinstance(value, list) else value


def _check(s: Any) -> None:  # StudySettings' checks across fields
    for name in ("grid_maps", "grid_ues", "grid_speeds"):
        if not getattr(s, name):
            raise invalid(name, getattr(s, name), "a non-empty list")
    for name, kind in REP["policy_kinds"].items():  # which planners each may name
        if _parse(name, getattr(s, name)).name not in kind:
            raise invalid(name, getattr(s, name), f"a {' or '.join(kind)} policy string")
    for name in ("extra_policies", "paper_policies"):
        for value in getattr(s, name):
            _parse(name, value)


_SET = {k: (_default(x[0]) if x[1:] else None, _NAMED[x[-1]]) for k, x in REP["settings"].items()}
_NS = {"__module__": __name__, "_check": _check, "replace": dataclasses.replace}
_NS["_parameter_constraints"] = {k: c for k, (_, c) in _SET.items()}
_NS["__doc__"] = "Sizes and choices of a study: reproduce.toml's [settings] (the paper's sizes)."
_FIELDS = [(k, Any, field(default=d)) for k, (d, _) in _SET.items()]
_KW = dict(bases=(mv.Validated,), frozen=True, namespace=_NS)
StudySettings = dataclasses.make_dataclass("StudySettings", _FIELDS, **_KW)


def _parse(name: str, policy: str) -> Any:
    try:
        return parse_policy(policy)
    except PolicyError as err:
        raise PolicyError(f"{name}: {err}") from None


def options(study: str) -> dict[str, str]:
    """Field name -> help text of the study's command-line options, in order."""
    return dict(_decl(study)["options"])


def study_settings(study: str, *, quick: bool = False, **changes: Any) -> StudySettings:
    """The defaults (``quick``: the quick sizes) with ``changes``; a size ``[caps]`` ties to
    another (figure 4's and the grid's to --runs and --steps) follows it when not given."""
    _decl(study)
    quick = validate("quick", quick, mv.Boolean())
    base = StudySettings(**REP["quick"]) if quick else StudySettings()
    s, caps = base.replace(**changes), REP["caps"]
    follow = [k for k, of in caps.items() if k not in changes and of in changes]
    return s.replace(**{k: min(getattr(base, k), getattr(s, caps[k])) for k in follow})


def settled_start(steps: int) -> int:
    """The first slot of a run's settled phase: 100, or a third in for runs under 300 slots.

    >>> settled_start(1000), settled_start(60)
    (100, 20)
    """
    return min(100, validate("steps", steps, mv.Integer(1)) // 3)


def _twin(policy: str) -> str | None:
    """The other execution mode (argmax / sampled) of a learned policy string, else None."""
    spec = parse_policy(policy)
    if spec.name not in LEARNED:
        return None
    opts = dict(spec.options)
    if opts.pop("greedy", True):
        opts["greedy"] = False
    return render_policy(spec.name, opts)


def _unique(items: Iterable[str | None]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(p for p in items if p is not None))


def _refs(refs: Sequence[str], s: Any, roles: dict | None = None) -> tuple[str, ...]:
    """The policy strings of declared references (``$field``, ``$twin:field``, ``$list:field``,
    a claim column's ``$da``/``$sa``), de-duplicated in order."""
    out: list[str | None] = []
    for ref in refs:
        kind, _, name = ref[1:].rpartition(":")
        if not ref.startswith("$"):
            out.append(ref)
        elif roles is not None and name in roles:
            out.append(roles[name])
        else:
            value = getattr(s, name)
            out += list(value) if kind == "list" else [_twin(value) if kind else value]
    return _unique(out)


def label(policy: str) -> str:
    """A readable name of a policy string for legends and tables (reproduce.toml's [labels]).

    >>> label("centralized:tau=200"), label("da-ppo:greedy=false"), label("receding-horizon")
    ('Centralized Ben. (τc = 200)', 'DA-PPO (sampled)', 'Receding horizon')
    """
    spec = parse_policy(policy)
    opts, given = spec.options, ", ".join(f"{k}={v}" for k, v in spec.options.items())
    mode, own = "greedy" if opts.get("greedy", True) else "sampled", "checkpoint" in opts
    fields = dict(mode=mode, own=", own checkpoint" * own, given=given and f" ({given})")
    text = REP["labels"].get(spec.name)
    return policy if text is None else text.format(tau=int(opts.get("tau_c", 1)), **fields)


def short(policy: str) -> str:
    """A short name for tests and figures: ``τc = 200``, ``DA-PPO (sampled)``."""
    try:
        spec = parse_policy(policy)
    except PolicyError:  # a name of no planner (synthetic sides): itself
        return policy
    tau = int(spec.options.get("tau_c", 1))
    return f"τc = {tau}" if spec.name == "centralized" else label(policy)


def scenario_config(
    scenario, steps, maps=3, ues=25, speed_mps=0.8, preset="paper"
) -> ScenarioConfig:
    """The config of ``mapopt compare --preset P --scenario S --maps M --ues K --ue-speed-mps V
    --steps T`` (area 200 m, full band on the MAP tier): its sweeps and ours are the same."""
    scenario = validate("scenario", scenario, mv.Options(("static", "moving")))
    steps, speed_mps = validate("steps", steps, _SLOTS), validate("speed_mps", speed_mps, _SPEED)
    more = {"mobility.model": "group_random_waypoint" if scenario == "moving" else "static"}
    more.update({"mobility.ue_speed_mps": float(speed_mps), "link.bandwidth_mode": "full"})
    sizes = dict(n_maps=maps, n_ues=ues, area_size_m=200.0, episode_length_slots=steps)
    return ScenarioConfig.preset(preset).replace(**sizes, **more)


@dataclass(frozen=True)
class Experiment:
    """One sweep: a scenario, the planners run on it, its sizes and its directory name."""

    name: str
    scenario: str
    maps: int
    ues: int
    speed_mps: float
    policies: tuple[str, ...]
    runs: int
    steps: int
    seed: int
    preset: str = "paper"
    bound_slots: int = 0
    """Slots per bounded run of the certified U(t) (``run_sweep``'s; 0: none)."""
    bound_runs: int | None = None
    """The run seeds bounded: the first N (``run_sweep``'s; None: every one)."""

    @property
    def config(self) -> ScenarioConfig:
        e = self
        return scenario_config(e.scenario, e.steps, e.maps, e.ues, e.speed_mps, e.preset)

    def compare_command(self, out_dir: str | os.PathLike) -> str:
        """The ``mapopt compare`` command that runs (and resumes) the same sweep."""
        e, out = self, Path(out_dir) / "sweeps" / self.name
        argv = ["--preset", e.preset] if e.preset != "paper" else []  # as before presets
        argv += ["--scenario", e.scenario, "--maps", e.maps, "--ues", e.ues, "--ue-speed-mps"]
        argv += [f"{e.speed_mps:g}", "--runs", e.runs, "--steps", e.steps, "--seed", e.seed]
        if e.bound_slots != harness.DEFAULT_BOUND_SLOTS:  # the grid's stated subsample
            argv += ["--bound-slots", e.bound_slots]
        argv += ["--bound-runs", e.bound_runs] if e.bound_runs is not None else []
        argv += ["--policies", ",".join(e.policies), "--out", out, "--no-plots"]
        return shlex.join(["mapopt", "compare", *map(str, argv)])


def plan(s: StudySettings) -> list[Experiment]:
    """The experiments (sweeps) the selected figures need, in the order they run."""
    validate("s", s, mv.InstanceOf(StudySettings))
    out = []
    for e in REP["experiments"]:
        if not (drawn := [f for f in e["figures"] if f in s.figures]):
            continue
        pol = e["policies"]
        if isinstance(pol, dict):  # per figure: the `order` figure's first when drawn
            pol = [r for k in [e["order"]] * (e.get("order") in drawn) + drawn for r in pol[k]]
        axes = [e.get(k, d) for k, d in REP["experiment_defaults"].items()]  # scenario, speed, ...
        axes = [getattr(s, v) if isinstance(v, str) and hasattr(s, v) else v for v in axes]
        axes = [x if isinstance(x, list | tuple) else [x] for x in axes]
        for sc, v, m, k in itertools.product(*axes):
            name = e["name"].format(scenario=sc, maps=m, ues=k, speed=f"{v:g}")
            sizes = getattr(s, e["runs"]), getattr(s, e["steps"]), s.seed, s.preset
            # an experiment's own bound sizes are at most the study's (--bound-slots 0: none)
            bound = min(s.bound_slots, getattr(s, e.get("bound_slots", "bound_slots")))
            some = getattr(s, e["bound_runs"]) if "bound_runs" in e else None
            out.append(Experiment(name, sc, m, k, float(v), _refs(pol, s), *sizes, bound, some))
    return out


def _estimate(experiments: Sequence[Experiment], root: Path, jobs: int) -> dict[str, Any]:
    """Runs still to compute, their CPU seconds (each experiment's certified bound on the run
    seeds it bounds and has not stored included), and the wall seconds with ``jobs`` at once."""
    cpu_s, pending, identities, total, cost = {}, {}, {}, 0, harness.COST_MODEL
    for e in experiments:
        cpu_s[e.name], pending[e.name], sweep = 0.0, 0, root / "sweeps" / e.name
        for p in e.policies:
            one = cost.run_cpu_s(p, e.maps, e.ues, e.steps, e.speed_mps, e.scenario == "static")
            # only the records there are: a sweep of a million runs not started costs no look-up
            runs_dir = store.run_paths(sweep, p, 0)[1].parent
            names = {q.name for q in runs_dir.glob("run_*.json")} if runs_dir.is_dir() else set()
            runs = [int(n[4:-5]) for n in names if n[4:-5].isdigit()]
            if p not in identities:  # built once; None if it cannot be (the sweep says so)
                try:
                    identities[p] = harness.planner_identity(parse_policy(p).make())
                except PolicyError:
                    identities[p] = None
            ok = {r for r in runs if r < e.runs and store.run_paths(sweep, p, r)[1].name in names}
            stored = sum(store.run_is_stored(sweep, p, r, identities[p]) for r in ok)
            total, pending[e.name] = total + e.runs, pending[e.name] + e.runs - stored
            cpu_s[e.name] += one * (e.runs - stored)
        if e.bound_slots:  # the harness's estimate per bounded slot, per run seed not stored
            kept = store.bound_paths(sweep, 0)[1].parent  # listed once, as the runs above
            done = {q.stem for q in kept.glob("run_*.json")} if kept.is_dir() else set()
            n = e.runs if e.bound_runs is None else min(e.runs, e.bound_runs)
            todo = n - sum(q[4:].isdigit() and int(q[4:]) < n for q in done)
            cpu_s[e.name] += todo * harness.bound_cpu_s(e.steps, e.bound_slots, e.maps, e.ues)
    parallel = harness.cores() if jobs == -1 else min(jobs, harness.cores())
    wall = cost.reproduce_start_s  # one experiment at a time: a small one fills few cores
    wall += sum(c / max(1, min(parallel, pending[n] or 1)) + cost.sweep_s for n, c in cpu_s.items())
    out = dict(runs_total=total, runs_pending=sum(pending.values()), cpu_s=sum(cpu_s.values()))
    return {**out, "wall_s": wall, "parallel": parallel, "per_experiment_cpu_s": cpu_s}


# -- tables and figures: declared columns and panels, filled from the finished sweeps -------


def _fill(fmt: str, **values: Any) -> str:
    """``fmt`` filled; a field ``{x:SPEC|ALT}`` gives ALT when x is None or NaN, a field
    ``{x:PRE~SPEC}`` writes PRE before the value (nothing when it is missing)."""
    out = []
    for text, name, spec, _ in string.Formatter().parse(fmt):
        out.append(text)
        if name is not None:
            v, (spec, _, alt) = values[name], spec.partition("|")
            pre, _, spec = spec.rpartition("~")
            missing = v is None or (isinstance(v, float) and not math.isfinite(v))
            out.append(alt if missing else pre + format(v, spec))
    return "".join(out)


def _table(decl: dict[str, Any], rows: Sequence[dict[str, Any]], each: Sequence[dict] = ()) -> str:
    """The markdown of a declared table (``each``: the items an "each" column repeats over)."""
    cols = []
    for c in decl["md"]:
        reps = list(enumerate(each)) if c[2:] == ["each"] else [(None, {})]
        cols += [(c[0].format(**x), c[1].replace("$", str(i))) for i, x in reps]
    left = decl.get("left", 0)
    lines = ["| " + " | ".join(h for h, _ in cols) + " |"]
    lines.append("|" + "".join("---|" if i < left else "---:|" for i in range(len(cols))))
    lines += ["| " + " | ".join(_fill(f, **_with_gbps(r)) for _, f in cols) + " |" for r in rows]
    return "\n".join(lines)


def _files(f: dict, fig_dir: Path, panels=None, csv=None, md=None, **layout: Any) -> dict:
    """A figure's files, named ``<f["key"]>_<png|csv|md>``: the PNG of ``panels`` (laid out as
    declared), the CSV of ``csv`` = (header, rows), the markdown ``md``."""
    stem, root, out = fig_dir / f["stem"], fig_dir.parent, {}
    if panels is not None:
        layout = {**f.get("layout", {}), **layout}
        out["png"] = plots.panels_figure(panels, stem.with_suffix(".png"), root=root, **layout)
    if csv is not None:
        rows = [[r.get(h) for h in csv[0]] for r in csv[1]]
        out["csv"] = store.write_csv(stem.with_suffix(".csv"), csv[0], rows, root=root)
    if md is not None:
        out["md"] = store.write_text(stem.with_suffix(".md"), md + "\n", root=root)
    return {f"{f.get('name', f['stem'])}_{k}": v for k, v in out.items()}


def _size(f: dict, nx: int, ny: int) -> tuple[float, ...]:
    """A figure's inches: ``size_in`` plus ``per_group_in`` x (nx, ny), at least ``min_in``."""
    per, low = f.get("per_group_in", (0.0, 0.0)), f.get("min_in", (0.0, 0.0))
    sizes = zip(f["size_in"], per, (nx, ny), low, strict=True)
    return tuple(max(m, a + g * n) for a, g, n, m in sizes)


_GBPS_PER_MBPS = BPS_PER_MBPS / BPS_PER_GBPS  # rates are stored in Mbps, shown in Gbps


def _gbps(rate_mbps: Any) -> Any:
    """A stored rate (Mbps; scalar or array; None stays None) as shown, in Gbps."""
    if rate_mbps is None:
        return None
    return np.asarray(rate_mbps, dtype=float) * _GBPS_PER_MBPS if np.ndim(rate_mbps) else (
        rate_mbps * _GBPS_PER_MBPS)  # fmt: skip


def _with_gbps(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` and each ``*_mbps`` value also as ``*_gbps``, for the markdown cells."""
    return row | {
        k[: -len("_mbps")] + "_gbps": _gbps(x) for k, x in row.items() if k.endswith("_mbps")
    }


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _style(policy: str) -> str:  # dash-dot for the optimizer beyond the paper
    return "-." if parse_policy(policy).name == "receding-horizon" else "-"


def _demand(sm: harness.Summary) -> np.ndarray:
    """(T,) total demand of the active UEs, mean across runs (the same for every planner)."""
    p = next(iter(sm.policies))
    rows = [store.load_run(sm.out_dir, p, r)["total_demand_bps"] for r in range(sm.runs)]
    return np.stack(rows).mean(axis=0) / BPS_PER_MBPS


def _rate_panel(f: dict, sm: harness.Summary, pols, colours, title: str, key="sum_rate_mbps"):
    rate, items = key == "sum_rate_mbps", []
    unit = _gbps if rate else (lambda x: x)
    for p in pols:
        c = sm.per_slot[p]
        ci = c.get(f"{key}_ci95", np.full(c[f"{key}_mean"].shape, np.nan))
        items.append(plots.Line(label(p), unit(c[f"{key}_mean"]), unit(ci), colours[p], _style(p)))
    if rate:
        items.append(plots.Line(DEMAND_LABEL, _gbps(_demand(sm)), None, "k", "--"))
    b = sm.bound
    if rate and b is not None and b.available and b.slots:  # U(t), its mean on the slots
        u = _gbps(np.asarray(b.slot_bound_mbps))
        items.append(plots.Line(BOUND_LABEL, u, None, "k", "D", xs=np.asarray(b.slots)))
    ylabel, xlabel = f["ylabel"] if rate else f["ylabel_load"], plots.time_label(sm.config)
    return plots.Panel(title, xlabel, ylabel, items=items, ylim=(0, None))


def _trailing_mean(y: np.ndarray, window: int) -> np.ndarray:
    c, idx = np.cumsum(np.insert(np.asarray(y, float), 0, 0.0)), np.arange(1, y.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def _fig_training(f, s, exps, done, fig_dir):
    """Learning convergence from the two training CSVs (reward and Gompertz delta per agent)."""
    from mapopt.env import gompertz_delta

    w, sources, rows = REP["window"], {"DA-PPO": s.da_metrics, "SA-PPO": s.sa_metrics}, []
    head = [h.format(window=w) for h in f["csv"]]
    for algo, path in sources.items():
        m = plots.read_metrics(path)
        for i in sorted(int(c.rsplit("_", 1)[1]) for c in m if c.startswith("reward_agent_")):
            reward, delta = m[f"reward_agent_{i}"], m[f"delta_agent_{i}"]
            r_s, d_s = _trailing_mean(reward, w), _trailing_mean(delta, w)
            for u in range(reward.size):
                upd = int(m["update"][u]) if "update" in m else u + 1
                cells = [algo, upd, int(m["runs_done"][u]), i, reward[u], delta[u], r_s[u], d_s[u]]
                rows.append(dict(zip(head, cells, strict=True)))
    r = ScenarioConfig().reward
    ref = float(gompertz_delta(np.array(r.d0_m), r.d0_m, r.gompertz_drop, r.gompertz_slope_per_m))
    png = fig_dir / f"{f['stem']}.png"
    png = plots.training_figure(sources, png, window=w, d0_delta=ref, root=fig_dir.parent)
    return {f"{f['stem']}_png": Path(png), **_files(f, fig_dir, csv=(head, rows)), "rows": rows}


def _fig_rate(f, s, exps, done, fig_dir):
    """R(t) of each sweep (figure 4: static and moving; figure 5: with L(t) below)."""
    pols, sums, rows = _refs(f["policies"], s), [done[e.name] for e in exps], []
    colours, head = plots.policy_colours(list(pols)), ["scenario"] * (len(exps) > 1) + f["csv"]
    titles = [t.format(runs=sm.runs) for sm, t in zip(sums, f["titles"], strict=True)]
    panels = [_rate_panel(f, sm, pols, colours, t) for sm, t in zip(sums, titles, strict=True)]
    if f["kind"] == "rate_load":
        panels[0] = dataclasses.replace(panels[0], xlabel="")
        panels.append(_rate_panel(f, sums[0], pols, colours, "", key="load"))
    for e, sm in zip(exps, sums, strict=True):
        demand, c = _demand(sm), sm.per_slot
        for p, t in itertools.product(pols, range(sm.steps)):
            cells = [e.scenario] * (len(exps) > 1) + [p, label(p), t]
            cells += [*(c[p][k][t] for k in f["csv"][3:7]), demand[t]]
            rows.append(dict(zip(head, cells, strict=True)))
    return _files(f, fig_dir, panels, (head, rows))


def _central(tau_c: int) -> str:
    return "centralized" if tau_c == 1 else f"centralized:tau={tau_c}"


def _fig_tau(f, s, exps, done, fig_dir):
    """Time-averaged R against tau_c (centralized bars), DA-PPO and the optimizer as lines."""
    long, cent, lines = done[exps[0].name], list(map(_central, TAU_VALUES)), _refs(f["policies"], s)
    sc = {p: long.policies[p] for p in [*cent, *lines]}
    colours = plots.policy_colours(list(sc))
    demand, rows = sc[cent[0]].demand_mbps, []
    mean = {p: _gbps(np.array([sc[p].sum_rate_mbps])) for p in sc}
    ci = {p: _gbps(np.array([_nan(sc[p].ci95_mbps)])) for p in sc}
    bars = [np.concatenate([x[p] for p in cent]) for x in (mean, ci)]
    items: list[Any] = [plots.Bars(f["bars"], *bars, [colours[p] for p in cent])]
    items += [plots.Line(label(p), mean[p][0], ci[p][0], colours[p], _style(p)) for p in lines]
    items.append(plots.Line(DEMAND_LABEL, _gbps(demand), None, "k", "--"))
    title, ylim = f["titles"][0].format(steps=long.steps, runs=long.runs), (0, _gbps(demand) * 1.08)
    groups = list(map(str, TAU_VALUES))
    panel = plots.Panel(title, f["xlabel"], f["ylabel"], groups, items, ylim=ylim)
    for p, x in sc.items():
        tau = TAU_VALUES[cent.index(p)] if p in cent else None
        rows.append(dict(policy=p, planner=label(p), tau_c=tau, sum_rate_mbps=x.sum_rate_mbps))
        rows[-1].update(ci95_mbps=x.ci95_mbps, runs=x.runs)
    rows.append(dict(policy="demand", planner=DEMAND_LABEL, sum_rate_mbps=demand))
    return _files(f, fig_dir, [panel], (f["csv"], rows))


def _planner_rows(sm: harness.Summary, pols: Sequence[str], **more: Any) -> list[dict]:
    rows = []
    for p in pols:
        sc = sm.policies[p]
        row = {**dataclasses.asdict(sc), "planner": label(p), "policy": p, "steps": sm.steps}
        row["worst_run_sum_rate_mbps"] = min(sc.per_run_sum_rate_mbps)
        row["mbit_per_j"] = None if sc.bits_per_joule is None else sc.bits_per_joule / BITS_PER_MBIT
        row["bound_pct"] = _bound_pct(sc.bound_share, sc.bound_share_low, sc.bound_share_high)
        rows.append({**row, **more})
    return rows


def _bound_pct(share: float | None, low: float | None, high: float | None) -> str | None:
    """A planner's share of the certified bound U(t) as "93.1 [92.8, 93.4]" (percent, its 95 %
    interval); None where the sweep bounded no slot."""
    if share is None:
        return None
    return (
        f"{100 * share:.1f} [{100 * low:.1f}, {100 * high:.1f}]"
        if low is not None
        else f"{100 * share:.1f}"
    )


def _fig_planners_table(f, s, exps, done, fig_dir):
    """Every planner of the sweep: CSV and markdown of the declared table."""
    t, rows = REP["tables"][f["table"]], _planner_rows(done[exps[0].name], exps[0].policies)
    last = t["last"].format(label=DEMAND_LABEL, demand=_gbps(rows[0]["demand_mbps"]))
    return _files(f, fig_dir, csv=(t["csv"], rows), md=_table(t, rows) + "\n" + last)


def _fig_grid(f, s, exps, done, fig_dir):
    """Generalisation grid: the grid's planners per (M, K, speed), bars per cell."""
    pols, t, rows, md_rows = list(exps[0].policies), REP["tables"][f["table"]], [], []
    (da, ref), colours = _refs(f["ratio"], s), plots.policy_colours(pols)
    for e in exps:
        sm, at = done[e.name], {"maps": e.maps, "ues": e.ues, "speed_mps": e.speed_mps}
        base, mine = sm.policies[ref].sum_rate_mbps, _planner_rows(sm, pols, **at)
        for r in mine:
            rows.append(
                {**r, "ratio_to_centralized": r["sum_rate_mbps"] / base if base > 0 else None}
            )
        md_row = {**at, "demand": _gbps(sm.policies[ref].demand_mbps)}  # the cells in Gbps
        md_row["bound"] = _gbps(sm.bound.bound_mbps) if sm.bound and sm.bound.available else None
        md_row["ratio"] = sm.policies[da].sum_rate_mbps / base if base > 0 else math.nan
        md_row.update({f"m{i}": _gbps(r["sum_rate_mbps"]) for i, r in enumerate(mine)})
        md_rows.append({**md_row, **{f"c{i}": _gbps(r["ci95_mbps"]) for i, r in enumerate(mine)}})
    cell, panels = {(e.maps, e.ues, e.speed_mps): done[e.name].policies for e in exps}, []

    def at(cs: list[dict], p: str, key: str) -> np.ndarray:  # (cells,) Gbps, None: NaN
        return _gbps(np.array([_nan(getattr(c[p], key)) for c in cs]))

    for v, (b, m) in itertools.product(s.grid_speeds, enumerate(s.grid_maps)):
        cs = [cell[(m, k, float(v))] for k in s.grid_ues]
        bars = {p: (at(cs, p, "sum_rate_mbps"), at(cs, p, "ci95_mbps")) for p in pols}
        items = [plots.Bars(label(p), *bars[p], colours[p]) for p in pols]
        items.append(plots.Marks(DEMAND_LABEL, at(cs, ref, "demand_mbps")))
        groups = [f["group"].format(ues=k) for k in s.grid_ues]
        title = f["panel"].format(maps=m, speed=v)
        panels.append(plots.Panel(title, "", f["ylabel"] * (b == 0), groups, items, ylim=(0, None)))
    size = _size(f, len(s.grid_maps), len(s.grid_speeds))
    md = _table(t, md_rows, [{"label": label(p)} for p in pols])
    return _files(f, fig_dir, panels, (t["csv"], rows), md, columns=len(s.grid_maps), size_in=size)


_KINDS: dict[str, Callable[..., dict[str, Any]]] = dict(training=_fig_training, rate=_fig_rate)
_KINDS.update(rate_load=_fig_rate, tau=_fig_tau, planners_table=_fig_planners_table, grid=_fig_grid)


# -- the learned planner's goals (REP["goals"]: rows, a statistic kind each) ----------------


def _goal_stat(g: dict, done: dict, sweep: str, p: str, ref: str | None, other: str | None):
    """The values of one goal row and whether it holds (None: the row does not apply)."""
    if g["kind"] == "lowest_cell":  # over the finished sweeps of the prefixes
        mine = {n: sm.policies for n, sm in done.items() if n.startswith(tuple(g["sweeps"]))}
        mine = {n: x for n, x in mine.items() if {p, ref} <= set(x)}
        cells = {n: x[p].sum_rate_mbps / x[ref].sum_rate_mbps for n, x in mine.items()}
        if not cells:
            return None
        worst = min(cells, key=cells.__getitem__)
        below = sum(v < g["target"] for v in cells.values())
        return {"lowest": cells[worst], "worst": worst, "below": below, "n": len(cells)}, below == 0
    sm = done[sweep]
    if ref is not None and not {p, ref} <= set(sm.policies):
        return None
    runs = {q: np.asarray(sm.policies[q].per_run_sum_rate_mbps, dtype=float) for q in (p, ref) if q}
    if g["kind"] == "ratio":
        ratio, low, high = stats.paired_ratio(runs[p], runs[ref])
        return {"ratio": ratio, "low": low, "high": high}, stats.at_least(low, high, g["target"])
    if g["kind"] == "lowest_run":
        share = runs[p] / runs[ref]
        below = int((share < g["target"]).sum())
        return {"lowest": share.min(), "below": below, "n": share.size}, below == 0
    if g["kind"] == "drift":
        rate, steps = sm.per_slot[p]["sum_rate_mbps_mean"], sm.steps
        start, half = settled_start(steps), steps // 2
        early, late = rate[start:half].mean(), rate[half:].mean()
        v = {"early": _gbps(early), "late": _gbps(late), "change": late / early - 1.0}
        v.update(start=start, half=half, half_1=half - 1, last=steps - 1)
        return v, v["change"] >= -g["target"]
    a, b = sm.policies[p].sum_rate_mbps, sm.policies[other].sum_rate_mbps  # mode_gap
    return {"gap": (gap := abs(a - b) / max(a, b))}, gap <= g["target"]


def learned_goals(s: StudySettings, done: dict[str, harness.Summary]) -> list[dict[str, str]]:
    """The rows (goal, sweep, measured, verdict) of the goals declared on the finished sweeps."""
    modes, goals, cases, rows = _unique([s.da_policy, _twin(s.da_policy)]), REP["goals"], [], []
    for sweep in _unique(n for g in goals if g["scope"] != "all" for n in g["sweeps"] if n in done):
        have = [p for p in modes if p in done[sweep].policies]
        mine = [g for g in goals if sweep in g["sweeps"]]
        cases += [(g, sweep, p, None) for p in have for g in mine if g["scope"] == "planner"]
        cases += [(g, sweep, *have) for g in mine if g["scope"] == "sweep" and len(have) == 2]
    cases += [(g, g["sweeps"][0] + "*", s.da_policy, None) for g in goals if g["scope"] == "all"]
    for g, sweep, p, other in cases:
        ref = _refs([g["ref"]], s)[0] if "ref" in g else None
        if (got := _goal_stat(g, done, sweep, p, ref, other)) is not None:
            (v, ok), names = got, dict(planner=label(p), reference=ref and label(ref))
            goal = g["goal"].format(**names, other=other and label(other), **v, target=g["target"])
            verdict = ok if isinstance(ok, str) else HOLDS if ok else FAILS
            rows.append(
                dict(goal=goal, sweep=sweep, measured=g["measured"].format(**v), verdict=verdict)
            )
    return rows


# -- reports: the declared blocks of a template, filled from the results --------------------


@functools.cache
def _template(name: str) -> dict[str, string.Template]:
    """The blocks of a report template (``<!-- block: name -->`` lines open each), by name."""
    text = _FILES.joinpath(name).read_text()
    parts = re.split(r"^<!-- block: ([a-z0-9_]+) -->\n", text, flags=re.MULTILINE)
    blocks = zip(parts[1::2], parts[2::2], strict=True)
    return {n: string.Template(b.strip("\n")) for n, b in blocks}


def _block(study: str, name: str, **fields: Any) -> str:
    """One block of the study's template, filled (a missing field is a KeyError, not a blank)."""
    return _template(_decl(study)["template"])[name].substitute(fields)


def _page(study: str, v: dict[str, Any]) -> str:
    """The study's page: its declared blocks whose switch is on, each filled from ``v`` (once
    per item, with the item's fields, when the switch is a list)."""
    blocks = []
    for name, *switch in _decl(study)["page"]:
        on = v[switch[0]] if switch else True
        items = on if isinstance(on, list) else [{}] * bool(on)
        blocks += [_block(study, name, **v | x) for x in items]
    return "\n\n".join(blocks).rstrip() + "\n"


def versions() -> dict[str, str]:
    """Versions of mapopt, Python and the libraries behind the numbers."""
    import matplotlib

    import mapopt

    out = {"mapopt": mapopt.__version__, "python": ".".join(map(str, sys.version_info[:3]))}
    out.update(numpy=np.__version__, matplotlib=matplotlib.__version__)
    if "torch" in sys.modules:
        out["torch"] = sys.modules["torch"].__version__
    return out


def _rel(path: Any, out: Path) -> str:
    try:
        return Path(path).relative_to(out).as_posix()
    except ValueError:
        return Path(path).as_posix()


def settings_argv(study: str, s: StudySettings, figures: Sequence[str] | None = None) -> list[str]:
    """The arguments of ``mapopt <study>`` that give ``s`` (``figures``: a subset instead)."""
    base = study_settings(study, quick=s.quick)
    s = s if figures is None else s.replace(figures=parse_figures(figures))
    argv = ["--quick"] if s.quick else []
    for name in _decl(study)["argv"]:  # --<name> of each field that differs, and the seed
        if (v := getattr(s, name)) != getattr(base, name) or name == "seed":
            if isinstance(v, tuple):
                v = ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) or "none"
            argv += ["--" + name.replace("_", "-"), str(v)]
    return argv


def _common(s: StudySettings, commit: str | None, command: str) -> dict[str, Any]:
    """The fields every page has: the settings as the pages write them, the stamp."""
    out = dataclasses.asdict(s) | {k: list(getattr(s, k)) for k in ("grid_maps", "grid_ues")}
    out.update(grid_speeds=[float(v) for v in s.grid_speeds], tau_values=list(TAU_VALUES))
    out.update(jobs=s.jobs if s.jobs != -1 else "all cores", window=REP["window"])
    for k in ("da_metrics", "sa_metrics"):
        out[k] = _rel(Path(getattr(s, k)).resolve(), _REPO)
    out["preset_text"] = REP["presets"].get(s.preset, "see `ScenarioConfig.preset`")
    for name in ("extra_policies", "paper_policies"):
        out[name] = ", ".join(f"`{p}`" for p in getattr(s, name)) or "none"
    out["when"] = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    out["versions"] = ", ".join(f"{k} {v}" for k, v in versions().items())
    return {**out, "commit": commit or "unknown", "cores": harness.cores(), "command": command}


def _measured(sm: harness.Summary, pols: Sequence[str]) -> dict[str, str]:
    """The scores line and, per policy, the phases: the settled sum-rate over slot windows (two
    halves for runs of 400 slots or more), when 95 % of it is first reached, the early peak and
    the settled load."""
    sc, steps = sm.policies, sm.steps
    ci = {p: None if sc[p].ci95_mbps is None else _gbps(sc[p].ci95_mbps) for p in pols}
    fmt = _TEXT["score"]
    parts = [_fill(fmt, label=label(p), mean=_gbps(sc[p].sum_rate_mbps), ci=ci[p]) for p in pols]
    scores = "; ".join(parts) + _say("demand", demand=_gbps(sc[pols[0]].demand_mbps))
    start, load_from = settled_start(steps), min(50, steps // 3)
    windows = [(start, steps // 2), (steps // 2, steps)] if steps >= 400 else [(start, steps)]
    at, parts = dict(last_early=start - 1, load_from=load_from, last=steps - 1), []
    for p in pols:
        rate, load = _gbps(sm.per_slot[p]["sum_rate_mbps_mean"]), sm.per_slot[p]["load_mean"]
        means = [_say("phase_window", mean=rate[a:b].mean(), a=a, b=b - 1) for a, b in windows]
        at.update(reached=int(np.argmax(rate >= 0.95 * rate[start:].mean())))
        at.update(peak=int(np.argmax(rate[:start])) if start > 0 else 0)
        at.update(label=label(p), means=", ".join(means), load=load[load_from:].mean())
        parts.append(_say("phase", **at))
    return {"scores": scores, "phases": "; ".join(parts)}


def _crossover(s: StudySettings, long: harness.Summary) -> dict[str, Any]:
    """Where the centralized benchmark stops matching DA-PPO (overlapping 95 % CIs = match)."""
    da = long.policies[s.da_policy]
    low = da.sum_rate_mbps - (da.ci95_mbps or 0.0)
    scs = {t: long.policies[_central(t)] for t in TAU_VALUES}
    matching = [t for t, sc in scs.items() if sc.sum_rate_mbps + (sc.ci95_mbps or 0.0) >= low]
    which = "none" if not matching else "all" if len(matching) == len(TAU_VALUES) else "some"
    return {f"matches_{which}": True, "matching": matching}


def _learning_summary(rows: Sequence[dict[str, Any]]) -> str:
    """One line: mean reward and delta per algorithm over the last updates."""
    w, parts = REP["window"], []
    for algo in ("DA-PPO", "SA-PPO"):
        if mine := [r for r in rows if r["algo"] == algo]:
            last, runs = max(r["update"] for r in mine), max(r["runs_done"] for r in mine)
            tail = [r for r in mine if r["update"] > last - w]
            reward, delta = (np.mean([float(r[k]) for r in tail]) for k in ("reward", "delta"))
            means = dict(reward=reward, delta=delta, window=w)
            parts.append(_say("learning", algo=algo, runs=runs, **means))
    return "; ".join(parts) + "."


def _results_md(r: StudyResult, command: str, commit: str | None) -> str:
    """results.md for what has been done so far: the page's fields, from the results."""
    s, out, files, done, est = r.settings, r.out_dir, r.files, r.summaries, r.estimate
    exps, B = {e.name: e for e in r.plan}, functools.partial(_block, "reproduce")
    v = _common(s, commit, command) | {k: k in s.figures for k in FIGURE_KEYS}
    v["took"] = f" in {harness.format_duration(r.wall_s['total'])}" if "total" in r.wall_s else ""
    runs = dict(pending=est.get("runs_pending"), total=est.get("runs_total"))
    v["computed_here"] = B("computed_here", **runs) if runs["pending"] != runs["total"] else ""
    for k in s.figures:
        argv = ["mapopt", "reproduce", *settings_argv("reproduce", s, [k]), "--out", str(out)]
        v[f"command_{k}"] = shlex.join(argv)
    for f in REP["figures"]:  # its image (or table), markdown, sweeps and measured lines
        st, md = f["stem"], files.get(f"{f['stem']}_md")
        has = {k: _rel(files[f"{st}_{k}"], out) for k in ("png", "csv") if f"{st}_{k}" in files}
        v[f"{st}_md"] = md = md and md.read_text().strip()
        if f["kind"] == "planners_table":
            v[st] = B("table_done", table=md, csv=has["csv"]) if md else B("table_pending")
        else:
            v[st] = B("image", title=f["title"], **has) if "png" in has else B("image_pending")
        names, lines = [e.name for e in _figure_sweeps(f, r.plan)], []
        for n in names[: f.get("listed")]:
            took = f" ({harness.format_duration(r.wall_s[n])} wall)" if n in r.wall_s else ""
            again = exps[n].compare_command(r.root)
            lines.append(B("sweep", dir=_rel(r.sweep_dir(n), out), took=took, command=again))
        v[f"{st}_sweeps"] = "\n".join(lines)
        if "measured" in f:
            pol, mine = _refs(f["policies"], s), [n for n in names if n in done]
            mine = mine if f["key"] in s.figures else []
            measured = [dict(scenario=exps[n].scenario, **_measured(done[n], pol)) for n in mine]
            v[f["measured"]] = measured
    v["learning_summary"] = _learning_summary(r.learning) if "fig3_learning_csv" in files else None
    v |= {f"matches_{x}": False for x in ("none", "all", "some")}
    v |= _crossover(s, done[_LONG]) if "6" in s.figures and _LONG in done else {}
    goals = learned_goals(s, done) if "extra" in s.figures else []
    goals = [{**g, "verdict": f"**{x}**" if (x := g["verdict"]) == FAILS else x} for g in goals]
    v["goals_table"] = _table(REP["tables"]["goals"], goals) if goals else None
    return _page("reproduce", v)


def _plain(x: Any) -> Any:
    """``x`` as strict JSON data: a dataclass as a dict of its fields (and of the properties its
    ``_json`` names), tuples as lists, NaN as None."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        names = [f.name for f in dataclasses.fields(x)] + list(getattr(x, "_json", ()))
        x = {k: getattr(x, k) for k in names}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return int(x) if isinstance(x, np.integer) else str(x) if isinstance(x, os.PathLike) else x


def _write_meta(r: StudyResult, study: str, command: str, commit: str | None, **more: Any) -> None:
    """``<study>.json``: the command, code version, machine, wall times and ``more``."""
    meta = dict(command=command, **more.pop("head", {}), commit=commit, versions=versions())
    meta.update(cores=harness.cores(), wall_s=r.wall_s, **more)
    meta["files"] = {k: _rel(v, r.out_dir) for k, v in r.files.items()}
    text, root = store.dumps_json(_plain(meta), indent=2, default=str) + "\n", r.out_dir
    r.files[f"{study}_json"] = store.write_text(root / _decl(study)["meta"], text, root=root)


# -- running a study -----------------------------------------------------------------------


@dataclass
class StudyResult:
    """What :func:`run` made: files by name, the finished sweeps' summaries (robustness:
    ``<side>/<sweep>``), wall times and estimates; robustness also its sides."""

    out_dir: Path
    settings: StudySettings
    files: dict[str, Path] = field(default_factory=dict)
    summaries: dict[str, harness.Summary] = field(default_factory=dict)
    wall_s: dict[str, float] = field(default_factory=dict)
    estimate: dict[str, Any] = field(default_factory=dict)
    root: Path | None = None  # the directory whose sweeps/ holds the experiments
    plan: list[Experiment] = field(default_factory=list)
    sides: dict[str, Any] = field(default_factory=dict)
    retrained_why: str | None = None
    learning: list[dict[str, Any]] = field(default_factory=list)  # figure 3's rows

    def sweep_dir(self, name: str) -> Path:
        return (self.root or self.out_dir) / "sweeps" / name


def check(s: StudySettings) -> None:
    """Fail before any run on missing metrics files, unknown planners or options (builds none)."""
    for flag, path in (("--da-metrics", s.da_metrics), ("--sa-metrics", s.sa_metrics)):
        if "3" in s.figures and not Path(path).is_file():
            raise ValueError(f"{flag} {path}: no such file")
    needed = list(_unique(p for e in plan(s) for p in e.policies))
    for spec in policies.parse_policies(needed) if needed else []:  # figure 3 alone: no planner
        spec.check_options()


def _took(e: dict[str, Any]) -> dict[str, str]:
    return {k: harness.format_duration(e[f"{k}_s"]) for k in ("cpu", "wall")}


def estimate(study: str, s: StudySettings, out_dir: str | os.PathLike) -> dict[str, Any]:
    """Runs still to compute, CPU and wall seconds (robustness: both sides summed), per
    experiment CPU seconds, and ``text``: the lines to print. Checks ``s`` first."""
    validate("study", study, mv.Options(STUDIES))
    validate("s", s, mv.InstanceOf(StudySettings))
    out, est, text, rob = as_path("out_dir", out_dir), {}, [], _decl(study) is ROB
    why = _robustness_check(s) if rob else check(s)  # check: None, or a ValueError
    for side, (ss, root) in (_sides(s, out) if rob else {"": (s, out)}).items():
        e = est[side] = _estimate(plan(ss), root, ss.jobs)
        text += [_say("side", side=side, root=root)] if side else []
        for x in plan(ss):
            cpu = harness.format_duration(e["per_experiment_cpu_s"][x.name])
            line = _say("estimate", **vars(x), planners=len(x.policies), cpu=cpu)
            text.append("  " * bool(side) + line)
    text += [_say("pending", why=why)] if why is not None else []
    keys = ("runs_total", "runs_pending", "cpu_s", "wall_s")
    total = {k: sum(e[k] for e in est.values()) for k in keys}
    total.update(parallel=next(iter(est.values()))["parallel"], sides=est)
    per = total["per_experiment_cpu_s"] = {}
    for k, e in est.items():
        per.update({f"{k}/{n}" if k else n: v for n, v in e["per_experiment_cpu_s"].items()})
    return {**total, "text": [*text, _say("total", **total, **_took(total))]}


def run(
    study: str,
    s: StudySettings,
    out_dir: str | os.PathLike,
    *,
    doc_dir: str | os.PathLike | None = None,
    progress: bool = True,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
) -> StudyResult:
    """Run (resuming) the study's experiments, draw and write its report into ``out_dir``
    (``doc_dir``: also the page and its figures); ``command``: the command line, for the report."""
    validate("study", study, mv.Options(STUDIES))
    validate("s", s, mv.InstanceOf(StudySettings))
    out = as_path("out_dir", out_dir)
    say = log if log is not None else (lambda text: print(text, file=sys.stderr, flush=True))
    command = command or shlex.join(["mapopt", study, *settings_argv(study, s), "--out", str(out)])
    r = (_reproduce if study == "reproduce" else _robustness)(s, out, None, progress, command, say)
    if doc_dir is not None:  # the report and its figures, never through a link planted there
        doc_dir = Path(doc_dir)
        make_directory(doc_dir / "figures", root=doc_dir)
        for name, path in list(r.files.items()):
            path, figure = Path(path), Path(path).parent == r.out_dir / "figures"
            if figure or path.name == _decl(study)["report"]:
                target, data = doc_dir / ("figures" * figure) / path.name, path.read_bytes()
                atomic_write(target, lambda f, data=data: f.write(data), root=doc_dir)
                r.files[f"doc_{name}"] = target
    return r


def _reproduce(s, out: Path, root: Path | None, progress: bool, command: str, say) -> StudyResult:
    """The experiments of ``s.figures`` (sweeps under ``root``: default ``out``; it is their
    write root, a link planted below it refused), each figure drawn once its sweeps are done."""
    started = time.perf_counter()
    check(s)
    root = out if root is None else as_path("sweeps_root", root)
    fig_dir = make_directory(out / "figures", root=out)  # a link planted there is refused
    r = StudyResult(out, s, root=root, plan=plan(s))
    for e in r.plan:  # a link planted at sweeps/ or sweeps/<name>: refused up front
        make_directory(r.sweep_dir(e.name), root=root)
    est = r.estimate = _estimate(r.plan, root, s.jobs)
    say(_say("start", sweeps=len(r.plan), **est, **_took(est)))

    def draw(ready: Callable[[list[Experiment]], bool]) -> None:
        for f in (f for f in REP["figures"] if f["key"] in s.figures):
            if f"{f['stem']}_csv" not in r.files and ready(exps := _figure_sweeps(f, r.plan)):
                t0 = time.perf_counter()
                made = _KINDS[f["kind"]](f, s, exps, r.summaries, fig_dir)
                r.learning = made.pop("rows", r.learning)
                r.files.update(made)
                r.wall_s.setdefault(f"figure {f['key']}", time.perf_counter() - t0)
                say(f"{f['stem']}: {made.get(f['stem'] + '_png', made.get(f['stem'] + '_md'))}")

    draw(lambda exps: not exps)  # figure 3: no sweeps
    for e in r.plan:
        t0 = time.perf_counter()
        say(_say("sweep", **dataclasses.asdict(e), planners=len(e.policies)))
        sweep_dir = make_directory(r.sweep_dir(e.name), root=root)  # checked again just before
        kw = dict(runs=e.runs, steps=e.steps, seed=e.seed, out_dir=sweep_dir, jobs=s.jobs)
        kw.update(progress=progress, plots=False, write_root=root, bound_slots=e.bound_slots)
        kw.update(bound_runs=e.bound_runs)
        r.summaries[e.name] = harness.run_sweep(e.config, list(e.policies), **kw)
        r.wall_s[e.name] = time.perf_counter() - t0
        draw(lambda exps: bool(exps) and all(x.name in r.summaries for x in exps))
        r.wall_s["total"] = time.perf_counter() - started
        _write_reproduce(r, command)  # results.md grows as the figures come in
    r.wall_s["total"] = time.perf_counter() - started
    _write_reproduce(r, command)
    return r


def _figure_sweeps(f: dict[str, Any], exps: Sequence[Experiment]) -> list[Experiment]:
    want = f.get("sweeps", [])
    mine = (lambda n: n.startswith(want)) if isinstance(want, str) else (lambda n: n in want)
    return [e for e in exps if mine(e.name)]


def _write_reproduce(r: StudyResult, command: str) -> None:
    from learned.policy import git_commit  # one implementation of the code version

    out, commit = r.out_dir, git_commit()
    md = _results_md(r, command, commit)
    r.files["results_md"] = store.write_text(out / REP["report"], md, root=out)
    exps = {e.name: {**dataclasses.asdict(e), "dir": r.sweep_dir(e.name)} for e in r.plan}
    for name, e in exps.items():
        e["done"] = name in r.summaries
    more = dict(head={"settings": r.settings}, estimate=r.estimate, experiments=exps)
    _write_meta(r, "reproduce", command, commit, **more)


# -- robustness: reproduce's `extra` under both presets, compared on paired differences -----


def _sides(s: StudySettings, out: Path) -> dict[str, tuple[StudySettings, Path]]:
    """Each side's settings and sweeps root (the paper's: ``paper_dir`` when given); the
    retrained DA-PPO joins its side when it can be built (options it does not take: a
    ``PolicyError``, not a pending policy)."""
    parse_policy(s.retrained).check_options()
    extra = (s.retrained,) if policies.available([s.retrained])[s.retrained] is None else ()
    sides = {}
    for p in ROB["sides"]:
        more = extra if p == ROB["retrained_side"] else ()
        ss = s.replace(preset=p, figures=tuple(ROB["side_figures"]), extra_policies=more)
        sides[p] = ss, Path(s.paper_dir) if p == "paper" and s.paper_dir is not None else out / p
    return sides


def _robustness_check(s: StudySettings) -> str | None:
    """Refuse a ``paper_dir`` that is no paper reproduction of these sizes, a side that fails
    :func:`check`; return why the retrained DA-PPO is pending (None: it runs)."""
    sides = _sides(s, Path("."))
    for ss, _ in sides.values():
        check(ss)
    why = policies.available([s.retrained])[s.retrained]
    if s.paper_dir is None:
        return why
    where, flag = Path(s.paper_dir), f"--paper-dir {s.paper_dir}"
    if not where.is_dir():
        raise ValueError(f"{flag}: no such directory")
    try:
        meta = store.loads_json((where / "reproduce.json").read_text())
        preset = meta["settings"].get("preset", "paper")
    except FileNotFoundError:
        raise ValueError(f"{flag}: not a mapopt reproduce output (no reproduce.json)") from None
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as err:
        raise ValueError(f"{flag}: unreadable reproduce.json ({err})") from None
    if preset != "paper":
        raise ValueError(f"{flag}: a reproduction of the {preset!r} preset, not 'paper'")
    for e in plan(sides["paper"][0]):
        try:  # a sweep not run there yet will be; one unreadable recomputes
            stored = store.loads_json((where / "sweeps" / e.name / "sweep.json").read_text())
            stored = stored.get("fingerprint")
        except (OSError, ValueError, AttributeError):
            continue
        if stored is not None and stored != store.sweep_fingerprint(e.config, e.seed, e.steps):
            raise ValueError(
                f"{flag}: sweeps/{e.name} holds another config, seed or slot count than "
                f"{e.steps} slots with seed {e.seed} (give the sizes it was run with)"
            )
    return why


@dataclass(frozen=True)
class Side:
    """One preset's runs: per planner (N, T) ``rate`` (Mbps), ``load``, ``coverage``, (N,)
    ``decision_ms``; per grid cell (M, K, speed) and planner (N,) time-averaged sum-rates."""

    preset: str
    planners: dict[str, dict[str, np.ndarray]]
    grid: dict[tuple[int, int, float], dict[str, np.ndarray]]
    demand_mbps: float = math.nan
    config: dict[str, Any] = field(default_factory=dict)
    bound_pct: dict[str, str | None] = field(default_factory=dict)
    """Per planner its share of the certified bound U(t) on the long runs (None: not bounded)."""

    def rate(self, p: str) -> np.ndarray:  # (N,) time-averaged sum-rate of each run
        return self.planners[p]["rate"].mean(axis=1)

    def mbs(self, p: str) -> float:  # share of the active UEs left to the MBS, mean
        return float((1.0 - self.planners[p]["coverage"].mean(axis=1)).mean())


def _side(r: StudyResult) -> Side:
    long, planners = r.summaries[_LONG], {}
    for p in long.policies:
        runs = [store.load_run(long.out_dir, p, i, config=long.config) for i in range(long.runs)]
        rate = np.stack([a["sum_rate_bps"] for a in runs]) / BPS_PER_MBPS
        load = np.stack([a["load"].mean(axis=1) for a in runs])
        coverage = np.stack([a["coverage"] for a in runs])
        ms = np.array([a["decision_s"].mean() * MS_PER_S for a in runs])
        planners[p] = dict(rate=rate, load=load, coverage=coverage, decision_ms=ms)
    grid = {}
    for e in (e for e in r.plan if e.name.startswith("grid-")):
        scores = r.summaries[e.name].policies.items()
        cell = {p: np.asarray(x.per_run_sum_rate_mbps) for p, x in scores}
        grid[(e.maps, e.ues, e.speed_mps)] = cell
    demand = next(iter(long.policies.values())).demand_mbps
    bound = {p: _bound_pct(x.bound_share, x.bound_share_low, x.bound_share_high)
             for p, x in long.policies.items()}  # fmt: skip
    return Side(r.settings.preset, planners, grid, demand, store.config_to_json(long.config), bound)


def ranking(side: Side) -> list[str]:
    """The planners by mean sum-rate, best first."""
    return sorted(side.planners, key=lambda p: -float(side.rate(p).mean()))


@dataclass(frozen=True)
class Ordering:
    """R(first) - R(second), paired per deployment, under each preset."""

    first: str
    second: str
    paper: Interval
    realistic: Interval
    _json: ClassVar = ("flipped", "weakened")
    # separated under both presets with opposite signs: the rule of a flip
    flipped = property(lambda self: self.paper.sign * self.realistic.sign == -1)
    # separated under exactly one preset (a change short of a flip)
    weakened = property(lambda self: (self.paper.sign == 0) != (self.realistic.sign == 0))


def orderings(paper: Side, realistic: Side) -> list[Ordering]:
    """Every pair of planners run under both presets, ``first`` ahead under the paper's."""
    common = [p for p in ranking(paper) if p in realistic.planners]
    pairs = [(a, b) for i, a in enumerate(common) for b in common[i + 1 :]]
    sides = (paper, realistic)
    return [Ordering(a, b, *(paired(x.rate(a), x.rate(b)) for x in sides)) for a, b in pairs]


@dataclass(frozen=True)
class Test:
    """A claim's check ``d > threshold`` (``above`` False: ``<``) on a paired per-run ``d``;
    ``scale``: the reference of margins in per cent; ``unit`` ``""``: a fraction."""

    label: str
    diff: Interval
    threshold: float
    scale: float
    unit: str = "Mbps"
    planners: tuple[str, ...] = ()
    above: bool = True
    _json: ClassVar = ("verdict",)

    def margins(self) -> tuple[float, float, float]:
        """(low, mean, high) of ``d - threshold`` on the claim's side (NaN ends: no interval)."""
        mid, ci = (1.0 if self.above else -1.0) * (self.diff.mean - self.threshold), self.diff.ci95
        return (mid - ci, mid, mid + ci) if math.isfinite(ci) else (math.nan, mid, math.nan)

    @property
    def verdict(self) -> str:
        low, _, high = self.margins()
        return HOLDS if low > 0 else FAILS if high < 0 else UNSEPARATED

    def margin_pct(self) -> tuple[float, float, float]:
        return tuple(100.0 * x / self.scale for x in self.margins())  # type: ignore[return-value]

    def describe(self) -> str:
        d, op, t, sc = self.diff, ">" if self.above else "<", self.threshold, self.scale
        ci = "n/a" if not math.isfinite(d.ci95) else None
        unit, k = ("Gbps", _GBPS_PER_MBPS) if self.unit == "Mbps" else (self.unit, 1.0)  # shown
        if not self.unit:  # a fraction, in per cent
            ci = ci or f"{100 * d.ci95:.1f}"
            return f"{self.label}: {100 * d.mean:+.1f} ± {ci} %, needs {op} {100 * t:+.0f} %"
        x = k * max(abs(d.mean), d.ci95 if math.isfinite(d.ci95) else 0.0)
        n = 0 if not math.isfinite(x) or x == 0 else max(0, 2 - int(math.floor(math.log10(abs(x)))))
        rel = f" ({100 * d.mean / sc:+.1f} %)" if sc > 0 else ""
        need = f"{op} 0" if t == 0 else f"{op} {100 * t / sc:+.0f} %"
        ci = ci or f"{k * d.ci95:.{n}f}"
        return f"{self.label}: {k * d.mean:+.{n}f} ± {ci} {unit}{rel}, needs {need}"


def _pct(fraction: float, digits: int = 0) -> str:
    return f"{100 * fraction:.{digits}f} %"


def _windows(steps: int) -> dict[str, tuple[int, int]]:
    """Slot windows of the time claims: the settled phase split at the middle; slots 20-39 (the
    paper's "after about 30 slots", scaled down for short runs); the load from slot 50."""
    start, e = settled_start(steps), min(20, steps // 6)
    mid = max(start + 1, steps // 2)
    out = dict(settled=(start, steps), first_half=(start, mid), second_half=(mid, steps))
    return out | dict(early=(e, max(min(40, steps // 3), e + 1)), load=(min(50, steps // 3), steps))


def _tests(t: dict[str, Any], side: Side, roles: dict[str, str]) -> list[Test]:
    """The tests of one declared test row (a KeyError: a planner it needs was not run): per
    case, the paired difference of two per-run quantities x - y (``load``: the share 1 - x/y)."""
    a, b, ref = (roles[x[1:]] if x and x[0] == "$" else x for x in map(t.get, ("a", "b", "ref")))
    kind, frac, tol, pl = t["kind"], t.get("frac", 0.0), ROB["tolerances"], side.planners
    frac = (-tol[frac[1:]] if frac[0] == "-" else tol[frac]) if isinstance(frac, str) else frac

    def of(p: str, key: str = "rate", w: tuple = (0, None)) -> np.ndarray:  # (N,): over slots w
        return pl[p][key] if pl[p][key].ndim == 1 else pl[p][key][:, w[0] : w[1]].mean(axis=1)

    if kind == "grid":  # per cell
        cells = [(dict(maps=m, ues=k, speed=v), c) for (m, k, v), c in side.grid.items()]
        cases = [(at, c[a], c[b]) for at, c in cells if a in c]
    elif kind == "window":  # one planner, two slot windows
        wa, wb = (_windows(pl[a]["rate"].shape[1])[w] for w in t["w"])
        cases = [(dict(a0=wa[0], a1=wa[1] - 1, b0=wb[0], b1=wb[1] - 1), of(a, w=wa), of(a, w=wb))]
    else:
        key = {"order": "rate", "decision": "decision_ms", "load": "load"}[kind]
        w = _windows(pl[a][key].shape[-1])["load"] if kind == "load" else (0, None)
        cases = [({}, of(a, key, w), of(b, key, w))]
    out, who, above = [], (a,) if kind == "window" else (a, b), t.get("above", True)
    for more, x, y in cases:
        text = _say(kind, a=short(a), b=b and short(b), **more)
        if kind == "load":
            with np.errstate(divide="ignore", invalid="ignore"):
                less = np.where(y > 0, 1.0 - x / y, np.nan)  # the share of b's load given up
            out.append(Test(text, interval(less), frac, 1.0, "", who, above))
        else:
            scale = float((of(ref) if ref else y).mean())
            scale = (scale or 1.0) if kind == "decision" else scale
            unit = "ms" if kind == "decision" else "Mbps"
            out.append(Test(text, paired(x, y), frac * scale, scale, unit, who, above))
    return out


@dataclass(frozen=True)
class ClaimResult:
    key: str
    column: str
    tests: tuple[Test, ...]
    verdict: str

    @property
    def deciding(self) -> Test | None:
        """The test that decides the verdict: the clearest failure, else the closest call."""
        if failing := [t for t in self.tests if t.verdict == FAILS]:
            return min(failing, key=lambda t: t.margin_pct()[2])
        low = [(t.margin_pct()[0], t) for t in self.tests]
        low.sort(key=lambda x: x[0] if math.isfinite(x[0]) else -math.inf)
        return low[0][1] if low else None

    def describe(self) -> str:
        """The cell of the claims table: verdict, how many tests hold, the deciding test."""
        if self.verdict == NOT_APPLICABLE or self.deciding is None:
            return NOT_APPLICABLE
        n, held = len(self.tests), sum(t.verdict == HOLDS for t in self.tests)
        held = f" ({held} of {n} tests hold)" if n > 1 else ""
        return f"**{self.verdict}**{held}; {self.deciding.describe()}"


def combine(verdicts: Sequence[str]) -> str:
    """A claim's verdict from its tests': one failure fails it, all must hold for it to hold."""
    allowed = mv.Vector(None, mv.Options((HOLDS, FAILS, UNSEPARATED, NOT_APPLICABLE)))
    if not (verdicts := validate("verdicts", verdicts, allowed)):
        return NOT_APPLICABLE
    held = all(v == HOLDS for v in verdicts)
    return FAILS if FAILS in verdicts else HOLDS if held else UNSEPARATED


def check_claim(claim: dict, side: Side, roles: dict[str, str], column: str) -> ClaimResult:
    """The claim's tests under one column; n/a where a planner it needs was not run, or where
    it compares SA-PPO with a DA-PPO trained on another model."""
    try:
        if claim.get("uses_sa") and roles.get("retrained"):
            raise KeyError("sa")
        tests = tuple(x for t in claim["tests"] for x in _tests(t, side, roles))
    except KeyError:
        return ClaimResult(claim["key"], column, (), NOT_APPLICABLE)
    return ClaimResult(claim["key"], column, tests, combine([t.verdict for t in tests]))


def columns(s: StudySettings, retrained: str | None) -> list[dict[str, Any]]:
    """The claims table's columns whose DA-PPO was run, each with its roles (da, sa)."""
    out = []
    for c in (c for c in ROB["columns"] if "da" not in c or retrained is not None):
        roles = {"da": retrained if "da" in c else s.da_policy, "sa": s.sa_policy}
        out.append({**c, "roles": {**roles, **({"retrained": "yes"} if "da" in c else {})}})
    return out


def check_claims(sides: dict[str, Side], cols: Sequence[dict]) -> dict[str, dict[str, ClaimResult]]:
    """claim key -> column key -> result (the retrained column only for claims on DA-PPO)."""
    out: dict[str, dict[str, ClaimResult]] = {c["key"]: {} for c in ROB["claims"]}
    for c, col in itertools.product(ROB["claims"], cols):
        if c.get("uses_da", True) or "retrained" not in col["roles"]:
            out[c["key"]][col["key"]] = check_claim(c, sides[col["side"]], col["roles"], col["key"])
    return out


def grid_rows(sides: dict[str, Side], cols: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per cell and column: DA-PPO / centralized tau_c = 1 (ratio of the means) and the
    half-width of the paired difference's interval over tau_c = 1's mean."""
    ref, rows = ROB["grid_ref"], []
    for cell in dict.fromkeys([*sides["paper"].grid, *sides["realistic"].grid]):
        for col in cols:
            data, da = sides[col["side"]].grid.get(cell, {}), col["roles"]["da"]
            if da in data and ref in data:
                base, diff = float(data[ref].mean()), paired(data[da], data[ref])
                row = dict(zip(("maps", "ues", "speed_mps"), cell, strict=True), column=col["key"])
                row["policy"] = da
                row["ratio_to_centralized"] = 1.0 + diff.mean / base if base > 0 else math.nan
                row["ratio_ci95"] = diff.ci95 / base if base > 0 else math.nan
                rows.append({**row, "runs": diff.n})
    return rows


def config_changes(paper: dict[str, Any], realistic: dict[str, Any]) -> list[str]:
    """``key: paper -> realistic`` for every config entry that differs (dotted keys)."""

    def flat(d: dict[str, Any], pre: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flat(v, f"{pre}{k}.") if isinstance(v, dict) else {f"{pre}{k}": v})
        return out

    a, b = flat(paper), flat(realistic)
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return [f"`{k}`: {a.get(k)!r} → {b.get(k)!r}" for k in keys]


def _ratio(paper: Side, realistic: Side, p: str) -> float:
    a = float(paper.rate(p).mean())
    return float(realistic.rate(p).mean()) / a if a > 0 else math.nan


def _iv(iv: Interval, sign: str = "", digits: int = 2) -> str:
    """A rate's interval (stored in Mbps) as shown, in Gbps."""
    ci = "n/a" if not math.isfinite(iv.ci95) else f"{_gbps(iv.ci95):.{digits}f}"
    return f"{_gbps(iv.mean):{sign}.{digits}f} ± {ci}"


def _statement(claim: dict[str, Any], field: str = "statement") -> str:
    return claim[field].format(**{k: _pct(v) for k, v in ROB["tolerances"].items()})


class _Compare:
    """The robustness page's rows, fields and figures from the two sides."""

    def __init__(self, s: StudySettings, sides: dict[str, Side], why: str | None) -> None:
        self.sides, (self.paper, self.realistic) = sides, sides.values()
        self.cols = columns(s, None if why else s.retrained)
        self.claims, self.rows = check_claims(sides, self.cols), grid_rows(sides, self.cols)
        self.orders = orderings(self.paper, self.realistic)
        paper, real = self.paper.planners, self.realistic.planners
        self.order = [*paper, *(p for p in real if p not in paper)]
        self.common = [p for p in self.order if p in paper and p in real]
        self.flipped = [o for o in self.orders if o.flipped]
        self.cells = list(dict.fromkeys((r["maps"], r["ues"], r["speed_mps"]) for r in self.rows))
        both = {k: row for k, row in self.claims.items() if {"paper", "realistic"} <= set(row)}
        self.changed = [k for k, x in both.items() if x["paper"].verdict != x["realistic"].verdict]

    def mbs(self, p: str) -> str:
        return f"{_pct(self.paper.mbs(p), 1)} → {_pct(self.realistic.mbs(p), 1)}"

    def keeps(self, p: str, key: str = "keeps") -> str:
        """How much of its paper sum-rate ``p`` keeps and its MBS share under both presets."""
        if p not in self.common:
            return short(p)
        ratio = _ratio(self.paper, self.realistic, p)
        return _say(key, planner=short(p), kept=_pct(ratio), ratio=ratio, mbs=self.mbs(p))

    def flip(self, o: Ordering, key: str = "flip") -> str:
        why = "; ".join(self.keeps(p, "flip_why") for p in (o.first, o.second))
        ivs = dict(paper=_iv(o.paper, "+", 3), realistic=_iv(o.realistic, "+", 3), why=why)
        ab = dict(a=self.keeps(o.first), b=self.keeps(o.second))
        return _say(key, first=short(o.first), second=short(o.second), **ivs, **ab)

    def stat(self, fn: Callable[[list[str]], float], n: int, fmt: str) -> str:
        """A statistic across the planners both presets ran ("n/a" with fewer than ``n``)."""
        value = fn(self.common) if len(self.common) >= n else math.nan
        return f"{value:{fmt}}" if math.isfinite(value) else "n/a"

    def fields(self) -> dict[str, str]:
        """The page's tables, rankings, flips and why lines, and the two statistics."""
        import scipy.stats

        T, planners, cells, paper, real = ROB["tables"], [], {}, self.paper, self.realistic
        rank = {n: ranking(x) for n, x in self.sides.items()}
        for p in self.order:
            row = {"planner": label(p), "policy": p, "ratio": "", "mbs": ""}
            for n, x in self.sides.items():
                row[n], row[f"{n}_rank"] = "not run", ""
                row[f"{n}_bound"] = x.bound_pct.get(p) or "n/a"
                if p in x.planners:
                    row[n], row[f"{n}_rank"] = _iv(interval(x.rate(p))), rank[n].index(p) + 1
            if p in self.common:
                a = float(paper.rate(p).mean())
                row["ratio"] = f"{float(real.rate(p).mean()) / a:.3f}" if a > 0 else "n/a"
                row["mbs"] = self.mbs(p)
            elif p in real.planners:
                row["mbs"] = _pct(real.mbs(p), 1)
            planners.append(row)
        demand = dict(paper=_gbps(paper.demand_mbps), realistic=_gbps(real.demand_mbps))
        last = T["planners"]["last"].format(label=DEMAND_LABEL, **demand)
        weak, B = [o for o in self.orders if o.weakened], functools.partial(_block, "robustness")
        flips = [B("flips_head", n=len(self.flipped), pairs=len(self.orders))]
        flips += map(self.flip, self.flipped)
        flips += ["", B("weakened_head", n=len(weak)), *map(self.flip, weak)] if weak else []
        claims = []
        for c in ROB["claims"]:
            got = self.claims[c["key"]]
            row = {"key": c["key"], "statement": _statement(c), "source": c["source"]}
            for i, col in enumerate(self.cols):
                row[f"c{i}"] = got[col["key"]].describe() if col["key"] in got else _TEXT["no_da"]
            claims.append(row)
        blank = {f"{x}{i}": None for i in range(len(self.cols)) for x in "rc"}
        for i, col in enumerate(self.cols):
            for r in (r for r in self.rows if r["column"] == col["key"]):
                at = {"maps": r["maps"], "ues": r["ues"], "speed_mps": r["speed_mps"]}
                cell = cells.setdefault(tuple(at.values()), {**blank, **at})
                cell.update({f"r{i}": r["ratio_to_centralized"], f"c{i}": r["ratio_ci95"]})
        why, by = [], {c["key"]: c for c in ROB["claims"]}
        for key in self.changed:  # the planners involved: their ratio and MBS share
            was, now = self.claims[key]["paper"], self.claims[key]["realistic"]
            who = dict.fromkeys(p for t in (was.deciding, now.deciding) if t for p in t.planners)
            text = dict(statement=_statement(by[key]), involved="; ".join(map(self.keeps, who)))
            why.append(_say("why_claim", before=was.verdict, after=now.verdict, **text))
        why += [self.flip(o, "why_flip") for o in self.flipped]

        def kendall(ps: list[str]) -> float:
            x = [[float(side.rate(p).mean()) for p in ps] for side in (paper, real)]
            return float(scipy.stats.kendalltau(*x).statistic)

        def corr(ps: list[str]) -> float:
            x, y = [real.mbs(p) for p in ps], [_ratio(paper, real, p) for p in ps]
            return math.nan if np.std(x) == 0 or np.std(y) == 0 else float(np.corrcoef(x, y)[0, 1])

        out = dict(kendall=self.stat(kendall, 2, ".2f"), correlation=self.stat(corr, 3, "+.2f"))
        for n, x in rank.items():
            out[f"{n}_ranking"] = ", ".join(f"{i + 1}. {short(p)}" for i, p in enumerate(x))
        out["planners_table"] = _table(T["planners"], planners) + "\n" + last
        out["claims_table"] = _table(T["claims"], claims, self.cols)
        out["grid_table"] = _table(T["grid"], list(cells.values()), self.cols)
        out.update(flips="\n".join(flips), why="\n".join(why) or B("why_none"))
        return out

    def figures(self, fig_dir: Path) -> dict[str, Path]:
        """Where an answer changes (PNG, CSV): planners, the claims' margins, the grid's ratios."""
        F, colour, order, T = ROB["figures"], ROB["colours"], self.order, ROB["tables"]
        rate, mbs, rows, f = [], [], [], F["planners"]
        for name, side in self.sides.items():
            tint = [colour["retrained" if p not in self.paper.planners else name] for p in order]
            ivs = [interval(side.rate(p)) if p in side.planners else None for p in order]
            for p, iv in ((p, iv) for p, iv in zip(order, ivs, strict=True) if iv):
                row = dict(preset=name, policy=p, planner=label(p), sum_rate_mbps=iv.mean)
                rows.append({**row, "ci95_mbps": iv.ci95, "mbs_share": side.mbs(p)})
            means = [_gbps(iv.mean) if iv else np.nan for iv in ivs]
            ci = [_gbps(iv.ci95) if iv else np.nan for iv in ivs]
            rate.append(plots.Bars(name, means, ci, tint))
            share = [100.0 * side.mbs(p) if p in side.planners else np.nan for p in order]
            mbs.append(plots.Bars(None, share, None, tint))
        xs = [100.0 * self.realistic.mbs(p) for p in self.common]
        ys = [_ratio(self.paper, self.realistic, p) for p in self.common]
        points = plots.Points(xs, ys, [short(p) for p in self.common], colour["realistic"])
        if len(order) > len(self.common):
            rate.append(
                plots.Bars(f["retrained"], [np.nan] * len(order), None, colour["retrained"])
            )
        names, one = [short(p) for p in order], plots.Line(None, 1.0, None, "0.4", "--")
        panels = [plots.Panel(**f["rate"], groups=names, items=rate, xlim=(0, None))]
        panels.append(plots.Panel(**f["mbs"], groups=[""] * len(order), items=mbs))
        panels.append(plots.Panel(**f["loss"], items=[points, one]))
        title = f["suptitle"].format(runs=self.paper.planners[order[0]]["rate"].shape[0])
        size, csv = _size(f, 0, len(order)), (T["planners"]["csv"], rows)
        files = _files(f, fig_dir, panels, csv, size_in=size, suptitle=title)
        keys, dots, rows, f = list(self.claims), [], [], F["claims"]
        for col in self.cols:
            m = np.full((3, len(keys)), np.nan)
            for i, key in enumerate(keys):
                res = self.claims[key].get(col["key"])
                if res is not None and res.deciding is not None:
                    m[:, i] = res.deciding.margin_pct()
                    cells = [key, col["key"], res.deciding.label, res.verdict, *m[:, i]]
                    rows.append(dict(zip(T["claims"]["csv"], cells, strict=True)))
            dots.append(plots.Dots(col["title"], m[1], m[0], m[2], colour[col["key"]]))
        shade = [i for i, k in enumerate(keys) if k in self.changed]
        names = [_statement(c, "label") for k in keys for c in ROB["claims"] if c["key"] == k]
        panel = plots.Panel(**f["panel"], groups=names, items=dots, xlim=(*f["xlim"],), shade=shade)
        csv, size = (T["claims"]["csv"], rows), _size(f, 0, len(keys))
        files |= _files(f, fig_dir, [panel], csv, size_in=size)
        f, items, tol = F["grid"], [], ROB["tolerances"]["grid"]
        for col in self.cols:
            mine = [r for r in self.rows if r["column"] == col["key"]]
            by = {(r["maps"], r["ues"], r["speed_mps"]): r for r in mine}
            ratio = [by[c]["ratio_to_centralized"] if c in by else np.nan for c in self.cells]
            ci = [by[c]["ratio_ci95"] if c in by else np.nan for c in self.cells]
            items.append(plots.Bars(col["title"], ratio, ci, colour[col["key"]]))
        items.append(plots.Line(None, 1.0, None, "k"))
        items.append(
            plots.Line(f["tolerance"].format(share=_pct(1 - tol)), 1.0 - tol, None, "0.4", "--")
        )
        finite = [r["ratio_to_centralized"] for r in self.rows]
        top = max([1.3, *(v + 0.1 for v in finite if math.isfinite(v))])  # bars from 0; CIs clipped
        groups = [f["group"].format(maps=m, ues=k, speed=v) for m, k, v in self.cells]
        panel = plots.Panel(**f["panel"], groups=groups, items=items, ylim=(0, top))
        csv, size = (T["grid"]["csv"], self.rows), _size(f, len(self.cells), 0)
        return files | _files(f, fig_dir, [panel], csv, size_in=size)


def _robustness(s: StudySettings, out: Path, _root: Any, progress: bool, command: str, say):
    """Both sides (resuming; paper: in ``paper_dir`` when given), then figures, page and JSON."""
    from learned.policy import git_commit

    started, why = time.perf_counter(), _robustness_check(s)
    r = StudyResult(out, s, retrained_why=why, estimate=estimate("robustness", s, out))
    if why is not None:
        say(_say("retrained_pending", why=why))
    for preset, (ss, root) in (sides := _sides(s, out)).items():
        t0 = time.perf_counter()
        make_directory(out / preset, root=out)  # a link planted at a side is refused
        say(_say("side_start", side=preset, out=out / preset))
        argv = ["mapopt", "reproduce", *settings_argv("reproduce", ss), "--out", str(out / preset)]
        rr = _reproduce(ss, out / preset, root, progress, shlex.join(argv), say)
        r.summaries.update({f"{preset}/{n}": v for n, v in rr.summaries.items()})
        r.wall_s[preset], r.sides[preset] = time.perf_counter() - t0, _side(rr)
    r.wall_s["total"] = time.perf_counter() - started
    c, commit, tol = _Compare(s, r.sides, why), git_commit(), ROB["tolerances"]
    r.files.update(c.figures(make_directory(out / "figures", root=out)))
    changes = config_changes(c.paper.config, c.realistic.config)
    v = _common(sides["realistic"][0], commit, command) | c.fields() | {"retrained_why": why}
    v.update(match=_pct(tol["match"]), grid_tolerance=_pct(tol["grid"]))
    v.update(
        took=harness.format_duration(r.wall_s["total"]),
        changes="\n".join(f"- {x}" for x in changes) or "- none",
    )
    v["paper_source"] = "`paper/sweeps`"
    if s.paper_dir is not None:
        v["paper_source"] = _say("paper_source", paper_dir=s.paper_dir)
    v.update(computed=r.estimate["runs_pending"], total=r.estimate["runs_total"])
    v.update(paper_text=REP["presets"]["paper"], realistic_text=REP["presets"]["realistic"])
    page = _page("robustness", v)
    r.files["robustness_md"] = store.write_text(out / ROB["report"], page, root=out)
    planners, meta = {}, {}
    for n, x in r.sides.items():
        planners[n] = {q: dataclasses.asdict(interval(x.rate(q))) for q in ranking(x)}
        for i, q in enumerate(ranking(x)):
            planners[n][q].update(rank=i + 1, mbs_share=x.mbs(q))
    for p, (x, _) in sides.items():
        meta[p] = {"dir": p, "settings": x, "config": r.sides[p].config}
        meta[p]["estimate"] = r.estimate["sides"][p]
    more = dict(retrained={"policy": s.retrained, "run": why is None, "why_not": why}, sides=meta)
    more.update(config_changes=changes, planners=planners, orderings=c.orders, claims=c.claims)
    _write_meta(r, "robustness", command, commit, paper_dir=s.paper_dir, **more, grid=c.rows)
    r.wall_s["total"] = time.perf_counter() - started
    return r
