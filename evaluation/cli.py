"""The ``mapopt`` command line: options derived from the config dataclasses (type, check,
default) and ``studies/cli.toml``; bad input ends with exit status 2 and one line on stderr,
never a traceback."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import difflib
import functools
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from evaluation.policies import parse_value, split_policy_list
from evaluation.store import dumps_json
from mapopt import ScenarioConfig
from mapopt.city import scenario_city
from mapopt.config import PRESETS
from mapopt.energy import VERTICAL_MODELS, RotaryWingConfig
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS
from mapopt.validation import AnyOf, Boolean, Constraint, Integer, Options, Real, Vector, validate

LARGE_SWEEP_S = 60.0  # a sweep estimated to take longer (wall) prints its estimate first,
LARGE_SWEEP_BYTES = 2 * 2**30  # and so does one estimated to need more memory than this
_CLI = tomllib.loads((Path(__file__).parent / "studies" / "cli.toml").read_text())
_FLAGS, _FIELDS, _TEXT = _CLI["flags"], _CLI["fields"], _CLI["text"]
_CHECKS = {
    "positive": Integer(1),
    "count": Integer(0),
    "seed": Integer(0),
    "jobs": AnyOf(Integer(1), Options((-1,))),
}
_CHECKS |= {
    "positive_real": Real(0, 86_400, closed="right"),
    "presets": PRESETS,
    "vertical_models": VERTICAL_MODELS,
}  # cli.toml's checks by name
_UE_KEYS = ("x", "y", "z", "demand_bps")


def _in_gbps(out: dict) -> dict:
    """``out`` and each ``*_mbps`` value also as ``*_gbps``: the JSON keeps Mbps, the text
    shows sum-rates and demands in Gbps (one unit per quantity, as the compare table)."""
    gbps = {k[: -len("_mbps")] + "_gbps": x * BPS_PER_MBPS / BPS_PER_GBPS
            for k, x in out.items() if k.endswith("_mbps") and x is not None}  # fmt: skip
    return out | gbps


def _did_you_mean(word: str, choices: Sequence[str]) -> str:
    """``; did you mean 'x'?`` for the closest of ``choices``, or ''."""
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line through main's handler, no usage dump
        choice = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
        if choice:  # a command or a --scenario, --preset ... value
            message += _did_you_mean(choice.group(1), re.findall(r"'([^']*)'", choice.group(2)))
        raise ValueError(message)


def _number(text: str, cast: type) -> int | float:
    """``cast`` (int or float) of plain ASCII decimal text, read as policy options are."""
    value, digits = parse_value(text), text[text[:1] in ("+", "-") :]
    if isinstance(value, str) and digits.isascii() and digits.isdigit():
        raise ValueError(f"{text[:20]!r}... has too many digits")
    if isinstance(value, bool) or not isinstance(value, int if cast is int else int | float):
        raise ValueError(f"{text!r} is not {'an integer' if cast is int else 'a number'}")
    return int(value) if cast is int else float(text)


def _reader(default: object, check: object, name: str, path: bool = False):
    """An argparse ``type`` reading the text as the field's kind (plain decimal numbers; a
    tuple as "a,b,c" or "none"; text not empty), then checked by the constraint ``check``."""
    c = getattr(check, "inner", check)  # an Optional's
    many = isinstance(c, Vector) or isinstance(default, tuple)
    item = getattr(c, "item", None) if many else c
    kinds = [k for cls, k in ((Integer, int), (Real, float)) if isinstance(item, cls)]
    kind = kinds[0] if kinds else type((default or ("",))[0] if many else default or "")

    def read(text: str):
        try:
            if many:
                items = [] if text.strip().lower() == "none" else split_policy_list(text)
                value = tuple(it if kind is str else _number(it, kind) for it in items)
            elif kind in (int, float):
                value = _number(text, kind)
            elif not text:
                raise ValueError(
                    "an empty " + ("path names no file or directory" * path or "value")
                )
            else:
                value = text
            return validate(name, value, check) if isinstance(check, Constraint) else value
        except ValueError as err:
            raise argparse.ArgumentTypeError(" ".join(str(err).split())) from None

    return read


def _add(p: argparse.ArgumentParser, command: str, base: object = None, fields=()) -> None:
    """``command``'s options of ``studies/cli.toml``, then one option per dotted field of ``base``
    with its type, check and default (not given: None, the config keeps its own)."""
    for o in (o for o in _CLI["option"] if command in o["commands"].split()):
        flag, default, check, text = o["flag"], o.get("default"), o.get("check"), o["help"]
        check = tuple(check) if isinstance(check, list) else _CHECKS.get(check, check)
        kw: dict = {"choices": check} if isinstance(check, tuple) else {}
        if default is False:
            kw["action"] = "store_true"
        elif not kw:
            kw["type"] = _reader(default, check, flag.lstrip("-"), path=check == "path")
        kw |= {"nargs": o["nargs"]} if "nargs" in o else {}
        p.add_argument(flag, default=default, help=text, **kw)
    for name in fields:
        *parents, last = name.split(".")
        owner = functools.reduce(getattr, parents, base)
        default, c = getattr(owner, last), type(owner)._parameter_constraints[last]
        inner, flag = getattr(c, "inner", c), _FLAGS.get(name, last).replace("_", "-")
        if isinstance(inner, Boolean):
            kw = {"action": "store_const", "const": not default}
        elif isinstance(inner, Options):
            kw = {"choices": inner.options}
        else:
            kw = {
                "type": _reader(default, c, name, "path" in c.describe()),
                "metavar": flag.upper(),
            }
        shown = f"= {not default}" if "action" in kw else f"(default {default})"
        p.add_argument(f"--{flag}", dest=name, help=f"{type(owner).__name__}.{last} {shown}", **kw)
    p.set_defaults(fields=list(fields))


def _given(args: argparse.Namespace) -> dict:
    return {k: getattr(args, k) for k in args.fields if getattr(args, k) is not None}


def _setting(text: str) -> tuple[str, object]:
    """``--set KEY=VALUE``: a ScenarioConfig field by its dotted name and a value read as
    policy options are (a comma makes a tuple); both checked when the config is built."""
    key, sep, value = text.partition("=")
    if not sep or not key or key != key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. mbs.height_m=30)")
    parts = value.split(",")
    return key, tuple(map(parse_value, parts)) if len(parts) > 1 else parse_value(value)


def _scenario_options(p: argparse.ArgumentParser, command: str) -> None:
    _add(p, command, ScenarioConfig(), _FIELDS["network"][: 3 if command == "snapshot" else 5])
    p.add_argument("--set", type=_setting, action="append", default=[], metavar="KEY=VALUE",
                   help="any ScenarioConfig field by dotted name, last (repeatable)")  # fmt: skip


def _field_names(config: object, prefix: str = "") -> list[str]:
    """Every dotted field name of a config dataclass (``mbs.height_m``, ...)."""
    names = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        names.append(prefix + f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            names += _field_names(value, f"{prefix}{f.name}.")
    return names


def _config_from(args: argparse.Namespace) -> ScenarioConfig:
    """The preset's config with the options given (``--set`` last) and, for simulate and
    compare, ``--steps`` and ``--scenario`` (which always sets the mobility model)."""
    changes = {**_given(args), **dict(args.set)}
    if getattr(args, "scenario", None):
        model = "group_random_waypoint" if args.scenario == "moving" else "static"
        changes = {"episode_length_slots": args.steps, "mobility.model": model, **changes}
    try:
        return ScenarioConfig.preset(args.preset).replace(**changes)
    except ValueError as err:  # the config's message, and the closest name of a misspelt field
        known = _field_names(ScenarioConfig())
        bad = next((k.rpartition(".") for k, _ in args.set if k not in known), None)
        if bad is None:
            raise
        section, dot, field = bad
        alike = [n.rpartition(".")[2] for n in known if n.rpartition(".")[0] == section]
        close = difflib.get_close_matches(field, alike, n=1)  # a field of the same section
        hint = f"; did you mean {section + dot + close[0]!r}?" if close else ""
        raise ValueError(f"{err}{hint}") from None


def simulate(config: ScenarioConfig, steps: int, seed: int) -> dict[str, float | None]:
    """One seeded episode with every MAP hovering at its start (served fraction None when
    nothing was demanded)."""
    from baselines.simple import HoverPlanner  # baselines imports the optimizers: only here
    from mapopt.planning import rollout

    run = rollout(HoverPlanner(), config, seed, steps)
    rate, demand = np.asarray(run.sum_rate_bps), np.asarray(run.total_demand_bps)
    return {
        "sum_rate_mbps": float(np.mean(rate)) / BPS_PER_MBPS,
        "total_demand_mbps": float(np.mean(demand)) / BPS_PER_MBPS,
        "served_fraction": float(np.sum(rate) / np.sum(demand)) if np.sum(demand) > 0 else None,
        "map_coverage": float(np.mean(run.coverage)),
        **{"steps": steps, "seed": seed},
    }


def _check_size(
    cfg, policies: list[str], runs: int, steps: int, jobs: int, backend: str, bound_slots: int = 0
) -> None:
    """Refuse a sweep that does not fit in memory; print the estimate of a large one."""
    from evaluation.harness import check_fits, estimate_sweep, fitting_jobs

    jobs = fitting_jobs(cfg, policies, runs, steps, jobs, backend, bound_slots)
    est = estimate_sweep(cfg, policies, runs, steps, jobs, backend, bound_slots)
    check_fits(est)
    if est.wall_s > LARGE_SWEEP_S or est.memory_bytes > LARGE_SWEEP_BYTES:
        print(f"mapopt: estimate: {est.describe()}", file=sys.stderr, flush=True)


def _cmd_simulate(args: argparse.Namespace) -> int:
    cfg = _config_from(args)
    _check_size(cfg, ["hover"], 1, args.steps, 1, "local")
    r = {**simulate(cfg, args.steps, args.seed), "preset": args.preset}
    served = "n/a" if r["served_fraction"] is None else f"{r['served_fraction']:.3f}"
    shown = {"M": cfg.n_maps, "K": cfg.n_ues, "scenario": args.scenario, "served": served}
    print(dumps_json(r) if args.json else _TEXT["simulate"].format(**_in_gbps(r), **shown))
    return 0


def default_compare_out(cfg: ScenarioConfig, seed: int, steps: int, policies: list[str]) -> str:
    """``results/compare-HASH``, HASH of what makes the sweep's runs: another compare never
    shares the directory, the same one resumes it."""
    import hashlib

    from evaluation.store import sweep_fingerprint

    if not isinstance(cfg, ScenarioConfig):
        raise TypeError(f"cfg={cfg!r:.80} is invalid: must be a ScenarioConfig")
    if not isinstance(policies, list | tuple) or not all(isinstance(p, str) for p in policies):
        raise TypeError(f"policies={policies!r:.80} is invalid: must be a list or tuple of str")
    key = sweep_fingerprint(cfg, seed, steps) + "\n" + "\n".join(policies)
    return f"results/compare-{hashlib.sha1(key.encode()).hexdigest()[:8]}"


def _compare_options(p: argparse.ArgumentParser, command: str) -> None:
    from evaluation import policies as pol
    from evaluation.harness import TABLE_HELP

    about = {**dict.fromkeys(pol.REGISTRY, "plug-in (entry point)"), **pol.DESCRIPTIONS}
    names = "\n".join(f"  {name:<18} {about.get(name, '')}".rstrip() for name in pol.REGISTRY)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    text = {"names": names, "columns": TABLE_HELP, "defaults": ",".join(pol.DEFAULT_POLICIES)}
    p.epilog = _TEXT["compare_help"].format(**text)
    _scenario_options(p, command)


def _load() -> float | None:
    try:
        return os.getloadavg()[0]
    except (OSError, AttributeError):  # the system does not tell
        return None


def _warn_entry_points() -> None:
    """One line on stderr per refused entry point of group mapopt.planners."""
    from evaluation.policies import entry_point_problems

    for line in entry_point_problems():
        print(f"mapopt: warning: {line}", file=sys.stderr)


def _cmd_policies(args: argparse.Namespace) -> int:
    from evaluation.policies import describe_policies

    _warn_entry_points()
    found = describe_policies(args.policy or None)
    if args.json:
        print(dumps_json(found, indent=2))
        return 0
    for policy in found:
        print(_TEXT["policies_error" if policy["error"] else "policies"].format(**policy))
        if policy["error"]:
            continue
        if not policy["options"]:
            print(_TEXT["policies_none"])
        for o in policy["options"]:
            name = o["name"] + "".join(f" (or {a})" for a in o["aliases"])
            default = repr(o["default"]) if isinstance(o["default"], str) else o["default"]
            default = f"{default}"[:40] + "..." * (len(f"{default}") > 40)
            allowed = f" ({o['allowed']})" if o["allowed"] else ""
            text = {**o, "name": name, "default": default, "allowed": allowed}
            print(_TEXT["policies_option"].format(**text, type_=o["type"] or "any").rstrip(": "))
    print(_TEXT["policies_end"])
    return 0


def _policies_options(p: argparse.ArgumentParser, command: str) -> None:
    _add(p, command)


def _cmd_compare(args: argparse.Namespace) -> int:
    from evaluation.harness import cores, run_sweep
    from evaluation.policies import DEFAULT_POLICIES, available, parse_policies

    _warn_entry_points()
    if args.address is not None and args.backend != "ray":
        raise ValueError("--address needs --backend ray")
    cfg, energy = _config_from(args), RotaryWingConfig(vertical_model=args.energy_vertical_model)
    if args.policies is None:
        status = available(DEFAULT_POLICIES)
        policies = [p for p, why in status.items() if why is None]
        if skipped := [p for p, why in status.items() if why is not None]:
            print(f"mapopt: skipping unavailable policies: {', '.join(skipped)}", file=sys.stderr)
    else:
        specs = parse_policies(args.policies)
        for spec in specs:  # values by their declared type, before the estimate reads them
            spec.check_options()
        policies = [s.text for s in specs]
    if args.backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("--backend ray needs the ray package (pip install ray)")
    args.out = args.out or default_compare_out(cfg, args.seed, args.steps, policies)
    _check_size(cfg, policies, args.runs, args.steps, args.jobs, args.backend, args.bound_slots)
    args.kept, before = args.out, _load()
    keys = ("runs", "steps", "seed", "backend", "jobs", "address", "reference", "bound_slots")
    sweep = {k: getattr(args, k) for k in keys} | {"bound_runs": args.bound_runs or None}
    opts = {"progress": not args.no_progress, "plots": not args.no_plots, "preset": args.preset}
    summary = run_sweep(cfg, policies, out_dir=args.out, energy_model=energy, **sweep, **opts)
    if args.json:
        print(dumps_json(summary.to_dict(), indent=2))
        return 0
    after, where = _load(), "as Ray tasks" if args.backend == "ray" else "in loky worker processes"
    load = (
        "n/a" if None in (before, after) else f"{before:.2f} at the start, {after:.2f} at the end"
    )
    jobs = "-1 (all cores)" if args.jobs == -1 else args.jobs
    where = "in this process" if args.jobs == 1 else where
    text = {**vars(args), "M": cfg.n_maps, "K": cfg.n_ues, "table": summary.table(), "load": load}
    text |= {"vertical_model": energy.vertical_model, "jobs": jobs, "where": where}
    print(_TEXT["compare"].format(**text, cores=cores()))
    if worst := {p: s.violations for p, s in summary.policies.items() if s.violations}:
        print(f"warning: constraint violations (moves the env changed): {worst}")
    print(f"outputs: {', '.join(str(p) for p in summary.files.values())}")
    return 0


def _ue_number(value: object, where: str, text: bool) -> float:
    """A finite number: plain decimal text (CSV; blanks around it allowed) or a JSON number."""
    if text:
        value = str(value).strip(" \t")
        if isinstance(parse_value(value), bool | str | None) or not math.isfinite(float(value)):
            raise ValueError(f"{where}: {value!r} is not a finite plain decimal number (digits "
                             "0-9, optional sign, point and exponent)")  # fmt: skip
        return float(value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "a string, not" if isinstance(value, str) else "not"
        raise ValueError(f"{where}: {value!r} is {kind} a JSON number")
    try:
        if math.isfinite(float(value)):
            return float(value)
    except OverflowError:  # an integer beyond the float range
        value = f"{str(value)[:20]}..."
    raise ValueError(f"{where}: {value!s} is not a finite number")


def _read_ues(path: str, area_m: float | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`read_ue_file`; with ``area_m``, a UE outside [0, W] x [0, W] is refused."""
    try:
        text = sys.stdin.read() if path == "-" else Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, "strerror", None) or "not a UTF-8 text file"
        raise ValueError(f"cannot read {path}: {why}") from None
    name, is_csv = "<stdin>" if path == "-" else path, not path.lower().endswith(".json")
    if is_csv := is_csv and text.lstrip()[:1] not in ("[", "{"):
        rows = enumerate(csv.reader(text.splitlines()), 1)
        lines = [(i, r) for i, r in rows if "".join(r).strip()]
        if not lines:
            raise ValueError(f"{name}: empty file (expected a header x,y[,z][,demand_bps])")
        cols = [c.strip().lower() for c in lines[0][1]]
        if set(cols) - set(_UE_KEYS) or not {"x", "y"} <= set(cols) or len(set(cols)) < len(cols):
            raise ValueError(f"{name} line {lines[0][0]}: header {','.join(cols)!r} is not "
                             "x,y[,z][,demand_bps]")  # fmt: skip
        if len(lines) == 1:
            raise ValueError(f"{name}: no UE rows after the header")
        for i, r in (row for row in lines[1:] if len(row[1]) != len(cols)):
            raise ValueError(f"{name} line {i}: {len(r)} fields, expected {len(cols)}")
        rows = [(f"{name} line {i}", dict(zip(cols, r, strict=True))) for i, r in lines[1:]]
    else:
        try:
            data = json.loads(text)
        except ValueError as err:
            raise ValueError(f"{name}: not valid JSON ({err})") from None
        data = data["ues"] if isinstance(data, dict) and "ues" in data else data
        if not isinstance(data, list) or not data:
            raise ValueError(f"{name}: expected a non-empty list of [x, y(, z)] or objects")
        rows = [(f"{name} item {i}", dict(zip("xyz", it, strict=False)) if isinstance(it, list) and
                 len(it) in (2, 3) else it) for i, it in enumerate(data)]  # fmt: skip
    ues = []
    for where, item in rows:
        if not isinstance(item, dict):
            raise ValueError(f"{where}: expected [x, y], [x, y, z] or an object")
        if set(item) - set(_UE_KEYS) or not {"x", "y"} <= set(item):
            raise ValueError(f"{where}: keys must be x, y[, z][, demand_bps]")
        at = f"{where}, column " if is_csv else ""
        ues.append({k: _ue_number(v, at + k if at else where, is_csv) for k, v in item.items()})
        if ues[-1].get("demand_bps", 0) < 0:
            raise ValueError(f"{where}: demand_bps {ues[-1]['demand_bps']:g} is negative (must "
                             "be >= 0 bit/s)")  # fmt: skip
    for key in ("z", "demand_bps"):
        if len({key in ue for ue in ues}) > 1:
            raise ValueError(f"{name}: give {key} for every UE or for none")
    xyz, w = np.array([[ue[k] for k in "xyz" if k in ue] for ue in ues]), area_m
    out = [] if w is None else np.flatnonzero(np.any((xyz[:, :2] < 0) | (xyz[:, :2] > w), axis=1))
    if len(out):  # refused, naming its line, rather than moved or quietly placed
        (x, y), more = xyz[out[0], :2], f" (and {len(out) - 1} more)" * (len(out) > 1)
        raise ValueError(f"{rows[out[0]][0]}: UE at x={x:g}, y={y:g} is outside the area "
                         f"[0, {w:g}] m x [0, {w:g}] m{more}; give --area-m or move the "
                         "UE")  # fmt: skip
    return xyz, np.array([ue["demand_bps"] for ue in ues]) if "demand_bps" in ues[0] else None


def read_ue_file(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    """UE positions (K, 2 or 3) and demands (K,) or None from a CSV or JSON file ('-': stdin).

    CSV: a header ``x,y[,z][,demand_bps]`` and plain decimal fields; JSON: a list of ``[x, y]``,
    ``[x, y, z]`` or objects with those keys, JSON numbers. A bad file raises ``ValueError``
    naming it, the line (CSV) or item (JSON) and the column."""
    if not isinstance(path, str | os.PathLike):
        raise TypeError(f"path={path!r:.80} is invalid: must be a file path (str) or '-'")
    try:
        return _read_ues(os.fspath(path))
    except ValueError as err:
        raise ValueError(f"path={os.fspath(path)!r} is invalid: {err}") from None


def _cmd_snapshot(args: argparse.Namespace) -> int:
    from baselines.snapshot import solve_snapshot

    cfg = _config_from(args)
    ues, demand = _read_ues(args.file, cfg.area_size_m)
    demand = np.full(len(ues), cfg.traffic.demand_mean_bps) if demand is None else demand
    if args.map_aware and scenario_city(cfg) is None:
        raise ValueError("--map-aware needs a city: --preset city, or --set city.model=...")
    pos, res = solve_snapshot(ues, demand, cfg, n_maps=cfg.n_maps, method=args.method,
                              seed=args.seed, map_aware=args.map_aware)  # fmt: skip
    serving, total, rate = np.asarray(res.serving), float(np.sum(demand)), float(res.sum_rate_bps)
    out = {"method": args.method, "map_aware": args.map_aware, "preset": args.preset,
           "n_maps": len(pos), "n_ues": len(ues),
           "map_positions_m": pos.tolist(), "sum_rate_mbps": rate / BPS_PER_MBPS,
           "total_demand_mbps": total / BPS_PER_MBPS,
           "served_fraction": rate / total if total > 0 else None,
           "ues_per_map": [int(np.sum(serving == i)) for i in range(len(pos))],
           "ues_on_mbs": int(np.sum(serving < 0))}  # fmt: skip
    if args.bound:
        from baselines.bound import bound_snapshot

        b = bound_snapshot(ues, demand, cfg.n_maps, cfg, start_m=pos, seed=args.seed,
                           time_budget_s=args.bound_time)  # fmt: skip
        out |= {"bound_mbps": b.bound_bps / BPS_PER_MBPS, "bound_gap": b.gap,
                "bound_best_mbps": b.best_sum_rate_bps / BPS_PER_MBPS, "bound_proven": b.proven,
                "solution_gap": b.bound_bps / rate - 1 if rate > 0 else math.inf,
                "bound_cells": b.cells, "bound_iterations": b.iterations,
                "bound_s": b.elapsed_s}  # fmt: skip
    if args.json:
        print(dumps_json(out))
        return 0
    print(_TEXT["snapshot"].format(**out, aware=", map-aware" if args.map_aware else ""))
    shown = _in_gbps(out)
    for i, ((x, y, z), ues) in enumerate(zip(pos, out["ues_per_map"], strict=True)):
        print(_TEXT["snapshot_map"].format(i=i, x=x, y=y, z=z, ues=ues))
    served = "n/a" if out["served_fraction"] is None else f"{out['served_fraction']:.3f}"
    print(_TEXT["snapshot_end"].format(**shown, served=served))
    if args.bound:
        proven = "proven" if out["bound_proven"] else "not proven within the time budget"
        print(_TEXT["snapshot_bound"].format(**shown, proven=proven))
    return 0


def _resumed_preset(given: str | None, cfg) -> str | None:
    """A resumed run's preset as --preset must name it: its checkpoint's, or (older ones)
    ``given`` if the run's scenario is that preset's with the run's slots."""
    if cfg.scenario_preset is not None or given is None:
        return cfg.scenario_preset
    slots = cfg.scenario.episode_length_slots
    same = ScenarioConfig.preset(given).replace(episode_length_slots=slots) == cfg.scenario
    return given if same else None


def _train_config_from(args: argparse.Namespace):
    """The TrainConfig of ``mapopt train``: a fresh run, or one resumed from a checkpoint."""
    from learned.model import ModelConfig
    from learned.ppo import PPOConfig
    from learned.train import RESUMABLE, TrainConfig, resume_config

    given = _given(args)
    if "resume_from" in given:  # only the resumable may change; the others may repeat the saved
        changes = {k: v for k, v in given.items() if k in RESUMABLE}
        try:
            progress = not args.no_progress
            cfg = resume_config(given["resume_from"], threads=1, progress=progress, **changes)
        except (OSError, ValueError) as err:
            raise ValueError(f"--resume: {err}") from None
        saved = {"out_dir": None, "clip_reading": None, "resume_from": given["resume_from"]}
        saved["scenario_preset"] = _resumed_preset(given.get("scenario_preset"), cfg)
        for name, value in {**given, "clip_reading": args.clip_reading}.items():
            kept = saved[name] if name in saved else functools.reduce(getattr, name.split("."), cfg)
            if value is not None and name not in RESUMABLE and value != kept:
                flag = _FLAGS.get(name, name.split(".")[-1]).replace("_", "-")
                raise ValueError(f"--{flag} cannot be set when resuming (the run keeps the "
                                 "checkpoint's settings and directory)")  # fmt: skip
        return cfg
    if "algo" not in given:
        raise ValueError("--algo is required (or give --resume CKPT)")
    if "rollout_workers" in given and given.get("backend") != "ray":
        raise ValueError("--workers needs --backend ray")
    part = {p: {k.split(".", 1)[1]: given.pop(k) for k in list(given) if k.startswith(p + ".")}
            for p in ("ppo", "model", "scenario")}  # fmt: skip
    preset, clip = given.pop("scenario_preset", "paper"), args.clip_reading
    ppo = PPOConfig.reading(clip, **part["ppo"]) if clip else PPOConfig(**part["ppo"])
    scenario = ScenarioConfig.preset(preset).replace(**part["scenario"])
    model = ModelConfig.for_algorithm(given["algo"], **part["model"])
    return TrainConfig(**given, scenario=scenario, scenario_preset=preset, ppo=ppo, model=model,
                       progress=not args.no_progress)  # fmt: skip


def _cmd_train(args: argparse.Namespace) -> int:
    from learned.train import train

    cfg = _train_config_from(args)
    r = train(cfg)
    metrics = ("reward_mean", "sum_rate_mbps", "coverage")
    m = {k: float(r.final_metrics.get(k, math.nan)) for k in metrics}
    out = {"algo": cfg.algo, "preset": cfg.scenario_preset, "run_dir": str(r.run_dir)}
    out |= {"metrics": str(r.metrics_path), "checkpoint": str(r.checkpoint_path)}
    out |= {"policy": str(r.policy_path), "updates": r.updates_done, "runs": r.runs_done}
    out |= {"agent_steps": r.agent_steps, "wall_s": round(r.wall_s, 1)}
    out["interrupted"] = r.interrupted
    if args.json:  # strict JSON: a metric that does not exist yet is null
        print(dumps_json({**out, **{k: x if math.isfinite(x) else None for k, x in m.items()}}))
    else:
        done = "stopped after" if r.interrupted else "trained"
        print(_TEXT["train"].format(**_in_gbps({**out, **m, "wall_s": r.wall_s, "done": done})))
    if r.interrupted:
        print(f"mapopt: interrupted; resume with --resume {r.checkpoint_path}", file=sys.stderr)
    return 130 if r.interrupted else 0


def _train_options(p: argparse.ArgumentParser, command: str) -> None:
    from learned.train import TrainConfig

    skip = _FIELDS["train_skip"]
    fields = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in skip]
    names = [f for f in fields if "sha256" not in f] + _FIELDS["train_nested"]
    _add(p, command, TrainConfig(), names)


def _study_options(p: argparse.ArgumentParser, study: str) -> None:
    """--quick, --estimate, --no-progress, --out, and each option the study declares: a
    StudySettings field (read by its default's kind) or a switch of the runner (--doc)."""
    from evaluation import study as st

    _add(p, study)
    p.add_argument("--out", type=_reader("", "path", "out", True), default=f"results/{study}",
                   help=f"output directory, also the resume state (results/{study})")  # fmt: skip
    defaults, table = st.StudySettings(), st.StudySettings._parameter_constraints
    for name, text in st.options(study).items():
        c, flag = table.get(name), "--" + name.replace("_", "-")
        kw = {"action": "store_true"} if c is None else {"dest": name, "type": _reader(
            getattr(defaults, name), c, name, "path" in c.describe())}  # fmt: skip
        p.add_argument(flag, help=text.replace("%", "%%"), **kw)
    p.set_defaults(fields=[n for n in st.options(study) if n in table], study=study)


def _cmd_study(args: argparse.Namespace) -> int:
    from evaluation import study as st

    s = st.study_settings(args.study, quick=args.quick, **_given(args))
    if args.estimate:
        print("\n".join(st.estimate(args.study, s, args.out)["text"]))
        return 0
    args.kept, start = args.out, time.monotonic()
    doc = Path(__file__).resolve().parents[1] / "docs" if getattr(args, "doc", False) else None
    result = st.run(args.study, s, args.out, doc_dir=doc, progress=not args.no_progress)
    names = ("results.md", "robustness.md")
    pages = [str(f) for f in result.files.values() if Path(f).name in names]
    print(f"{args.study} done in {time.monotonic() - start:.0f} s: {' and '.join(pages)}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from evaluation.view import flight_page

    page = flight_page(args.dir, run=args.run, policies=args.policies, path=args.html)
    print(f"flight page: {page}")
    return 0


_RUN = {  # name: its options, its run
    "simulate": (_scenario_options, _cmd_simulate),
    "compare": (_compare_options, _cmd_compare),
    "snapshot": (_scenario_options, _cmd_snapshot),
    "train": (_train_options, _cmd_train),
    "policies": (_policies_options, _cmd_policies),
    "view": (_add, _cmd_view),
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mapopt")
    except PackageNotFoundError:  # run from a checkout that is not installed
        return "(not installed)"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Every command's parser; given ``command``, only its options are built (train's
    import torch, the studies' their runner)."""
    parser = _Parser(
        prog="mapopt",
        description="Multi-MAP trajectory planning: the mapopt tools.",
        epilog=_TEXT["epilog"],  # the glossary
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"mapopt {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    commands = dict(_RUN)
    if command not in commands:  # the studies, named by their runner
        from evaluation.study import STUDIES

        commands |= dict.fromkeys(STUDIES, (_study_options, _cmd_study))
    for name, (options, run) in commands.items():
        text = _CLI["commands"].get(name, name)
        p = sub.add_parser(name, help=text, description=text)
        if command in (None, name):
            options(p, name)
            p.set_defaults(func=run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The ``mapopt`` command: its exit status (0 done, 2 bad input or a bare ``mapopt``, 130
    interrupted, 141 a reader that closed the pipe early: ``mapopt compare | head -1``)."""
    argv, args = sys.argv[1:] if argv is None else list(argv), None
    try:
        parser = build_parser(argv[0] if argv else None)
        if not argv:
            parser.print_help(sys.stderr)
            return 2
        args, extra = parser.parse_known_args(argv)
        if extra:  # argparse's own message, and the closest option of the command
            sub = parser._subparsers._group_actions[0].choices[args.command]  # noqa: SLF001
            flags = [s for action in sub._actions for s in action.option_strings]  # noqa: SLF001
            flag = next((e.split("=")[0] for e in extra if e.startswith("-")), None)
            hint = _did_you_mean(flag, flags) if flag else ""
            raise ValueError(f"unrecognized arguments: {' '.join(extra)}{hint}")
        rc = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below
        return rc
    except BrokenPipeError:
        try:  # stdout to /dev/null: the interpreter's own final flush must not fail again
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):  # no real stdout (captured by a test): nothing to flush
            pass
        return 141
    except KeyboardInterrupt:
        kept = getattr(args, "kept", None)
        again = f"; finished runs are kept in {kept}: run the same command again to resume"
        print("mapopt: interrupted" + again * bool(kept), file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError) as err:  # OSError: a named file that cannot be used
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        text = getattr(err, "strerror", None) or err
        print(f"mapopt: error: {where}{' '.join(str(text).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
