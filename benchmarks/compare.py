"""Wall time of ``mapopt compare`` and ``mapopt reproduce --quick`` (not a timed test).

Runs the real command lines in a subprocess, each into a fresh temporary output
directory (so nothing is resumed), and prints absolute wall times, the CPU seconds
the runs themselves took per policy (from the per-run records the harness
writes), and the scaling ratio between job counts. Run from the repository root::

    python3 benchmarks/compare.py                     # the paper's moving scenario,
                                                      # 50 runs x 1000 slots, 1 and 2 jobs
    python3 benchmarks/compare.py --runs 4 --steps 200 --jobs 1 2   # a few minutes

Every default policy of ``mapopt compare`` runs (hover, random, centralized with
tau_c = 1 and 200, receding horizon, DA-PPO, SA-PPO). ``docs/performance.md``
records a run on the development machine; ``--json FILE`` also writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _mapopt(*args: str) -> list[str]:
    # the module, not the console script, so the checkout's code runs even uninstalled
    return [sys.executable, "-m", "evaluation.cli", *args]


def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:]
        raise SystemExit(f"{' '.join(cmd[2:])} failed ({done.returncode}): {' '.join(tail)}")
    return wall


def _run_seconds_by_policy(out: Path) -> dict[str, float]:
    """Sum of the per-run wall times the harness recorded, per policy."""
    totals: dict[str, float] = defaultdict(float)
    for record in (out / "runs").glob("*/run_*.json"):
        data = json.loads(record.read_text())
        totals[data["policy"]] += float(data["wall_s"])
    return dict(totals)


def bench_compare(runs: int, steps: int, jobs: int, seed: int) -> dict:
    """One ``mapopt compare`` on the paper's moving scenario with every default policy."""
    with tempfile.TemporaryDirectory(prefix="mapopt-bench-") as tmp:
        out = Path(tmp) / "compare"
        cmd = _mapopt(
            "compare",
            "--scenario",
            "moving",
            "--runs",
            str(runs),
            "--steps",
            str(steps),
            "--seed",
            str(seed),
            "--jobs",
            str(jobs),
            "--no-progress",
            "--out",
            str(out),
        )
        wall = _timed(cmd)
        per_policy = _run_seconds_by_policy(out)
        summary = json.loads((out / "summary.json").read_text())
    return {
        "jobs": jobs,
        "runs": runs,
        "steps": steps,
        "wall_s": wall,
        "run_seconds_by_policy": per_policy,
        "run_seconds_total": sum(per_policy.values()),
        "sum_rate_mbps": {p: v["sum_rate_mbps"] for p, v in summary["policies"].items()},
    }


def bench_reproduce_quick(jobs: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="mapopt-bench-") as tmp:
        wall = _timed(_mapopt("reproduce", "--quick", "--jobs", str(jobs), "--out", tmp))
    return {"jobs": jobs, "wall_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50, help="runs per policy (50)")
    parser.add_argument("--steps", type=int, default=1000, help="slots per run (1000)")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="job counts (1 2)")
    parser.add_argument("--seed", type=int, default=0, help="sweep seed (0)")
    parser.add_argument("--skip-compare", action="store_true", help="only reproduce --quick")
    parser.add_argument("--skip-reproduce", action="store_true", help="only mapopt compare")
    parser.add_argument("--json", type=Path, help="also write the results to this file")
    args = parser.parse_args()
    if args.runs < 1 or args.steps < 1 or any(j < 1 for j in args.jobs):
        parser.error("--runs, --steps and --jobs must be >= 1")

    print(
        f"python {platform.python_version()}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f} at start"
    )
    results: dict = {"cpus": os.cpu_count(), "compare": [], "reproduce_quick": []}
    if not args.skip_compare:
        for jobs in args.jobs:
            r = bench_compare(args.runs, args.steps, jobs, args.seed)
            results["compare"].append(r)
            print(
                f"\nmapopt compare --scenario moving --runs {args.runs} --steps {args.steps} "
                f"--jobs {jobs}: {r['wall_s']:.1f} s wall "
                f"({r['wall_s'] / 60:.1f} min); runs' own time {r['run_seconds_total']:.1f} s"
            )
            for policy, sec in sorted(r["run_seconds_by_policy"].items(), key=lambda kv: -kv[1]):
                per_run = sec / args.runs
                print(
                    f"  {policy:<22} {sec:8.1f} s in all, {per_run:6.2f} s per run, "
                    f"{per_run / args.steps * 1e3:6.2f} ms per slot, "
                    f"{r['sum_rate_mbps'][policy] / 1e3:6.2f} Gbps"
                )
        walls = {r["jobs"]: r["wall_s"] for r in results["compare"]}
        if 1 in walls:
            for jobs, wall in sorted(walls.items()):
                if jobs != 1:
                    print(
                        f"scaling: {jobs} jobs are {walls[1] / wall:.2f}x faster than 1 job "
                        f"(efficiency {walls[1] / wall / jobs:.0%})"
                    )
    if not args.skip_reproduce:
        jobs = max(args.jobs)
        r = bench_reproduce_quick(jobs)
        results["reproduce_quick"].append(r)
        print(f"\nmapopt reproduce --quick --jobs {jobs}: {r['wall_s']:.1f} s wall")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
