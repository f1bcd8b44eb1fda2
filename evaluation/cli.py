"""The ``mapopt`` command line.

Bad input ends with exit status 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import textwrap
from collections.abc import Sequence

import numpy as np

from evaluation.cost import format_duration
from evaluation.store import dumps_json
from mapopt import ScenarioConfig
from mapopt.config import DELTA_MODES, MOBILITY_MODELS, PRESETS
from mapopt.energy import VERTICAL_MODELS, RotaryWingConfig
from mapopt.planning import rollout
from mapopt.units import BPS_PER_MBPS


class _UsageError(Exception):
    """Bad command-line input: reported on one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise _UsageError(message)


# plain ASCII decimal only: int() and float() also take "1_000", " 3", unicode digits
_INTEGER_TEXT = re.compile(r"[+-]?[0-9]+")
_DECIMAL_TEXT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE_TEXT = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


def _parse_number(text: str, cast: type) -> int | float:
    """``cast(text)`` of a plain decimal number (``cast`` int or float); ``ValueError`` for
    anything else. A float may also be nan or inf (for the caller's bound to refuse)."""
    if cast is int:
        if not _INTEGER_TEXT.fullmatch(text):
            raise ValueError(f"{text!r} is not an integer")
        try:
            return int(text)
        except ValueError:  # beyond Python's limit on the digits of int()
            raise ValueError(f"{text[:20]!r}... has too many digits") from None
    if not (_DECIMAL_TEXT.fullmatch(text) or _NON_FINITE_TEXT.fullmatch(text)):
        raise ValueError(f"{text!r} is not a number")
    return float(text)


def _bounded(
    cast: type, low: float, *, strict: bool = False, also: tuple = (), also_text: str = ""
):
    """An argparse ``type``: ``cast`` of the text (plain decimal), finite, and >= ``low``
    (> if ``strict``), or one of ``also`` (described by ``also_text``); anything else is one
    clear message (exit status 2)."""
    bound = f"{'>' if strict else '>='} {low:g}" + (f", or {also_text}" if also_text else "")

    def parse(text: str):
        try:
            value = _parse_number(text, cast)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        if value in also:
            return value
        if not math.isfinite(value) or value < low or (strict and value == low):
            finite = "a finite number " if cast is float else ""
            raise argparse.ArgumentTypeError(f"{text!r} must be {finite}{bound}")
        return value

    return parse


def _path(text: str) -> str:
    """An argparse ``type`` of a file or directory: not empty (an empty --out would write
    into the current directory)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path names no file or directory")
    return text


def _setting(text: str) -> tuple[str, object]:
    """An argparse ``type`` of ``--set KEY=VALUE``: a ScenarioConfig field by its dotted name
    and a value read as the policy options are (plain decimal numbers, true/false, none,
    else text; a comma makes a tuple, for vector fields). The field and the value are
    checked by the config's own constraints when the config is built."""
    key, sep, value = text.partition("=")
    if not sep or not key or key != key.strip():
        raise argparse.ArgumentTypeError(
            f"{text!r} is not KEY=VALUE (e.g. map_radio.carrier_hz=28e9)"
        )
    from evaluation.policies import parse_value

    parts = value.split(",")
    return key, tuple(parse_value(v) for v in parts) if len(parts) > 1 else parse_value(value)


_positive_int = _bounded(int, 1)
_nonnegative_int = _bounded(int, 0)
_nonnegative_float = _bounded(float, 0.0)
_positive_float = _bounded(float, 0.0, strict=True)


DEFAULT_PRESET = "paper"
"""The scenario preset of every command without ``--preset`` (``ScenarioConfig()``)."""


def _preset_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default=None,
        metavar="NAME",
        help=f"scenario preset ScenarioConfig.preset(NAME), one of {', '.join(PRESETS)} "
        f"(default {DEFAULT_PRESET}: the paper's); the other options apply on top of it",
    )


def _preset_name(args: argparse.Namespace) -> str:
    return DEFAULT_PRESET if args.preset is None else args.preset


def _preset_config(name: str) -> ScenarioConfig:
    """``ScenarioConfig.preset(name)``; an unknown name is a usage error naming --preset."""
    try:
        return ScenarioConfig.preset(name)
    except ValueError as err:
        raise _UsageError(
            f"--preset: {' '.join(str(err).split())} (known: {', '.join(PRESETS)})"
        ) from None


# (option's attribute, ScenarioConfig field it sets); an option not given keeps the preset's
_NETWORK_FIELDS = (
    ("maps", "n_maps"),
    ("ues", "n_ues"),
    ("ue_speed_mps", "mobility.ue_speed_mps"),
    ("area_m", "area_size_m"),
    ("bandwidth_mode", "link.bandwidth_mode"),
)


def _network_arguments(p: argparse.ArgumentParser, *, ues: bool) -> None:
    """The preset, scenario-size and radio options shared by simulate, compare and snapshot;
    each one not given keeps the preset's value (the paper's default in brackets)."""
    _preset_argument(p)
    p.add_argument("--maps", type=_positive_int, help="number of MAPs M (preset's; paper 3)")
    if ues:
        p.add_argument("--ues", type=_nonnegative_int, help="number of UEs K (preset's; paper 25)")
        p.add_argument(
            "--ue-speed-mps",
            type=_nonnegative_float,
            help="UE speed when moving, m/s (preset's; paper 0.8)",
        )
    p.add_argument(
        "--area-m", type=_nonnegative_float, help="side of the area, m (preset's; paper 200)"
    )
    p.add_argument(
        "--bandwidth-mode",
        choices=("full", "shared"),
        help="every link gets the full band (paper) or APs share it (preset's; paper full)",
    )
    p.add_argument(
        "--set",
        type=_setting,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set any ScenarioConfig field by its dotted name, after the options above "
        "(repeatable; e.g. --set map_radio.carrier_hz=28e9 --set link.nakagami_m=2); "
        "checked by the config's own constraints (docs/model.md lists every field)",
    )


def _network_config(args: argparse.Namespace, **changes: object) -> ScenarioConfig:
    """The preset's config with the network options given and ``changes`` on top."""
    base = _preset_config(_preset_name(args))
    for attr, key in _NETWORK_FIELDS:
        value = getattr(args, attr, None)
        if value is not None:
            changes[key] = value
    for key, value in getattr(args, "set", None) or ():
        changes[key] = value  # last: --set names the field itself
    try:
        return base.replace(**changes)
    except ValueError as err:
        raise _UsageError(str(err)) from None


def _scenario_arguments(p: argparse.ArgumentParser) -> None:
    _network_arguments(p, ues=True)
    p.add_argument(
        "--scenario",
        choices=("static", "moving"),
        default="moving",
        help="static UEs, or clusters on random waypoints (default moving, as compare)",
    )
    p.add_argument("--steps", type=_positive_int, default=300, help="slots to simulate (300)")
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed (0)")


def _config_from(args: argparse.Namespace) -> ScenarioConfig:
    """The scenario of simulate and compare: the preset, the options given, ``--steps``
    and ``--scenario`` (which always sets the mobility model)."""
    moving = args.scenario == "moving"
    return _network_config(
        args,
        episode_length_slots=args.steps,
        **{"mobility.model": "group_random_waypoint" if moving else "static"},
    )


def simulate(config: ScenarioConfig, steps: int, seed: int) -> dict[str, float | None]:
    """One seeded episode with every MAP hovering at its start position (served fraction
    None when nothing was demanded)."""
    from baselines.simple import HoverPlanner  # baselines imports the optimizers: only here

    run = rollout(HoverPlanner(), config, seed, steps)
    demand = np.sum(run.total_demand_bps)
    return {
        "sum_rate_mbps": float(np.mean(run.sum_rate_bps)) / BPS_PER_MBPS,
        "total_demand_mbps": float(np.mean(run.total_demand_bps)) / BPS_PER_MBPS,
        # no demand: no fraction of it was served (None, as compare's summary has it)
        "served_fraction": float(np.sum(run.sum_rate_bps) / demand) if demand > 0 else None,
        "map_coverage": float(np.mean(run.coverage)),
        "steps": steps,
        "seed": seed,
    }


def _finite_or_none(value: object) -> object:
    """``value``, or None where it is a non-finite float (strict JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _check_size(
    cfg: ScenarioConfig, policies: list[str], runs: int, steps: int, jobs: int, backend: str
) -> None:
    """Refuse a sweep that would not fit in memory, with its estimate (before any array
    is allocated), and print the estimate of a long one first."""
    from evaluation.harness import check_fits, estimate_sweep

    estimate = estimate_sweep(cfg, policies, runs, steps, jobs, backend)
    check_fits(estimate)
    if estimate.wall_s > LARGE_SWEEP_S or estimate.memory_bytes > LARGE_SWEEP_BYTES:
        print(f"mapopt: estimate: {estimate.describe()}", file=sys.stderr, flush=True)


def _cmd_simulate(args: argparse.Namespace) -> int:
    cfg = _config_from(args)
    try:
        _check_size(cfg, ["hover"], 1, args.steps, 1, "local")
        result = {**simulate(cfg, args.steps, args.seed), "preset": _preset_name(args)}
    except ValueError as err:
        raise _UsageError(" ".join(str(err).split())) from None
    if args.json:
        print(dumps_json(result))
    else:
        served = result["served_fraction"]
        print(
            f"hover, preset {result['preset']}, M={cfg.n_maps}, K={cfg.n_ues}, "
            f"{args.scenario} UEs, {args.steps} slots, "
            f"seed {args.seed}: time-averaged sum-rate {result['sum_rate_mbps']:.1f} Mbps "
            f"(demand {result['total_demand_mbps']:.1f} Mbps, served fraction "
            f"{'n/a' if served is None else f'{served:.3f}'}, "
            f"MAP coverage {result['map_coverage']:.3f})"
        )
    return 0


# -- mapopt compare ------------------------------------------------------------------------

COLUMNS_HELP = """\
columns of the table (one row per policy; means over runs, rates in Mbps):
  R [Mbps]  time-averaged sum-rate R of problem P1, mean over the runs
  ±95%      half-width of its 95 % t confidence interval over the runs
  served    fraction of the demanded bits that were served
  load      mean MAP load L_i(t) = n_i / K(t): share of the active UEs one MAP serves
  cover     MAP coverage, the sum of L_i(t): share served by any MAP (not the MBS)
  kJ/MAP    propulsion energy of one MAP over the run, kJ (rotary-wing model, Zeng 2019;
            hovering costs about 0.17 kJ per 1 s slot), mean over the MAPs and runs
  Mbit/J    delivered bits (sum-rate x slot duration, summed over the slots) per joule
            of propulsion energy of all MAPs, Mbit/J, mean over the runs
  viol      moves the environment had to change to keep the constraints, all runs
  ms/slot   mean wall time of one decision (planner.act), one thread per planner
  p95 ms    95th percentile of that decision time
  fail      solver failures the planner counted (- if it keeps no count)"""
"""What ``mapopt compare --help`` and the README say about the table's columns."""

LARGE_SWEEP_S = 60.0
"""Sweeps estimated to take longer (wall) than this print their estimate first..."""
LARGE_SWEEP_BYTES = 2 * 2**30
"""... and so do those estimated to need more memory than this."""


def default_compare_out(cfg: ScenarioConfig, seed: int, steps: int, policies: list[str]) -> str:
    """``results/compare-HASH``: HASH of what makes a sweep's runs, so two compares with
    different settings never write to the same directory (and the same one resumes)."""
    import hashlib

    from evaluation.store import sweep_fingerprint

    if not isinstance(cfg, ScenarioConfig):
        raise TypeError(f"cfg={cfg!r:.80} is invalid: must be a ScenarioConfig")
    if not isinstance(policies, list | tuple) or not all(isinstance(p, str) for p in policies):
        raise TypeError(
            f"policies={policies!r:.80} is invalid: must be a list or tuple of policy strings"
        )

    key = sweep_fingerprint(cfg, seed, steps) + "\n" + "\n".join(policies)
    return f"results/compare-{hashlib.sha1(key.encode()).hexdigest()[:8]}"


def _load_average() -> float | None:
    """The 1-minute load average, or None where the system does not tell."""
    import os

    try:
        return os.getloadavg()[0]
    except (OSError, AttributeError):
        return None


def _conditions(jobs: int, backend: str, load_before: float | None) -> str:
    """The footer line: under which conditions the decision times were measured."""
    from evaluation.harness import DECISION_THREADS, cores

    where = {
        "local": "in this process" if jobs == 1 else "in loky worker processes",
        "ray": "as Ray tasks",
    }[backend]
    at_once = "-1 (all cores)" if jobs == -1 else str(jobs)
    load_after = _load_average()
    load = (
        "load average n/a"
        if load_before is None or load_after is None
        else f"load average {load_before:.2f} at the start, {load_after:.2f} at the end"
    )
    return (
        f"decision times: {DECISION_THREADS} thread per planner, --jobs {at_once} "
        f"({backend} backend, {where}), {cores()} cores, {load}"
    )


_jobs = _bounded(int, 1, also=(-1,), also_text="-1 for all cores")
"""Runs at once: >= 1, or -1 for all cores."""


def _add_compare_parser(sub) -> None:
    from evaluation.policies import DEFAULT_POLICIES, DESCRIPTIONS, REGISTRY

    names = "\n".join(f"  {name:<18} {DESCRIPTIONS.get(name, '')}" for name in REGISTRY)
    p = sub.add_parser(
        "compare",
        help="every policy on the same seeded realisations: scores, CSV and figures",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=textwrap.fill(
            "Run each policy for --runs seeded episodes of --steps slots on identical "
            "realisations (common random numbers: run r has the same MAP deployment, UE "
            "trajectories, demands and channel draws for every policy) and score the "
            "time-averaged sum-rate (P1) with its 95 % t confidence interval, the served "
            "fraction of the demand, the MAP load and coverage, the propulsion energy per MAP "
            "and the delivered bits per joule, constraint violations and "
            "decision times. Writes DIR/summary.json, DIR/per_slot.csv, DIR/sum_rate.png, "
            "DIR/load.png, DIR/trajectories.png and one file per finished run under DIR/runs/; "
            "rerunning the same command after an interruption resumes where it stopped.",
            width=79,
        ),
        epilog="policies (options after ':' as key=value, separated by commas):\n"
        f"{names}\n\n"
        f"{COLUMNS_HELP}\n\n"
        "examples: centralized:tau=200   receding-horizon:horizon=5,replan_every=1\n"
        f"default --policies: {','.join(DEFAULT_POLICIES)}\n"
        "(only those available now; an explicitly named one that is unavailable is an error)",
    )
    p.add_argument(
        "--scenario",
        choices=("static", "moving"),
        default="moving",
        help="static UEs, or clusters on random waypoints (default moving)",
    )
    _network_arguments(p, ues=True)
    p.add_argument("--steps", type=_positive_int, default=200, help="slots per run (200)")
    p.add_argument("--runs", type=_positive_int, default=4, help="seeded runs per policy (4)")
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="seed of the sweep (0)")
    p.add_argument(
        "--policies",
        default=None,
        metavar="LIST",
        help="comma-separated policy strings (default: the available ones of the list below)",
    )
    p.add_argument(
        "--out",
        type=_path,
        default=None,
        metavar="DIR",
        help="output directory, also the resume state (default results/compare-HASH, HASH "
        "a short hash of the config, seed, steps and policies: another compare never "
        "shares it)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: this process or joblib worker processes; ray: Ray tasks (default local)",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="Ray cluster address (e.g. auto, or host:port); default: a local Ray instance",
    )
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=-1,
        metavar="J",
        help="runs at once (default -1: all cores, or no cap on Ray; 1: in this process)",
    )
    p.add_argument(
        "--energy-vertical-model",
        choices=VERTICAL_MODELS,
        default=None,
        help="how the propulsion energy charges vertical motion: climb_only (W v_z when "
        "climbing), signed (also earns it back descending) or none (default climb_only, "
        "RotaryWingConfig's)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print summary.json instead of a table")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args: argparse.Namespace) -> int:
    from evaluation.harness import run_sweep
    from evaluation.policies import DEFAULT_POLICIES, available, parse_policies

    if args.address is not None and args.backend != "ray":
        raise _UsageError("--address needs --backend ray")
    cfg = _config_from(args)
    vertical = args.energy_vertical_model
    energy = RotaryWingConfig() if vertical is None else RotaryWingConfig(vertical_model=vertical)
    try:
        if args.policies is None:
            status = available(DEFAULT_POLICIES)
            policies = [p for p, why in status.items() if why is None]
            skipped = [p for p, why in status.items() if why is not None]
            if skipped:
                print(
                    f"mapopt: skipping unavailable policies: {', '.join(skipped)}", file=sys.stderr
                )
        else:
            specs = parse_policies(args.policies)
            for spec in specs:  # values by their declared type, before the estimate reads them
                spec.check_options()
            policies = [s.text for s in specs]
        if args.backend == "ray":
            import importlib.util

            if importlib.util.find_spec("ray") is None:
                raise _UsageError("--backend ray needs the ray package (pip install ray)")
        if args.out is None:
            args.out = default_compare_out(cfg, args.seed, args.steps, policies)
        _check_size(cfg, policies, args.runs, args.steps, args.jobs, args.backend)
        load_before = _load_average()
        summary = run_sweep(
            cfg,
            policies,
            runs=args.runs,
            steps=args.steps,
            seed=args.seed,
            out_dir=args.out,
            backend=args.backend,
            jobs=args.jobs,
            address=args.address,
            progress=not args.no_progress,
            plots=not args.no_plots,
            energy_model=energy,
            preset=_preset_name(args),
        )
    except ValueError as err:  # a PolicyError too
        raise _UsageError(" ".join(str(err).split())) from None
    except OSError as err:
        raise _UsageError(f"cannot write {args.out}: {err.strerror or err}") from None
    except KeyboardInterrupt:
        print(
            f"mapopt: interrupted; finished runs are kept in {args.out}: "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    if args.json:
        print(dumps_json(summary.to_dict(), indent=2))
        return 0
    print(
        f"preset {_preset_name(args)}, M={cfg.n_maps}, K={cfg.n_ues}, {args.scenario} UEs, "
        f"{args.runs} runs x {args.steps} slots, seed {args.seed}; time-averaged sum-rate R "
        f"with 95 % CI, propulsion energy ({energy.vertical_model} vertical model):"
    )
    print(summary.table())
    print(_conditions(args.jobs, args.backend, load_before))
    worst = {p: s.violations for p, s in summary.policies.items() if s.violations}
    if worst:
        print(f"warning: constraint violations (moves the env changed): {worst}")
    print(f"outputs: {', '.join(str(p) for p in summary.files.values())}")
    return 0


# -- mapopt snapshot -----------------------------------------------------------------------

_SNAPSHOT_COLUMNS = ("x", "y", "z", "demand_bps")


def _number(value: object, where: str) -> float:
    """A JSON number (int or float, not a bool or a string) as a finite float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        what = "is a string, not" if isinstance(value, str) else "is not"
        raise _UsageError(f"{where}: {value!r} {what} a JSON number")
    try:
        out = float(value)
    except OverflowError:  # an integer beyond the float range
        raise _UsageError(f"{where}: {str(value)[:20]}... is not a finite number") from None
    if not math.isfinite(out):
        raise _UsageError(f"{where}: {value!r} is not a finite number")
    return out


def _field(text: str, where: str, column: str) -> float:
    """A CSV field: a plain decimal number (blanks around it allowed), finite."""
    value = text.strip(" \t")
    if not (_DECIMAL_TEXT.fullmatch(value) or _NON_FINITE_TEXT.fullmatch(value)):
        raise _UsageError(
            f"{where}, column {column}: {value!r} is not a plain decimal number "
            "(digits 0-9, optional sign, point and exponent)"
        )
    out = float(value)
    if not math.isfinite(out):
        raise _UsageError(f"{where}, column {column}: {value!r} is not a finite number")
    return out


def _read_text(path: str) -> str:
    if path == "-":
        return sys.stdin.read()
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except OSError as err:
        raise _UsageError(f"cannot read {path}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise _UsageError(f"cannot read {path}: not a UTF-8 text file") from None


def _ues_from_csv(text: str, name: str) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    import csv

    rows = [
        (i, row)
        for i, row in enumerate(csv.reader(text.splitlines()), start=1)
        if row and any(c.strip() for c in row)
    ]
    if not rows:
        raise _UsageError(f"{name}: empty file (expected a header x,y[,z][,demand_bps])")
    head_line, header = rows[0]
    cols = [c.strip().lower() for c in header]
    unknown = [c for c in cols if c not in _SNAPSHOT_COLUMNS]
    if unknown or "x" not in cols or "y" not in cols or len(set(cols)) != len(cols):
        raise _UsageError(
            f"{name} line {head_line}: header {','.join(cols)!r} is not x,y[,z][,demand_bps]"
        )
    values, wheres = [], []
    for line, row in rows[1:]:
        where = f"{name} line {line}"
        if len(row) != len(cols):
            raise _UsageError(f"{where}: {len(row)} fields, expected {len(cols)}")
        values.append([_field(v, where, c) for v, c in zip(row, cols, strict=True)])
        if "demand_bps" in cols:
            _demand(values[-1][cols.index("demand_bps")], where)
        wheres.append(where)
    if not values:
        raise _UsageError(f"{name}: no UE rows after the header")
    arr = np.asarray(values)
    xyz = [cols.index(c) for c in ("x", "y", "z") if c in cols]
    demand = arr[:, cols.index("demand_bps")] if "demand_bps" in cols else None
    return arr[:, xyz], demand, wheres


def _demand(value: float, where: str) -> float:
    if value < 0:
        raise _UsageError(f"{where}: demand_bps {value:g} is negative (must be >= 0 bit/s)")
    return value


def _ues_from_json(text: str, name: str) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    try:
        data = json.loads(text)
    except ValueError as err:
        raise _UsageError(f"{name}: not valid JSON ({err})") from None
    if isinstance(data, dict) and "ues" in data:
        data = data["ues"]
    if not isinstance(data, list) or not data:
        raise _UsageError(f"{name}: expected a non-empty list of [x, y(, z)] or objects")
    points, demands = [], []
    for i, item in enumerate(data):
        where = f"{name} item {i}"
        if isinstance(item, dict):
            unknown = sorted(set(item) - set(_SNAPSHOT_COLUMNS))
            if unknown or "x" not in item or "y" not in item:
                raise _UsageError(f"{where}: keys must be x, y[, z][, demand_bps]")
            points.append([_number(item[c], where) for c in ("x", "y", "z") if c in item])
            demands.append(
                _demand(_number(item["demand_bps"], where), where) if "demand_bps" in item else None
            )
        elif isinstance(item, list) and len(item) in (2, 3):
            points.append([_number(v, where) for v in item])
            demands.append(None)
        else:
            raise _UsageError(f"{where}: expected [x, y], [x, y, z] or an object")
    if len({len(p) for p in points}) != 1:
        raise _UsageError(f"{name}: give z for every UE or for none")
    if any(d is None for d in demands) and any(d is not None for d in demands):
        raise _UsageError(f"{name}: give demand_bps for every UE or for none")
    demand = None if demands[0] is None else np.asarray(demands, dtype=float)
    wheres = [f"{name} item {i}" for i in range(len(points))]
    return np.asarray(points, dtype=float), demand, wheres


def read_ue_file(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    """UE positions (K, 2 or 3) and demands (K,) or None from a CSV or JSON file ('-': stdin).

    CSV needs a header with columns ``x,y`` and optionally ``z`` and ``demand_bps``;
    JSON is a list of ``[x, y]``, ``[x, y, z]`` or objects with those keys. Numbers are
    plain decimal (CSV: ``1_000`` or unicode digits are refused, blanks around a field
    allowed) or JSON numbers (not strings); a bad file raises ``ValueError`` naming it,
    the line (CSV) or item (JSON) and the column.
    """
    import os

    if not isinstance(path, str | os.PathLike):
        raise TypeError(f"path={path!r:.80} is invalid: must be a file path (str) or '-'")
    try:
        positions, demand, _ = _read_ues(os.fspath(path))
    except _UsageError as err:
        raise ValueError(f"path={os.fspath(path)!r} is invalid: {err}") from None
    return positions, demand


def _read_ues(path: str) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    """:func:`read_ue_file` and, per UE, where it is in the file ("F line 3", "F item 2")."""
    text = _read_text(path)
    name = "<stdin>" if path == "-" else path
    is_json = path.lower().endswith(".json") or text.lstrip()[:1] in ("[", "{")
    return _ues_from_json(text, name) if is_json else _ues_from_csv(text, name)


def _check_in_zone(ues: np.ndarray, wheres: list[str], area_m: float) -> None:
    """UEs must stand in the area [0, W] x [0, W] (the MAPs' zone seen from above): one
    outside is refused, naming its line, rather than moved or quietly placed."""
    outside = np.flatnonzero(~np.all((ues[:, :2] >= 0.0) & (ues[:, :2] <= area_m), axis=1))
    if outside.size:
        i = int(outside[0])
        more = f" (and {outside.size - 1} more)" if outside.size > 1 else ""
        x, y = ues[i, 0], ues[i, 1]
        raise _UsageError(
            f"{wheres[i]}: UE at x={x:g}, y={y:g} is outside the area [0, {area_m:g}] m x "
            f"[0, {area_m:g}] m{more}; give --area-m or move the UE"
        )


def _add_snapshot_parser(sub) -> None:
    p = sub.add_parser(
        "snapshot",
        help="best static MAP positions for one set of UE positions",
        description="Read UE positions (and optionally demands) from FILE and place the MAPs "
        "to maximise the mean-channel sum-rate R (baselines.solve_snapshot); print the "
        "positions, the sum-rate and who serves the UEs. FILE is CSV with a header "
        "x,y[,z][,demand_bps] (metres, bit/s) or JSON: a list of [x, y], [x, y, z] or "
        "objects with those keys; '-' reads standard input. Missing demands default to "
        "the scenario's mean demand (1e9 bit/s = 1000 Mbps). Every UE must stand in the "
        "area [0, W] x [0, W], W = --area-m: one outside is refused, naming its line. "
        "Example: mapopt snapshot examples/ues.csv",
    )
    p.add_argument(
        "file", type=_path, metavar="FILE", help="CSV or JSON file of UE positions, or -"
    )
    _network_arguments(p, ues=False)
    p.add_argument(
        "--method",
        choices=("kmeans", "nlp", "grid"),
        default="nlp",
        help="kmeans centroids, multi-start NLP (default), or exhaustive grid (M <= 2)",
    )
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed (0)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_snapshot)


def _cmd_snapshot(args: argparse.Namespace) -> int:
    ues, demand, wheres = _read_ues(args.file)
    cfg = _network_config(args)
    _check_in_zone(ues, wheres, cfg.area_size_m)
    if demand is None:
        demand = np.full(ues.shape[0], cfg.traffic.demand_mean_bps)
    from baselines.snapshot import solve_snapshot

    try:
        positions, result = solve_snapshot(
            ues, demand, cfg, n_maps=cfg.n_maps, method=args.method, seed=args.seed
        )
    except ValueError as err:
        raise _UsageError(" ".join(str(err).split())) from None
    serving = np.asarray(result.serving)
    total = float(np.sum(demand))
    out = {
        "method": args.method,
        "preset": _preset_name(args),
        "n_maps": int(positions.shape[0]),
        "n_ues": int(ues.shape[0]),
        "map_positions_m": positions.tolist(),
        "sum_rate_mbps": float(result.sum_rate_bps) / BPS_PER_MBPS,
        "total_demand_mbps": total / BPS_PER_MBPS,
        "served_fraction": float(result.sum_rate_bps) / total if total > 0 else None,
        "ues_per_map": [int(np.sum(serving == i)) for i in range(positions.shape[0])],
        "ues_on_mbs": int(np.sum(serving < 0)),
    }
    if args.json:
        print(dumps_json(out))
        return 0
    print(f"{out['n_ues']} UEs, {out['n_maps']} MAPs, method {args.method}:")
    print(f"{'MAP':>4} {'x [m]':>9} {'y [m]':>9} {'z [m]':>9} {'UEs':>5}")
    for i, (x, y, z) in enumerate(positions):
        print(f"{i:>4} {x:>9.2f} {y:>9.2f} {z:>9.2f} {out['ues_per_map'][i]:>5}")
    served = "n/a" if out["served_fraction"] is None else f"{out['served_fraction']:.3f}"
    print(
        f"sum-rate {out['sum_rate_mbps']:.1f} Mbps (mean channel; demand "
        f"{out['total_demand_mbps']:.1f} Mbps, served fraction {served}, "
        f"{out['ues_on_mbs']} UEs on the MBS)"
    )
    return 0


def _train_config_from(args: argparse.Namespace):
    """The TrainConfig of ``mapopt train``: a fresh run, or one resumed from a checkpoint."""
    from learned.ppo import PPOConfig
    from learned.train import TrainConfig, resume_config

    if args.resume is not None:
        changes = {"threads": args.threads, "progress": not args.no_progress}
        if args.runs is not None:
            changes["runs"] = args.runs
        if args.checkpoint_every is not None:
            changes["checkpoint_every"] = args.checkpoint_every
        for key, value in (
            ("backend", args.backend),
            ("address", args.address),
            ("rollout_workers", args.workers),
        ):
            if value is not None:
                changes[key] = value
        try:
            cfg = resume_config(args.resume, **changes)
        except (OSError, ValueError) as err:
            raise _UsageError(f"--resume: {err}") from None
        kept = {  # may be repeated with the checkpoint's value, not changed
            "--algo": (args.algo, cfg.algo),
            "--num-envs": (args.num_envs, cfg.num_envs),
            "--seed": (args.seed, cfg.seed),
            "--lr": (args.lr, cfg.ppo.learning_rate),
            "--episode-slots": (args.episode_slots, cfg.scenario.episode_length_slots),
            "--out": (args.out, None),
            "--clip-reading": (args.clip_reading, None),
            "--constant-lr": (args.constant_lr or None, not cfg.ppo.anneal_lr or None),
            "--team-reward": (args.team_reward, cfg.team_reward),
            "--rollout-block": (args.rollout_block, cfg.rollout_block),
            "--preset": (args.preset, _resumed_preset(args.preset, cfg)),
            "--link-features": (args.link_features or None, cfg.model.link_features or None),
            "--mobility": (args.mobility, cfg.scenario.mobility.model),
            "--neighbour-ues": (
                args.neighbour_ues,
                cfg.scenario.observation.max_neighbour_ues,
            ),
            "--delta-mode": (args.delta_mode, cfg.scenario.reward.delta_mode),
            "--init-from": (args.init_from, cfg.init_from),
        }
        for flag, (given, saved) in kept.items():
            if given is not None and given != saved:
                raise _UsageError(
                    f"{flag} cannot be set when resuming (the run keeps the checkpoint's settings "
                    "and directory)"
                )
        return cfg
    if args.algo is None:
        raise _UsageError("--algo is required (or give --resume CKPT)")
    if args.workers is not None and args.backend != "ray":
        raise _UsageError("--workers needs --backend ray")
    try:
        ppo_changes = {} if args.lr is None else {"learning_rate": args.lr}
        if args.constant_lr:
            ppo_changes["anneal_lr"] = False
        ppo = (
            PPOConfig(**ppo_changes)
            if args.clip_reading is None
            else PPOConfig.reading(args.clip_reading, **ppo_changes)
        )
        scenario = _preset_config(_preset_name(args))
        if args.episode_slots is not None:
            scenario = scenario.replace(episode_length_slots=args.episode_slots)
        if args.mobility is not None:
            scenario = scenario.replace(**{"mobility.model": args.mobility})
        if args.neighbour_ues is not None:
            scenario = scenario.replace(**{"observation.max_neighbour_ues": args.neighbour_ues})
        if args.delta_mode is not None:
            scenario = scenario.replace(**{"reward.delta_mode": args.delta_mode})
        from learned.model import ModelConfig

        return TrainConfig(
            algo=args.algo,
            model=ModelConfig.for_algorithm(args.algo, link_features=args.link_features),
            runs=10_000 if args.runs is None else args.runs,
            num_envs=16 if args.num_envs is None else args.num_envs,
            seed=0 if args.seed is None else args.seed,
            scenario=scenario,
            scenario_preset=_preset_name(args),
            ppo=ppo,
            team_reward=1.0 if args.team_reward is None else args.team_reward,
            threads=args.threads,
            out_dir="runs" if args.out is None else args.out,
            checkpoint_every=10 if args.checkpoint_every is None else args.checkpoint_every,
            progress=not args.no_progress,
            rollout_block=args.rollout_block,
            backend="local" if args.backend is None else args.backend,
            address=args.address,
            rollout_workers=2 if args.workers is None else args.workers,
            init_from=args.init_from,
        )
    except ValueError as err:
        raise _UsageError(str(err)) from None


def _resumed_preset(given: str | None, cfg) -> str | None:
    """The preset of a resumed run as ``--preset`` would have to name it: the one its
    checkpoint records, or (an older checkpoint) ``given`` if the run's scenario is that
    preset's with the run's slots."""
    if cfg.scenario_preset is not None or given is None:
        return cfg.scenario_preset
    slots = cfg.scenario.episode_length_slots
    same = _preset_config(given).replace(episode_length_slots=slots) == cfg.scenario
    return given if same else None


def _cmd_train(args: argparse.Namespace) -> int:
    from learned.train import train

    cfg = _train_config_from(args)
    try:
        result = train(cfg)
    except (OSError, ValueError) as err:
        raise _UsageError(" ".join(str(err).split())) from None
    m = result.final_metrics
    nan = float("nan")
    summary = {
        "algo": cfg.algo,
        "preset": cfg.scenario_preset,
        "run_dir": str(result.run_dir),
        "metrics": str(result.metrics_path),
        "checkpoint": str(result.checkpoint_path),
        "policy": str(result.policy_path),
        "updates": result.updates_done,
        "runs": result.runs_done,
        "agent_steps": result.agent_steps,
        "wall_s": round(result.wall_s, 1),
        "interrupted": result.interrupted,
        "reward_mean": m.get("reward_mean", nan),
        "sum_rate_mbps": m.get("sum_rate_mbps", nan),
        "coverage": m.get("coverage", nan),
    }
    if args.json:  # strict JSON: a metric that does not exist yet is null
        print(dumps_json({k: _finite_or_none(v) for k, v in summary.items()}))
    else:
        state = "stopped after" if result.interrupted else "trained"
        print(
            f"{cfg.algo} {state} {result.runs_done} runs ({result.updates_done} updates, "
            f"{result.wall_s:.0f} s); last update: reward {summary['reward_mean']:.3f}, "
            f"sum-rate {summary['sum_rate_mbps']:.0f} Mbps, coverage "
            f"{summary['coverage']:.2f}; metrics {result.metrics_path}, "
            f"checkpoint {result.checkpoint_path}"
        )
    if result.interrupted:
        print(
            f"mapopt: interrupted; resume with --resume {result.checkpoint_path}", file=sys.stderr
        )
        return 130
    return 0


def _add_train_parser(sub) -> None:
    t = sub.add_parser(
        "train",
        help="train DA-PPO or SA-PPO (Algorithm 1): metrics CSV and checkpoints",
        description="Train the dual-attention (da-ppo) or single-attention (sa-ppo) agents on "
        "the paper's training scenario (or --preset's): random MAP deployments, static UEs, "
        "runs of 300 slots; "
        "--num-envs runs are played in parallel per PPO update. Writes "
        "OUT/<algo>-seed<S>/metrics.csv (a row per update), checkpoint.pt and policy.pt. "
        "Ctrl-C writes a checkpoint; --resume CKPT continues the same run and curve in the "
        "checkpoint's directory (--runs then sets the new total).",
    )
    t.add_argument("--algo", choices=("da-ppo", "sa-ppo"), help="algorithm to train")
    _preset_argument(t)
    t.add_argument(
        "--runs", type=_positive_int, help="training runs (episodes) in total (default 10000)"
    )
    t.add_argument(
        "--num-envs", type=_positive_int, help="runs played in parallel per update (default 16)"
    )
    t.add_argument("--seed", type=_nonnegative_int, help="random seed (default 0)")
    t.add_argument(
        "--out", type=_path, metavar="DIR", help="parent of the run directory (default runs)"
    )
    t.add_argument(
        "--resume", type=_path, metavar="CKPT", help="continue from this training checkpoint"
    )
    t.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1)")
    t.add_argument(
        "--clip-reading",
        choices=("asymmetric", "policy_value", "standard"),
        help="PPO clip: a reading of the paper's (eps1, eps2) = (0.01, 0.5), or the standard "
        "0.2 (default: learned.ppo.PPOConfig's)",
    )
    t.add_argument("--lr", type=_positive_float, help="Adam learning rate (default: PPOConfig's)")
    t.add_argument(
        "--constant-lr", action="store_true", help="no linear decay of the learning rate"
    )
    t.add_argument(
        "--team-reward",
        type=_nonnegative_float,
        help="weight w in [0, 1] of the team-mean reward in each agent's signal (default 1; "
        "the paper's per-agent reward is 0)",
    )
    t.add_argument(
        "--episode-slots", type=_positive_int, help="slots per training run T_e (default 300)"
    )
    t.add_argument(
        "--mobility",
        choices=MOBILITY_MODELS,
        help="how the training UEs move: static (Algorithm 1, the default) or "
        "group_random_waypoint (the test scenario's, at the preset's speed)",
    )
    t.add_argument(
        "--neighbour-ues",
        type=_positive_int,
        metavar="N",
        help="UEs each training MAP senses, its N nearest (default: the preset's, the "
        "paper's 15; the shipped da-ppo senses 18 when deployed)",
    )
    t.add_argument(
        "--delta-mode",
        choices=DELTA_MODES,
        help="the reward's distance shaping delta_i (default gompertz, Remark 1; step: Eq. 9's "
        "indicator; none: the sum-rate alone, no pull towards the clustering targets)",
    )
    t.add_argument(
        "--init-from",
        type=_path,
        metavar="CKPT",
        help="start the network from this policy or training checkpoint's weights (fine-"
        "tuning; same architecture); optimizer, schedule and curve start afresh",
    )
    t.add_argument(
        "--link-features",
        action="store_true",
        help="the agents also read the link state: per UE message its aperture and serving "
        "AP, per MAP message its load, and their own load (learned.model.ModelConfig."
        "link_features; default: the paper's position messages)",
    )
    t.add_argument(
        "--checkpoint-every", type=_positive_int, help="updates between checkpoints (default 10)"
    )
    t.add_argument(
        "--backend",
        choices=("local", "ray"),
        help="where the rollouts run: in this process (default) or on Ray actors; ray gives "
        "the numbers of local with the same --rollout-block",
    )
    t.add_argument(
        "--address",
        metavar="A",
        help="Ray cluster to join (e.g. auto); default: start a local Ray instance",
    )
    t.add_argument(
        "--workers", type=_positive_int, help="Ray actors playing the rollouts (default 2)"
    )
    t.add_argument(
        "--rollout-block",
        type=_positive_int,
        metavar="G",
        help="play each update as blocks of G envs, each with its own seeds, so that the "
        "result does not depend on the backend (default: one batch, as the shipped runs; "
        "8 with --backend ray)",
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--json", action="store_true", help="print the summary as JSON")
    t.set_defaults(func=_cmd_train)


# -- mapopt reproduce ----------------------------------------------------------------------


def _int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(_parse_number(v.strip(" "), int) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of integers"
        ) from None
    if any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: every value must be >= 1")
    return values


def _float_list(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(_parse_number(v.strip(" "), float)) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of numbers"
        ) from None
    if any(not np.isfinite(v) or v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: every value must be a finite number >= 0")
    return values


def _size_arguments(p: argparse.ArgumentParser, *, fig4: bool) -> None:
    """The sizes, seed and jobs of reproduce's sweeps (shared by reproduce and robustness)."""
    p.add_argument(
        "--runs", type=_positive_int, help="deployments per planner, figures 4-6 (50; quick 2)"
    )
    p.add_argument(
        "--steps", type=_positive_int, help="slots of figures 5-6 and the table (1000; quick 60)"
    )
    if fig4:
        p.add_argument(
            "--fig4-steps", type=_positive_int, help="slots of figure 4 (min(300, --steps))"
        )
    p.add_argument(
        "--grid-runs", type=_positive_int, help="deployments per grid cell (min(20, --runs))"
    )
    p.add_argument(
        "--grid-steps", type=_positive_int, help="slots per grid run (min(300, --steps))"
    )
    p.add_argument("--grid-maps", type=_int_list, metavar="LIST", help="grid M values (2,4,6)")
    p.add_argument("--grid-ues", type=_int_list, metavar="LIST", help="grid K values (10,50,100)")
    p.add_argument(
        "--grid-speeds", type=_float_list, metavar="LIST", help="grid UE speeds in m/s (0.8,3)"
    )
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="seed of every sweep (0)")
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=-1,
        metavar="J",
        help="runs at once (default -1: all cores; 1: in this process)",
    )


def _add_reproduce_parser(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="every figure of the paper's Section IV (and more): PNG, CSV and results.md",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=textwrap.fill(
            "Regenerate the figures of Section IV, numbered as in the paper: (3) learning "
            "convergence from the training CSVs; (4) instantaneous sum-rate, static and moving "
            "UEs, centralized tau_c = 200 against DA-PPO; (5) sum-rate and load over a long "
            "moving episode with tau_c = 1 and 200 and DA-PPO; (6) average sum-rate against "
            "tau_c in {1, 10, 50, 200, 1000} with DA-PPO as a line; and beyond the paper "
            "(extra) the receding-horizon optimizer and the demand bound on figures 4-6, a "
            "table of every planner (sum-rate with 95 % CI, compute per decision) and a "
            "generalisation grid (M, K, UE speed) "
            "without re-training; (scale) a table at M = 20, K = 1000. Each experiment is a "
            "resumable sweep of the comparison "
            "harness in DIR/sweeps/<name> (common random numbers); figures and their CSVs go "
            "to DIR/figures, and DIR/results.md describes them with the commands and seeds. "
            "The default sizes are the paper's (50 runs, 1000 slots) and take hours; --quick "
            "is a smoke test of a few minutes. An estimate is printed first (--estimate: "
            "print it and stop).",
            width=79,
        ),
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes: 2 runs x 60 slots, tiny grid")
    _preset_argument(p)
    p.add_argument(
        "--out",
        type=_path,
        default="results/reproduce",
        metavar="DIR",
        help="output directory, also the resume state (default results/reproduce)",
    )
    _size_arguments(p, fig4=True)
    p.add_argument(
        "--figures",
        default="3,4,5,6,extra,scale",
        metavar="LIST",
        help="comma-separated subset of 3,4,5,6,extra,scale (the paper's figure numbers, "
        "then the tables beyond it; default all)",
    )
    p.add_argument(
        "--da-metrics",
        type=_path,
        metavar="CSV",
        help="DA-PPO training metrics.csv (default: shipped)",
    )
    p.add_argument(
        "--sa-metrics",
        type=_path,
        metavar="CSV",
        help="SA-PPO training metrics.csv (default: shipped)",
    )
    p.add_argument(
        "--da-policy",
        metavar="POLICY",
        help="DA-PPO policy string drawn (default da-ppo; e.g. "
        "da-ppo:checkpoint=runs/da-ppo-seed0/policy.pt)",
    )
    p.add_argument("--sa-policy", metavar="POLICY", help="SA-PPO policy string (default sa-ppo)")
    p.add_argument(
        "--rh-policy", metavar="POLICY", help="receding-horizon policy string (receding-horizon)"
    )
    p.add_argument(
        "--scale-rh-policy",
        metavar="POLICY",
        help="receding-horizon policy string of the table at scale (its options for M = 20, "
        "K = 1000)",
    )
    p.add_argument(
        "--extra-policies",
        metavar="LIST",
        help="more policy strings for the table of every planner and the grid (e.g. "
        "da-ppo-realistic)",
    )
    p.add_argument(
        "--paper-policies",
        metavar="LIST",
        help="the paper-faithful agents in the table beside the shipped ones (default "
        "da-ppo-paper:greedy=false,da-ppo-paper,sa-ppo-paper:greedy=false,sa-ppo-paper; "
        "'none': leave them out)",
    )
    p.add_argument(
        "--estimate", action="store_true", help="print the plan and estimate, run nothing"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_reproduce)


def _size_changes(args: argparse.Namespace, base) -> dict:
    """Settings changes of :func:`_size_arguments`: the options given, and the figure 4 and
    grid sizes capped by --runs and --steps where not given."""
    changes: dict = {"seed": args.seed, "jobs": args.jobs}
    for name in ("runs", "steps", "fig4_steps", "grid_runs", "grid_steps"):
        if getattr(args, name, None) is not None:
            changes[name] = getattr(args, name)
    runs, steps = changes.get("runs", base.runs), changes.get("steps", base.steps)
    changes.setdefault("fig4_steps", min(base.fig4_steps, steps))
    changes.setdefault("grid_runs", min(base.grid_runs, runs))
    changes.setdefault("grid_steps", min(base.grid_steps, steps))
    for name in ("grid_maps", "grid_ues", "grid_speeds"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    return changes


def _reproduce_settings(args: argparse.Namespace):
    from evaluation.reproduce import Settings, parse_figures, quick_settings

    base = quick_settings() if args.quick else Settings()
    changes = _size_changes(args, base)
    try:
        changes["figures"] = parse_figures(args.figures)
    except ValueError as err:
        raise _UsageError(f"--figures: {err}") from None
    policies = ("da_policy", "sa_policy", "rh_policy", "scale_rh_policy")
    for name in (*policies, "da_metrics", "sa_metrics"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.preset is not None:
        _preset_config(args.preset)  # an unknown name: the message every command gives
        changes["preset"] = args.preset
    from evaluation.policies import PolicyError, split_policy_list

    for flag, name, none_allowed in (
        ("--extra-policies", "extra_policies", False),
        ("--paper-policies", "paper_policies", True),
    ):
        text = getattr(args, name)
        if text is None:
            continue
        try:
            none = none_allowed and text.strip().lower() == "none"
            changes[name] = () if none else tuple(split_policy_list(text))
        except PolicyError as err:
            raise _UsageError(f"{flag}: {err}") from None
    try:
        return base.replace(**changes)
    except ValueError as err:
        raise _UsageError(" ".join(str(err).split())) from None


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from evaluation import reproduce as rep

    settings = _reproduce_settings(args)
    try:
        rep.check(settings)
        if args.estimate:
            experiments = rep.plan(settings)
            est = rep.estimate(experiments, args.out, settings.jobs)
            for exp in experiments:
                cpu = est["per_experiment_cpu_s"][exp.name]
                print(
                    f"{exp.name:<22} {len(exp.policies):>2} planners x {exp.runs} runs x "
                    f"{exp.steps} slots: {format_duration(cpu)} of CPU to go"
                )
            print(
                f"{est['runs_pending']} of {est['runs_total']} runs to compute: about "
                f"{format_duration(est['cpu_s'])} of CPU, {format_duration(est['wall_s'])} wall "
                f"with {est['parallel']} at once"
            )
            return 0
        result = rep.reproduce(settings, args.out, progress=not args.no_progress)
    except ValueError as err:  # a PolicyError too
        raise _UsageError(" ".join(str(err).split())) from None
    except OSError as err:
        raise _UsageError(f"cannot write {args.out}: {err.strerror or err}") from None
    except KeyboardInterrupt:
        print(
            f"mapopt: interrupted; finished runs are kept in {args.out}/sweeps: "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    print(
        f"reproduced figures {','.join(settings.figures)} in "
        f"{result.wall_s.get('total', 0.0):.0f} s: {result.files['results_md']}"
    )
    return 0


# -- mapopt robustness ---------------------------------------------------------------------


def _add_robustness_parser(sub) -> None:
    from evaluation.robustness import RETRAINED_POLICY

    p = sub.add_parser(
        "robustness",
        help="the planner table and generalisation grid under the paper's and the realistic "
        "model: rankings, flips and the paper's claims",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=textwrap.fill(
            "Run the extra part of mapopt reproduce (the table of every planner on the long "
            "moving experiment and the generalisation grid) under both presets, paper and "
            "realistic, with the same seed and sizes (resumable, in DIR/paper and "
            "DIR/realistic; --paper-dir reuses the sweeps of an existing paper reproduction), "
            "the realistic side also with DA-PPO retrained on that model when its checkpoint "
            "is shipped. Then compare them on paired per-deployment differences: both "
            "rankings, the orderings that flip (95 % intervals of opposite signs under the "
            "two presets), the claims of the paper's Section IV with a verdict each, and the "
            "grid's DA-PPO / centralized ratios. Writes DIR/robustness.md, "
            "DIR/robustness.json and DIR/figures/robustness_*.png (--doc: also "
            "docs/robustness.md and docs/figures). The default sizes are the paper's and "
            "take hours; --quick is a smoke test of a few minutes.",
            width=79,
        ),
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes: 2 runs x 60 slots, tiny grid")
    p.add_argument(
        "--out",
        type=_path,
        default="results/robustness",
        metavar="DIR",
        help="output directory, also the resume state (default results/robustness)",
    )
    p.add_argument(
        "--paper-dir",
        type=_path,
        metavar="DIR",
        help="an existing mapopt reproduce output (paper preset, same sizes) whose sweeps the "
        "paper side reuses",
    )
    _size_arguments(p, fig4=False)
    p.add_argument(
        "--retrained",
        metavar="POLICY",
        default=RETRAINED_POLICY,
        help=f"DA-PPO retrained on the realistic model (default {RETRAINED_POLICY}; e.g. "
        "da-ppo:checkpoint=runs/da-ppo-seed0/policy.pt,greedy=false); left out, and the "
        "report says so, when it cannot be loaded",
    )
    p.add_argument(
        "--doc", action="store_true", help="also write docs/robustness.md and docs/figures"
    )
    p.add_argument(
        "--estimate", action="store_true", help="print the plan and estimate, run nothing"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_robustness)


def _robustness_settings(args: argparse.Namespace):
    from evaluation.reproduce import Settings, quick_settings
    from evaluation.robustness import RobustnessSettings

    base = quick_settings() if args.quick else Settings()
    try:
        base = base.replace(**_size_changes(args, base))
        return RobustnessSettings(base=base, paper_dir=args.paper_dir, retrained=args.retrained)
    except ValueError as err:  # a PolicyError too
        raise _UsageError(" ".join(str(err).split())) from None


def _cmd_robustness(args: argparse.Namespace) -> int:
    from evaluation import reproduce as rep
    from evaluation import robustness as rob

    rs = _robustness_settings(args)
    try:
        rob.check_paper_dir(rs)
        why = rob.retrained_status(rs)
        for preset in rob.SIDES:
            rep.check(rob.side_settings(rs, preset, why is None))
        if args.estimate:
            estimates = rob.estimate(rs, args.out)
            dirs = rob.side_dirs(rs, args.out)
            for preset in rob.SIDES:
                s = rob.side_settings(rs, preset, why is None)
                est = estimates[preset]
                print(f"{preset} preset ({dirs[preset]}):")
                for exp in rep.plan(s):
                    cpu = est["per_experiment_cpu_s"][exp.name]
                    print(
                        f"  {exp.name:<22} {len(exp.policies):>2} planners x {exp.runs} runs x "
                        f"{exp.steps} slots: {format_duration(cpu)} of CPU to go"
                    )
            if why is not None:
                print(f"retrained DA-PPO pending: {why}")
            pending = sum(e["runs_pending"] for e in estimates.values())
            total = sum(e["runs_total"] for e in estimates.values())
            cpu = sum(e["cpu_s"] for e in estimates.values())
            wall = sum(e["wall_s"] for e in estimates.values())
            parallel = estimates["paper"]["parallel"]
            print(
                f"{pending} of {total} runs to compute: about {format_duration(cpu)} of CPU, "
                f"{format_duration(wall)} wall with {parallel} at once"
            )
            return 0
        doc = rob.DOCS_DIR if args.doc else None
        result = rob.robustness(rs, args.out, doc_dir=doc, progress=not args.no_progress)
    except ValueError as err:  # a PolicyError too
        raise _UsageError(" ".join(str(err).split())) from None
    except OSError as err:
        raise _UsageError(f"cannot write {args.out}: {err.strerror or err}") from None
    except KeyboardInterrupt:
        print(
            f"mapopt: interrupted; finished runs are kept in {args.out}: "
            "run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    where = result.files["robustness_md"]
    also = (
        f" and {result.files['doc_robustness_md']}" if "doc_robustness_md" in result.files else ""
    )
    print(f"robustness in {result.wall_s.get('total', 0.0):.0f} s: {where}{also}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mapopt", description="Multi-MAP trajectory planning: the mapopt tools.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser(
        "simulate",
        help="one seeded episode with MAPs hovering at their start positions",
        description="Run one seeded episode of the scenario with every MAP hovering at its "
        "random start position and print the time-averaged sum-rate R (problem P1).",
    )
    _scenario_arguments(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_simulate)
    _add_compare_parser(sub)
    _add_snapshot_parser(sub)
    _add_train_parser(sub)
    _add_reproduce_parser(sub)
    _add_robustness_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The ``mapopt`` command: its exit status (0 done, 2 bad input, 130 interrupted).

    A bare ``mapopt`` prints the commands and exits with 2 (nothing was asked). A reader
    that closes the pipe early (``mapopt compare | head -1``) ends the command quietly
    with the status of a shell's broken pipe, 141.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser()
        if not argv:
            parser.print_help(sys.stderr)
            return 2
        args = parser.parse_args(argv)
        rc = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below
        return rc
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except _UsageError as err:
        print(f"mapopt: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mapopt: interrupted", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null, so that the interpreter's own final
    flush at exit cannot fail (and print a traceback) again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no real stdout (captured by a test): nothing to flush
        pass


if __name__ == "__main__":
    sys.exit(main())
