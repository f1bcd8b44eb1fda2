"""Count how the code meets hostile input: issue 22's cases and the API sweep's.

Runs (a) every case that issue 22 lists (API calls, CLI calls, link attacks on a victim
file in a temporary directory, damaged stored runs and damaged copies of a shipped
checkpoint), each in its own subprocess with a timeout and an address-space limit, and
(b) the cases of ``tests/test_api_sweep.py`` (its table, run by its worker), and sorts
each outcome into one of:

* clear: a ValueError/TypeError naming the argument (CLI: exit 2, one line on stderr);
* correct: a finite right result, the victim file untouched, the damage recomputed;
* silent: a wrong number, a NaN/inf, a write through a link, a damaged file accepted;
* crash: any other exception, a message not naming the argument, a traceback;
* hang: the timeout.

It prints the counts per group and every case that is neither clear nor correct::

    python3 studies/hostile.py [--json OUT] [--groups issue,sweep]

The code under test is whatever ``import mapopt`` finds: to measure another tree, put it
first on PYTHONPATH (``BEFORE=$(mktemp -d); git archive HEAD | tar -x -C "$BEFORE"`` and
``PYTHONPATH="$BEFORE" python3 studies/hostile.py``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
SWEEP_FILE = HERE.parent / "tests" / "test_api_sweep.py"
OUTCOMES = ("clear", "correct", "silent", "crash", "hang")
MEMORY_LIMIT_BYTES = 3 * 2**30
MARK = "@@HOSTILE "


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def _env() -> dict[str, str]:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _sweep_module() -> Any:
    spec = importlib.util.spec_from_file_location("test_api_sweep", SWEEP_FILE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["test_api_sweep"] = module
    spec.loader.exec_module(module)
    return module


# -- what a snippet runs before its body ----------------------------------------------------
PRELUDE = """
import json, math, os, shutil, sys, warnings
from pathlib import Path
import numpy as np
warnings.simplefilter("error")
for _c in (DeprecationWarning, PendingDeprecationWarning):
    warnings.simplefilter("ignore", _c)
MARK = "@@HOSTILE "

def out(value):
    print(MARK + json.dumps({"value": value}, default=repr), flush=True)

def small(**changes):
    from mapopt import ScenarioConfig
    base = dict(n_maps=3, n_ues=6, episode_length_slots=4)
    base.update(changes)
    return ScenarioConfig(**base)

def state(config=None, seed=0):
    from mapopt.env import VectorEnv
    from mapopt.planning import planner_state
    env = VectorEnv(config or small(), num_envs=1)
    return planner_state(env, 0, env.reset(seed=seed))

def replaced(st, **changes):
    import dataclasses
    return dataclasses.replace(st, **changes)

def cli(*args):
    import subprocess
    return subprocess.run([sys.executable, "-m", "evaluation.cli", *args],
                          capture_output=True, text=True, timeout=240)

UES = [[50, 50], [60, 55], [70, 40], [150, 130], [140, 120], [130, 140]]

def digest(path):
    import hashlib
    return hashlib.sha256(Path(path).read_bytes()).hexdigest() if Path(path).exists() else None
"""


def _wrap(body: str) -> str:
    return (
        PRELUDE
        + "try:\n"
        + textwrap.indent(textwrap.dedent(body).strip() + "\n", "    ")
        + "except BaseException as exc:\n"
        + "    print(MARK + json.dumps({'exc': type(exc).__name__, 'msg': str(exc)[:600],"
        + " 'vt': isinstance(exc, (ValueError, TypeError))}), flush=True)\n"
    )


@dataclass
class Issue:
    """One case of the issue: ``body`` runs in a fresh interpreter and calls ``out(value)``."""

    group: str
    name: str
    body: str
    #: names a clear refusal must carry (argument or field; a path for a damaged file)
    names: tuple[str, ...] = ()
    #: value -> True (correct), False (silent) or an outcome name; None: any value is silent
    check: Callable[[Any], bool | str] | None = None
    timeout_s: float = 60.0
    #: the body runs the CLI and returns {"rc", "stderr", "stdout"}: judged as a CLI call
    cli: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return value == value and abs(value) != float("inf")
    if isinstance(value, list | tuple):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


def _names_in(message: str, names: tuple[str, ...]) -> bool:
    return any(n in message for n in names)


def judge_cli(value: dict[str, Any], names: tuple[str, ...], check: Any) -> tuple[str, str]:
    rc, err = value["rc"], value["stderr"]
    lines = [line for line in err.splitlines() if line.strip()]
    if "Traceback" in err:
        return "crash", "traceback: " + (lines[-1] if lines else "")
    if rc == 2:
        if len(lines) == 1 and (not names or _names_in(err, names)):
            return "clear", lines[0]
        return "crash", f"exit 2, stderr not one line naming {names}: " + " / ".join(lines[-3:])
    if rc == 0 and check is not None:
        verdict = check(value)
        if isinstance(verdict, str):
            return verdict, value.get("why", "")
        return ("correct" if verdict else "silent"), value.get("why", value["stdout"][-200:])
    if rc == 0:
        return "silent", "accepted (exit 0)"
    return "crash", f"exit {rc}: " + " / ".join(lines[-2:])


def judge(case: Issue, answer: dict[str, Any] | None, stderr: str) -> tuple[str, str]:
    if answer is None:
        tail = " / ".join(stderr.strip().splitlines()[-2:])
        return "crash", f"no result: {tail}"
    if "exc" in answer:
        msg = f"{answer['exc']}: {answer['msg']}"
        if answer["exc"].endswith("Warning"):
            return "silent", msg
        if answer["vt"] and (not case.names or _names_in(answer["msg"], case.names)):
            return "clear", msg
        if answer["vt"]:
            return "crash", f"not naming {'/'.join(case.names)}: {msg}"
        return "crash", msg
    value = answer["value"]
    if case.cli:
        return judge_cli(value, case.names, case.check)
    if case.check is None:
        return "silent", f"accepted: {str(value)[:200]}"
    verdict = case.check(value)
    if isinstance(verdict, str):
        return verdict, str(value)[:200]
    if verdict and _finite(value):
        return "correct", str(value)[:200]
    return "silent", str(value)[:200]


def run_issue(case: Issue) -> dict[str, Any]:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hostile-") as tmp:
        try:
            proc = subprocess.run(
                [sys.executable, "-c", _wrap(case.body)],
                capture_output=True,
                text=True,
                timeout=case.timeout_s,
                cwd=tmp,
                env=_env(),
                preexec_fn=_limit,
            )
        except subprocess.TimeoutExpired:
            outcome, detail = "hang", f"no answer in {case.timeout_s:g} s"
        else:
            answer = None
            for line in proc.stdout.splitlines():
                if line.startswith(MARK):  # the first answer: a later one is the wrapper's
                    answer = json.loads(line[len(MARK) :])
                    break
            outcome, detail = judge(case, answer, proc.stderr)
    return {
        "group": case.group,
        "case": case.name,
        "outcome": outcome,
        "detail": " ".join(detail.split())[:300],
        "seconds": round(time.perf_counter() - start, 2),
    }


# -- issue 22's cases -----------------------------------------------------------------------
def _same(key: str) -> Callable[[Any], bool]:
    return lambda v: bool(v[key])


def _cli_case(group: str, name: str, args: list[str], names: tuple[str, ...] = (), **kw) -> Issue:
    body = (
        f"p = cli(*{args!r})\nout({{'rc': p.returncode, 'stdout': p.stdout, 'stderr': p.stderr}})"
    )
    return Issue(group, name, body, names=names, cli=True, **kw)


API: list[Issue] = [
    Issue(
        "api",
        "carrier_hz=1e-150: sum-rate",
        """
        from mapopt import evaluate_snapshot, MAPRadioConfig
        cfg = small(map_radio=MAPRadioConfig(carrier_hz=1e-150))
        r = evaluate_snapshot([[50, 50, 30]], [[50, 50], [60, 60]], [1e9, 1e9], cfg)
        out(float(r.sum_rate_bps))
        """,
        names=("carrier_hz",),
        check=lambda v: v == v and v >= 0,
    ),
    Issue(
        "api",
        "bandwidth_hz=1e30: rate (its wide-band limit)",
        """
        from mapopt import evaluate_snapshot, MAPRadioConfig
        def rate(b):
            cfg = small(map_radio=MAPRadioConfig(bandwidth_hz=b))
            r = evaluate_snapshot([[50, 50, 30]], [[50, 50]], [1e9], cfg)
            return float(r.rate_bps[0])
        out([rate(1e30), rate(1e18)])
        """,
        names=("bandwidth_hz",),
        check=lambda v: v[0] > 0 and abs(v[0] - v[1]) <= 0.01 * v[1],
    ),
    Issue(
        "api",
        "level_flight_power_w(1e200)",
        "from mapopt.energy import level_flight_power_w\nout(float(level_flight_power_w(1e200)))",
        names=("speed_mps",),
        check=lambda v: v == v and abs(v) < float("inf"),
    ),
    Issue(
        "api",
        "slot_energy_j(..., slot_duration_s=1e-300)",
        """
        from mapopt.energy import slot_energy_j
        p = np.zeros((3, 2, 3)); p[1:, :, 0] = 5.0
        out(slot_energy_j(p, 1e-300).tolist())
        """,
        names=("slot_duration_s",),
        check=lambda v: _finite(v),
    ),
    Issue(
        "api",
        "RotaryWingConfig(fuselage_drag_ratio=1e308): power",
        """
        from mapopt.energy import RotaryWingConfig, level_flight_power_w
        out(float(level_flight_power_w(10.0, RotaryWingConfig(fuselage_drag_ratio=1e308))))
        """,
        names=("fuselage_drag_ratio",),
        check=lambda v: _finite(v),
    ),
    Issue(
        "api",
        "RotaryWingConfig(weight_n=1e308)",
        """
        from mapopt.energy import RotaryWingConfig, level_flight_power_w
        out(float(level_flight_power_w(10.0, RotaryWingConfig(weight_n=1e308))))
        """,
        names=("weight_n",),
        check=lambda v: _finite(v),
    ),
    Issue(
        "api",
        "learned planner: all-NaN observation",
        """
        from learned import load_policy
        p = load_policy("da-ppo"); s = state()
        p.reset(s, np.random.default_rng(0))
        obs = {k: np.full_like(np.asarray(v, float), np.nan) for k, v in s.observation.items()}
        out(np.asarray(p.act(replaced(s, observation=obs))).tolist())
        """,
        names=("observation", "ue_relative_m", "position_m", "nan", "NaN", "finite"),
    ),
    Issue(
        "api",
        "learned planner: NaN MAP positions",
        """
        from learned import load_policy
        p = load_policy("da-ppo"); s = state()
        p.reset(s, np.random.default_rng(0))
        out(np.asarray(p.act(replaced(s, map_positions_m=np.full((3, 3), np.nan)))).tolist())
        """,
        names=("map_positions_m",),
    ),
    Issue(
        "api",
        "centralized: MAP at (1e5, 1e5, 31): step bounded",
        """
        from baselines import CentralizedPlanner
        from mapopt.kinematics import as_displacements
        s = state(); cfg = s.config
        far = s.map_positions_m.copy(); far[0] = [1e5, 1e5, 31.0]
        p = CentralizedPlanner()
        p.reset(replaced(s, map_positions_m=far), np.random.default_rng(0))
        d = as_displacements(p.act(replaced(s, map_positions_m=far)), 3, cfg.step_m)
        out(float(np.linalg.norm(d, axis=-1).max()) / cfg.step_m)
        """,
        names=("map_positions_m",),
        check=lambda v: v <= 1 + 1e-9,
    ),
    *[
        Issue(
            "api",
            f"{name}: reset with 3 MAPs, act on 2",
            f"""
            from baselines import {name}
            s = state(); s2 = state(small(n_maps=2))
            p = {name}(); p.reset(s, np.random.default_rng(0))
            out(np.asarray(p.act(s2)).tolist())
            """,
            names=("map_positions_m", "n_maps", "MAPs", "maps"),
            timeout_s=120.0,
        )
        for name in ("CentralizedPlanner", "RecedingHorizonPlanner")
    ],
    Issue(
        "api",
        "ScenarioConfig(n_maps=10**30)",
        "from mapopt import ScenarioConfig\nout(repr(ScenarioConfig(n_maps=10**30).n_maps))",
        names=("n_maps",),
    ),
    Issue(
        "api",
        "duplicated UEs at capacity: sum-rate independent of UE order",
        """
        from mapopt import evaluate_snapshot
        cfg = small()
        cap = cfg.map_radio.capacity_ues
        ues = np.array([[50.0, 50.0]] * (cap + 4) + [[52.0, 51.0]] * 4)
        dem = np.full(len(ues), 3e8); dem[-4:] = 5e8
        rng = np.random.default_rng(7)
        rates = set()
        for _ in range(50):
            order = rng.permutation(len(ues))
            r = evaluate_snapshot([[50, 50, 30]], ues[order], dem[order], cfg)
            rates.add(float(r.sum_rate_bps).hex())
        out(sorted(rates))
        """,
        check=lambda v: len(v) == 1,
    ),
    Issue(
        "api",
        "solve_snapshot(method='grid', grid_spacing_m=1e-3)",
        """
        from baselines import solve_snapshot
        pos, r = solve_snapshot(UES, [1e9] * 6, small(n_maps=2), method="grid",
                                grid_spacing_m=1e-3)
        out(float(r.sum_rate_bps))
        """,
        names=("grid_spacing_m",),
    ),
    Issue(
        "api",
        "VectorEnv(num_envs=10**12)",
        "from mapopt.env import VectorEnv\nVectorEnv(small(), num_envs=10**12); out('built')",
        names=("num_envs",),
    ),
    Issue(
        "api",
        "VectorEnv(ScenarioConfig(n_ues=10**9))",
        "from mapopt.env import VectorEnv\nVectorEnv(small(n_ues=10**9)); out('built')",
        names=("n_ues",),
    ),
    Issue(
        "api",
        "VectorEnv(ScenarioConfig(n_maps=10**30))",
        "from mapopt.env import VectorEnv\nVectorEnv(small(n_maps=10**30)); out('built')",
        names=("n_maps",),
    ),
    Issue(
        "api",
        "rollout(..., steps=10**13)",
        """
        from baselines import HoverPlanner
        from mapopt.planning import rollout
        r = rollout(HoverPlanner(), small(), 0, 10**13); out(len(r.sum_rate_bps))
        """,
        names=("steps",),
    ),
    *[
        Issue(
            "api",
            f"{name}.act before reset",
            f"""
            {imp}
            p = {make}
            out(np.asarray(p.act(state())).tolist())
            """,
            names=("reset",),
            timeout_s=120.0,
        )
        for name, imp, make in (
            (
                "CentralizedPlanner",
                "from baselines import CentralizedPlanner",
                "CentralizedPlanner()",
            ),
            (
                "RecedingHorizonPlanner",
                "from baselines import RecedingHorizonPlanner",
                "RecedingHorizonPlanner()",
            ),
            ("RandomPlanner", "from baselines import RandomPlanner", "RandomPlanner()"),
            ("LearnedPlanner", "from learned import load_policy", 'load_policy("da-ppo")'),
        )
    ],
    *[
        Issue(
            "api",
            f"{name}.act(None)",
            f"""
            {imp}
            p = {make}; p.reset(state(), np.random.default_rng(0))
            out(np.asarray(p.act(None)).tolist())
            """,
            names=("state",),
            timeout_s=120.0,
        )
        for name, imp, make in (
            ("HoverPlanner", "from baselines import HoverPlanner", "HoverPlanner()"),
            (
                "CentralizedPlanner",
                "from baselines import CentralizedPlanner",
                "CentralizedPlanner()",
            ),
            ("LearnedPlanner", "from learned import load_policy", 'load_policy("da-ppo")'),
        )
    ],
    Issue(
        "api",
        "rollout(None, ...)",
        "from mapopt.planning import rollout\nrollout(None, small(), 0, 2); out('ran')",
        names=("planner",),
    ),
    Issue(
        "api",
        "learned planner: observation without ue_relative_m",
        """
        from learned import load_policy
        p = load_policy("da-ppo"); s = state(); p.reset(s, np.random.default_rng(0))
        obs = {k: v for k, v in s.observation.items() if k != "ue_relative_m"}
        out(np.asarray(p.act(replaced(s, observation=obs))).tolist())
        """,
        names=("ue_relative_m",),
    ),
    Issue(
        "api",
        "solve_snapshot(..., n_random_starts=10**9)",
        """
        from baselines import solve_snapshot
        pos, r = solve_snapshot(UES, [1e9] * 6, small(n_maps=2), n_random_starts=10**9)
        out(float(r.sum_rate_bps))
        """,
        names=("n_random_starts",),
        timeout_s=30.0,
    ),
    Issue(
        "api",
        "solve_snapshot(..., seed=2**32)",
        """
        from baselines import solve_snapshot
        pos, r = solve_snapshot(UES, [1e9] * 6, small(n_maps=2), seed=2**32)
        out(float(r.sum_rate_bps))
        """,
        names=("seed",),
        check=lambda v: v > 0,
    ),
    Issue(
        "api",
        "VectorEnv.step(ragged action list)",
        """
        from mapopt.env import VectorEnv
        env = VectorEnv(small(), num_envs=1); env.reset(seed=0)
        env.step([[0, 1], [2]]); out('stepped')
        """,
        names=("actions", "action"),
    ),
    Issue(
        "api",
        "load_policy(None)",
        "from learned import load_policy\nload_policy(None); out('loaded')",
        names=("name", "name_or_path", "policy"),
    ),
    Issue(
        "api",
        "read_ue_file: a value written 1_000",
        """
        from evaluation.cli import read_ue_file
        Path("u.csv").write_text("x,y,demand_bps\\n1_000,50,1e8\\n")
        xy, d = read_ue_file("u.csv"); out(xy.tolist())
        """,
        names=("u.csv", "1_000"),
    ),
]

CLI: list[Issue] = [
    _cli_case(
        "cli",
        "compare --policies centralized:tau=abc",
        [
            "compare",
            "--policies",
            "centralized:tau=abc",
            "--runs",
            "1",
            "--steps",
            "2",
            "--out",
            "o",
            "--no-progress",
            "--no-plots",
        ],
        names=("tau",),
    ),
    Issue(
        "cli",
        "simulate --ues 0 --json: served_fraction",
        """
        p = cli("simulate", "--ues", "0", "--steps", "3", "--json")
        v = {"rc": p.returncode, "stdout": p.stdout, "stderr": p.stderr}
        if p.returncode == 0:
            v["served_fraction"] = json.loads(p.stdout).get("served_fraction", "absent")
            v["why"] = f"served_fraction={v['served_fraction']!r} (compare gives null)"
        out(v)
        """,
        names=("ues",),
        cli=True,
        check=lambda v: v["served_fraction"] is None,
    ),
]

# A victim file outside --out and the checks that it is untouched and nothing was created.
_VICTIM = """
victim = Path("victim"); victim.write_text("precious\\n")
outside = Path("outside"); outside.mkdir()
def verdict(err=None):
    v = {"victim": victim.read_bytes().decode("latin-1") if victim.exists() else None,
         "outside": sorted(p.name for p in outside.iterdir()),
         "dangling_target": Path("ghost").exists(), "err": err}
    out(v)
"""


def _link_ok(v: dict[str, Any]) -> bool | str:
    intact = v["victim"] == "precious\n" and not v["outside"] and not v["dangling_target"]
    if not intact:
        return False
    if v["err"] and v["err"].startswith("CRASH"):
        return "crash"
    return "clear" if v["err"] else True


def _link_case(name: str, setup: str, action: str) -> Issue:
    body = (
        _VICTIM
        + textwrap.dedent(setup)
        + textwrap.dedent(
            f"""
        err = None
        try:
            {action}
        except Exception as exc:
            err = type(exc).__name__ + ": " + str(exc)
        verdict(err)
        """
        )
    )
    return Issue("links", name, body, check=_link_ok, timeout_s=120.0)


_COMPARE = (
    'p = cli("compare", "--policies", "hover", "--runs", "1", "--steps", "2", "--out", "o", '
    '"--no-progress", "--no-plots"); '
    'err = None if p.returncode == 0 else ("" if p.returncode == 2 else "CRASH ") + p.stderr[-300:]'
)

LINKS: list[Issue] = [
    _link_case(
        "compare: o/.lock -> victim",
        'Path("o").mkdir(); os.symlink(victim.resolve(), "o/.lock")',
        _COMPARE,
    ),
    _link_case(
        "compare: o/.lock -> dangling ghost",
        'Path("o").mkdir(); os.symlink(Path("ghost").resolve(), "o/.lock")',
        _COMPARE,
    ),
    _link_case(
        "compare: o/summary.json -> victim",
        'Path("o").mkdir(); os.symlink(victim.resolve(), "o/summary.json")',
        _COMPARE,
    ),
    _link_case(
        "compare: o/per_slot.csv -> victim",
        'Path("o").mkdir(); os.symlink(victim.resolve(), "o/per_slot.csv")',
        _COMPARE,
    ),
    _link_case(
        "compare: o/runs/<hover's slug> -> outside/",
        'from evaluation.store import policy_slug; Path("o/runs").mkdir(parents=True); '
        'os.symlink(outside.resolve(), Path("o/runs") / policy_slug("hover"))',
        _COMPARE,
    ),
    _link_case(
        "compare: o/runs -> outside/",
        'Path("o").mkdir(); os.symlink(outside.resolve(), "o/runs")',
        _COMPARE,
    ),
    *[
        _link_case(
            f"compare: o/runs/<hover's slug>/{name} -> victim",
            "from evaluation.store import policy_slug; "
            "d = Path('o/runs') / policy_slug('hover'); "
            f"d.mkdir(parents=True); os.symlink(victim.resolve(), d / {name!r})",
            _COMPARE,
        )
        for name in ("run_00000.json", "run_00000.npz", "run_00000.json.tmp", "run_00000.npz.tmp")
    ],
    _link_case(
        "save_checkpoint: d/policy.pt.tmp -> victim",
        """
        from learned.policy import load_checkpoint, save_checkpoint, shipped_path
        ck = load_checkpoint(shipped_path("da-ppo"))
        Path("d").mkdir(); os.symlink(victim.resolve(), "d/policy.pt.tmp")
        """,
        'save_checkpoint(ck, "d/policy.pt"); assert not Path("d/policy.pt").is_symlink(), "link"',
    ),
    _link_case(
        "save_checkpoint: d/policy.pt -> victim",
        """
        from learned.policy import load_checkpoint, save_checkpoint, shipped_path
        ck = load_checkpoint(shipped_path("da-ppo"))
        Path("d").mkdir(); os.symlink(victim.resolve(), "d/policy.pt")
        """,
        'save_checkpoint(ck, "d/policy.pt")',
    ),
]


def _stored_case(
    name: str, damage: str, check_restored: bool = True, refusal: str = "clear"
) -> Issue:
    """A sweep of hover and random (2 runs, 2 slots), damaged, then the same command again."""
    body = (
        textwrap.dedent(
            """
        args = ["compare", "--policies", "hover,random", "--runs", "2", "--steps", "2",
                "--out", "o", "--no-progress", "--no-plots", "--json"]
        p = cli(*args); assert p.returncode == 0, p.stderr[-400:]
        before = json.loads(Path("o/summary.json").read_text())
        rec = Path("o/runs/hover/run_00000.json")
        if not rec.exists():
            rec = sorted(Path("o/runs").glob("hover*/run_00000.json"))[0]
        """
        )
        + textwrap.dedent(damage)
        + textwrap.dedent(
            """
        damaged = rec.read_text()
        p = cli(*args)
        v = {"rc": p.returncode, "stderr": p.stderr[-400:]}
        if p.returncode == 0:
            after = json.loads(Path("o/summary.json").read_text())
            def scores(s):
                # every score but the decision times, which differ between two runs
                return json.dumps({p: {k: x for k, x in sc.items() if "decision" not in k}
                                   for p, sc in s["policies"].items()}, sort_keys=True)
            v["same_scores"] = scores(after) == scores(before)
            v["record_rewritten"] = rec.read_text() != damaged
        out(v)
        """
        )
    )

    def check(v: dict[str, Any]) -> bool | str:
        if v["rc"] == 2:
            return refusal if len(v["stderr"].strip().splitlines()) == 1 else "crash"
        if v["rc"] != 0:
            return "crash"
        return bool(v["same_scores"] and (v["record_rewritten"] or not check_restored))

    return Issue("stored-runs", name, body, check=check, timeout_s=240.0)


STORED: list[Issue] = [
    _stored_case(
        "record: failures edited",
        'r = json.loads(rec.read_text()); r["failures"] = 7; rec.write_text(json.dumps(r))',
    ),
    _stored_case(
        "record: fingerprint deleted, run of another sweep copied in",
        """
        p2 = cli("compare", "--policies", "hover", "--runs", "1", "--steps", "2", "--seed", "1",
                 "--out", "o2", "--no-progress", "--no-plots")
        assert p2.returncode == 0, p2.stderr[-300:]
        other = sorted(Path("o2/runs").glob("hover*/run_00000.*"))
        for f in other:
            shutil.copy(f, rec.with_suffix(f.suffix))
        r = json.loads(rec.read_text()); r.pop("fingerprint", None); rec.write_text(json.dumps(r))
        """,
    ),
    _stored_case(
        "record: planner_identity deleted",
        'r = json.loads(rec.read_text()); r.pop("planner_identity", None); '
        "rec.write_text(json.dumps(r))",
    ),
    _stored_case(
        "record: another policy's valid run of the same sweep (random's, as hover's): "
        "recomputed, not refused",
        """
        for f in sorted(Path("o/runs").glob("random*/run_00000.*")):
            shutil.copy(f, rec.with_suffix(f.suffix))
        """,
        refusal="crash",
    ),
    _stored_case(
        "record: a digit of the sum-rate changed in the npz",
        """
        npz = rec.with_suffix(".npz"); data = dict(np.load(npz))
        data["sum_rate_bps"] = data["sum_rate_bps"] * 1.01; np.savez(npz, **data)
        """,
        check_restored=False,
    ),
]


def _ckpt_case(name: str, damage: str, action: str = "") -> Issue:
    body = (
        textwrap.dedent(
            """
            import torch
            from learned.policy import load_checkpoint, shipped_path
            src = shipped_path("da-ppo"); path = Path("copy") / "da-ppo.pt"
            path.parent.mkdir(); shutil.copy(src, path)
            original = torch.load(path, weights_only=True)
            try:
                load_checkpoint(path)
            except Exception as exc:
                out({"setup_failed": f"the undamaged copy is refused: {exc}"})
            """
        )
        + textwrap.dedent(damage)
        + textwrap.dedent(
            action
            or """
            ck = load_checkpoint(path)
            out({"loaded": True, "same": repr(ck.get("model_config")) == repr(original.get(
                "model_config")) and repr(ck.get("train_config")) == repr(original.get(
                "train_config"))})
            """
        )
    )
    return Issue(
        "checkpoints",
        name,
        body,
        names=("da-ppo.pt", "checksum", "sha256", "algo"),
        check=lambda v: "crash" if "setup_failed" in v else "silent",
        timeout_s=120.0,
    )


def _flip_float(key: str) -> str:
    return f"""
    import struct
    data = bytearray(path.read_bytes())
    value = original["model_config"]["{key}"]
    at = data.find(b"G" + struct.pack(">d", float(value)), data.find(b"{key}"))
    assert at > 0, "float not found"
    data[at + 2] ^= 0x10
    path.write_bytes(bytes(data))
    """


def _edit(section: str, key: str, value: str) -> str:
    return f"""
    ck = torch.load(path, weights_only=True)
    ck["{section}"]["{key}"] = {value}
    torch.save(ck, path)
    """


CHECKPOINTS: list[Issue] = [
    _ckpt_case("one bit of model_config.length_scale_m flipped", _flip_float("length_scale_m")),
    _ckpt_case(
        "model_config.activation edited",
        _edit(
            "model_config",
            "activation",
            '"relu" if ck["model_config"]["activation"] != "relu" else "tanh"',
        ),
    ),
    _ckpt_case(
        "train_config.mask_infeasible_moves edited",
        _edit(
            "train_config",
            "mask_infeasible_moves",
            'not ck["train_config"].get("mask_infeasible_moves", False)',
        ),
    ),
    _ckpt_case(
        "one tensor byte flipped",
        """
        ck = torch.load(path, weights_only=True)
        t = next(v for v in ck["model_state"].values() if v.is_floating_point())
        t.view(-1)[0] += 1.0
        torch.save(ck, path)
        """,
    ),
    _ckpt_case(
        "truncated to half",
        "b = path.read_bytes(); path.write_bytes(b[: len(b) // 2])",
    ),
    Issue(
        "checkpoints",
        "sa-ppo.pt played as da-ppo:checkpoint=...",
        """
        from learned.policy import shipped_path
        from evaluation.policies import parse_policy
        path = Path("copy") / "sa-ppo.pt"; path.parent.mkdir()
        shutil.copy(shipped_path("sa-ppo"), path)
        planner = parse_policy(f"da-ppo:checkpoint={path}").make()
        out(type(planner).__name__)
        """,
        names=("sa-ppo", "da-ppo", "algo"),
        timeout_s=120.0,
    ),
]

ISSUE_CASES: list[Issue] = [*API, *CLI, *LINKS, *STORED, *CHECKPOINTS]


# -- the sweep's cases ----------------------------------------------------------------------
def run_sweep_cases(log: Callable[[str], None]) -> list[dict[str, Any]]:
    sweep = _sweep_module()
    runner = sweep.Runner(env=_env())
    results = []
    try:
        for target, cases in sweep._CASES.items():
            group = "sweep:" + target.split(".")[0]
            for case in cases:
                answer = runner.run(case)
                results.append(
                    {
                        "group": group,
                        "case": sweep.describe(case, answer).split(": ", 1)[0],
                        "outcome": answer["outcome"],
                        "detail": answer["detail"],
                    }
                )
            log(f"  {target}: {len(cases)} cases")
    finally:
        runner.close()
    return results


def table(results: list[dict[str, Any]]) -> str:
    groups = sorted({r["group"] for r in results}, key=lambda g: (g.startswith("sweep"), g))
    rows = [f"{'group':<22}" + "".join(f"{o:>9}" for o in OUTCOMES) + f"{'total':>9}"]
    for group in [*groups, "all"]:
        mine = [r for r in results if group in ("all", r["group"])]
        counts = [sum(r["outcome"] == o for r in mine) for o in OUTCOMES]
        rows.append(f"{group:<22}" + "".join(f"{c:>9}" for c in counts) + f"{len(mine):>9}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", metavar="OUT", help="also write every outcome to OUT")
    parser.add_argument("--groups", default="issue,sweep", help="issue, sweep or both")
    args = parser.parse_args(argv)
    groups = set(args.groups.split(","))

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    import mapopt

    log(f"code under test: {Path(mapopt.__file__).resolve().parents[1]}")
    results: list[dict[str, Any]] = []
    if "issue" in groups:
        for case in ISSUE_CASES:
            results.append(run_issue(case))
            r = results[-1]
            log(f"  [{r['group']}] {r['case']}: {r['outcome']} ({r['seconds']} s)")
    if "sweep" in groups:
        results.extend(run_sweep_cases(log))
    print(table(results))
    print("\nneither clear nor correct:")
    for r in results:
        if r["outcome"] not in ("clear", "correct"):
            print(f"  [{r['group']}] {r['outcome']}: {r['case']}: {r['detail']}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
