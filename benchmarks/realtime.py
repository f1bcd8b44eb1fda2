"""Every slot's decision time of the receding horizon at scale (not a timed test).

Run from the repository root::

    python3 benchmarks/realtime.py                           # (20, 1000), 10 slots, this tree
    python3 benchmarks/realtime.py --before OLD.py           # and an older module, alternately
    python3 benchmarks/realtime.py --slots 20 --repeats 3 --sizes 3x25 20x1000

``OLD.py`` is a copy of another version of ``baselines/receding_horizon.py`` (for instance
``git show REV:baselines/receding_horizon.py > rh_before.py``); it is imported under
another name beside this tree's other modules. Each episode runs in a fresh process (slot 0
then pays every one-off cost a deployment would: imports, the solver's construction, first
calls), one thread (as the harness's sweeps), on moving UEs (group random waypoint at
0.8 m/s), seed 0; the variants alternate within each repeat, so a change of the machine's
load falls on all of them. For each variant it prints every slot's wall time (slot 0 apart),
then a table: slot 0, the mean, 95th percentile and maximum of the later slots, the slots
over the 1 s slot, the planner's deadline hits (this tree's planner: slots where the
deadline cut a solve or left the candidates unscored), the mean sum-rate, and the ratios of
the mean decision time and of the sum-rate to the first variant's. The load average is
printed with each episode: compare only numbers of one run.

Variants: ``receding-horizon`` as the CLI builds it (this tree: size rule and deadline), and
with ``SCALE_OPTIONS`` given explicitly; with ``--before``, the same two of the old module.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.scale import MOVING, parse_size  # noqa: E402

SLOT_S = 1.0
"""The default slot (``ScenarioConfig().slot_duration_s``): a decision must end within it."""


def _module(path: str | None):
    """This tree's receding-horizon module, or the file ``path`` imported beside it."""
    if not path:
        import baselines.receding_horizon as module

        return module
    spec = importlib.util.spec_from_file_location("receding_horizon_before", path)
    if spec is None or spec.loader is None:
        raise ValueError(f"--before {path!r} is invalid: must be a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


class _Timed:
    """A planner whose ``reset`` wall time and per-``act`` process CPU time are recorded."""

    def __init__(self, planner) -> None:
        self.planner, self.name, self.cpu_s, self.reset_s = planner, planner.name, [], 0.0

    def reset(self, initial_state, rng) -> None:
        t0 = time.perf_counter()
        self.planner.reset(initial_state, rng)
        self.reset_s = time.perf_counter() - t0

    def act(self, state):
        c0 = time.process_time()
        out = self.planner.act(state)
        self.cpu_s.append(time.process_time() - c0)
        return out


def episode(module_path: str | None, scale_options: bool, m: int, k: int, slots: int) -> dict:
    """One seeded episode in this process: every slot's wall and CPU decision time (s)."""
    from threadpoolctl import threadpool_limits

    from mapopt import ScenarioConfig
    from mapopt.planning import rollout

    load_before = os.getloadavg()[0]
    module = _module(module_path)
    options = dict(module.SCALE_OPTIONS) if scale_options else {}
    planner = module.RecedingHorizonPlanner(**options)
    timed = _Timed(planner)
    cfg = ScenarioConfig().replace(n_maps=m, n_ues=k, **MOVING)
    with threadpool_limits(limits=1):
        run = rollout(timed, cfg, seed=0, steps=slots)
    stats = planner.stats
    return {
        "wall_s": [float(t) for t in run.decision_s],
        "cpu_s": [float(t) for t in timed.cpu_s],
        "reset_s": timed.reset_s,
        "mean_sum_rate_bps": float(np.mean(run.sum_rate_bps)),
        "violations": int(run.violations.sum()),
        "failures": int(stats.get("failures", 0)),
        "deadline_hits": stats.get("deadline_hits"),
        "deadline": stats.get("deadline"),
        "choice": stats.get("choice"),
        "load": (load_before, os.getloadavg()[0]),
    }


def _child(variant: dict, m: int, k: int, slots: int) -> dict:
    cmd = [sys.executable, __file__, "--child", json.dumps(variant), "--sizes", f"{m}x{k}"]
    cmd += ["--slots", str(slots)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(f"{variant['label']} at ({m}, {k}) failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _ms(values) -> str:
    return " ".join(f"{1e3 * v:.0f}" for v in values)


def _table(label_runs: dict[str, list[dict]]) -> None:
    head = (
        f"  {'variant':<34} {'slot 0 [ms]':>15} {'mean':>6} {'p95':>6} {'max':>6}"
        f" {'> slot':>6} {'hits':>5} {'Gbps':>7} {'x time':>7} {'x rate':>7}"
    )
    print(head)
    ref_mean = ref_rate = None
    for label, runs in label_runs.items():
        slot0 = [r["wall_s"][0] for r in runs]
        later = np.concatenate([r["wall_s"][1:] for r in runs])
        every = np.concatenate([r["wall_s"] for r in runs])
        rate = float(np.mean([r["mean_sum_rate_bps"] for r in runs])) / 1e9
        mean = float(np.mean(later))
        if ref_mean is None:
            ref_mean, ref_rate = mean, rate
        hits = [r["deadline_hits"] for r in runs]
        hits_text = "-" if None in hits else str(sum(hits))
        s0 = f"{1e3 * min(slot0):.0f}-{1e3 * max(slot0):.0f}" if len(runs) > 1 else ""
        s0 = s0 or f"{1e3 * slot0[0]:.0f}"
        print(
            f"  {label:<34} {s0:>15} {1e3 * mean:6.0f} {1e3 * np.percentile(later, 95):6.0f}"
            f" {1e3 * later.max():6.0f} {int((every > SLOT_S).sum()):6d} {hits_text:>5}"
            f" {rate:7.2f} {mean / ref_mean:7.2f} {rate / ref_rate:7.3f}"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=[(20, 1000)], metavar="MxK")
    parser.add_argument("--slots", type=int, default=10, help="slots per episode (>= 2)")
    parser.add_argument("--repeats", type=int, default=1, help="episodes per variant (>= 1)")
    parser.add_argument("--before", metavar="OLD.py", help="an older receding_horizon.py")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.slots < 2:
        parser.error(f"--slots {args.slots} is invalid: must be >= 2")
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats} is invalid: must be >= 1")
    if args.before and not Path(args.before).is_file():
        parser.error(f"--before {args.before!r} is invalid: must be an existing file")
    if args.child:
        v = json.loads(args.child)
        m, k = args.sizes[0]
        print(json.dumps(episode(v["module"], v["scale_options"], m, k, args.slots)))
        return
    variants = [
        {"label": "receding-horizon (this tree)", "module": None, "scale_options": False},
        {"label": "  with SCALE_OPTIONS (this tree)", "module": None, "scale_options": True},
    ]
    if args.before:
        before = str(Path(args.before).resolve())
        variants.insert(0, {"label": "receding-horizon (before)", "module": before,
                            "scale_options": False})  # fmt: skip
        variants.insert(1, {"label": "  with SCALE_OPTIONS (before)", "module": before,
                            "scale_options": True})  # fmt: skip
    for m, k in args.sizes:
        print(f"[receding horizon, ({m}, {k}), moving UEs, {args.slots} slots, one thread, "
              f"{args.repeats} repeat(s), wall ms per slot; load = 1-min load average]",
              flush=True)  # fmt: skip
        runs: dict[str, list[dict]] = {v["label"]: [] for v in variants}
        for rep in range(args.repeats):
            for v in variants:
                r = _child(v, m, k, args.slots)
                runs[v["label"]].append(r)
                print(
                    f"  {v['label'].strip():<32} run {rep}: slot 0 {_ms(r['wall_s'][:1])} |"
                    f" {_ms(r['wall_s'][1:])} | reset {r['reset_s']:.1f} s,"
                    f" load {r['load'][0]:.2f}-{r['load'][1]:.2f}, hits {r['deadline_hits']},"
                    f" violations {r['violations']}",
                    flush=True,
                )
        _table(runs)


if __name__ == "__main__":
    main()
