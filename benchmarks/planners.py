"""Compute time and quality of the model-based planners (not timed tests).

Run from the repository root::

    python3 benchmarks/planners.py            # a few minutes
    python3 benchmarks/planners.py --quick    # fewer slots and seeds

Prints absolute figures and ratios:

1. per-slot time of the receding-horizon optimizer, warm (the NLP built once,
   primal-dual warm start from the shifted plan) vs cold (rebuilt every slot,
   solved from hover), for M=3, K=25, H=5 and for M=6, K=100, H=5;
2. the static "nlp" placement (:func:`baselines.solve_snapshot`), with kmeans
   and the M=2 grid for scale;
3. the centralized benchmark's per-slot time at tau_c = 1 (if
   :mod:`baselines.centralized` is present);
4. quality: the time-averaged sum-rate of receding-horizon, centralized
   tau_c in {1, 10, 200} and hover on seeded moving scenarios (group random
   waypoint at 0.8 m/s), each planner facing the same realisations. Three
   receding-horizon variants show where its margin comes from: Monte-Carlo
   candidate scoring (``score_draws=8``), the mean-channel surrogate
   (``fading_aware=False``), and the literal design (mean-channel surrogate,
   next-slot scoring of plan / previous / hover, no rollout continuation).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from baselines.receding_horizon import RecedingHorizonPlanner  # noqa: E402
from baselines.simple import HoverPlanner  # noqa: E402
from baselines.snapshot import solve_snapshot  # noqa: E402
from benchmarks.scale import CpuTimed  # noqa: E402
from mapopt import ScenarioConfig  # noqa: E402
from mapopt.planning import rollout  # noqa: E402
from mapopt.scenario import deploy_ues  # noqa: E402

HAS_CENTRALIZED = importlib.util.find_spec("baselines.centralized") is not None
MOVING = {"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": 0.8}


def _ms(x) -> str:
    return f"{1e3 * float(x):7.1f} ms"


def _summary(name: str, times: np.ndarray, extra: str = "") -> None:
    print(
        f"  {name:<34} median {_ms(np.median(times))}  p90 {_ms(np.quantile(times, 0.9))}"
        f"  max {_ms(np.max(times))}  {extra}"
    )


def bench_rh_time(cfg: ScenarioConfig, slots: int, cold_slots: int, label: str) -> dict:
    """Per-slot decision time (slot 0, the multi-start, excluded) warm vs cold."""
    print(f"\n[receding horizon, {label}: M={cfg.n_maps}, K={cfg.n_ues}, H=5]")
    out = {}
    for mode, warm, n in (("warm", True, slots), ("cold", False, cold_slots)):
        planner = RecedingHorizonPlanner(horizon=5, warm_start=warm)
        timed = CpuTimed(planner)
        t0 = time.perf_counter()
        run = rollout(timed, cfg, seed=0, steps=n)
        wall = time.perf_counter() - t0
        s = planner.stats
        iters = np.asarray(s["iterations"][1:])
        _summary(f"{mode} wall per slot", run.decision_s[1:])
        _summary(
            f"{mode} CPU per slot",
            np.asarray(timed.cpu_s[1:]),
            f"({np.median(iters):.0f} IPOPT iters median, builds {planner.n_builds},"
            f" failures {s['failures']}, {n} slots in {wall:.1f} s)",
        )
        print(
            f"  {mode} first slot (build + multi-start)  wall {_ms(run.decision_s[0])}"
            f"  CPU {_ms(timed.cpu_s[0])}"
        )
        out[mode] = float(np.median(timed.cpu_s[1:]))
    print(f"  ratio cold / warm (median CPU)       {out['cold'] / out['warm']:7.1f} x")
    return out


def bench_snapshot(n: int) -> None:
    print("\n[static placement, solve_snapshot]")
    for m, methods in ((3, ("kmeans", "nlp")), (2, ("kmeans", "nlp", "grid"))):
        cfg = ScenarioConfig(n_maps=m)
        times = {k: [] for k in methods}
        rates = {k: [] for k in methods}
        for seed in range(n):
            ues = deploy_ues(np.random.default_rng(seed), 1, cfg).positions_m(1.5)[0]
            demand = np.full(ues.shape[0], cfg.traffic.demand_mean_bps)
            for method in methods:
                t0 = time.perf_counter()
                _, res = solve_snapshot(ues, demand, cfg, method=method, seed=seed)
                times[method].append(time.perf_counter() - t0)
                rates[method].append(res.sum_rate_bps)
        for method in methods:
            ratio = np.mean(np.asarray(rates[method]) / np.asarray(rates["kmeans"]))
            _summary(
                f"M={m} K=25 {method}",
                np.asarray(times[method][1:] if n > 1 else times[method]),
                f"mean R {np.mean(rates[method]) / 1e9:6.3f} Gbps, vs kmeans {ratio:.4f}",
            )
        if "grid" in methods:
            r = np.asarray(rates["nlp"]) / np.asarray(rates["grid"])
            print(f"  nlp / grid: min {r.min():.4f}, mean {r.mean():.4f}")


def bench_centralized_time(slots: int) -> None:
    if not HAS_CENTRALIZED:
        print("\n[centralized] baselines.centralized not present: skipped")
        return
    from baselines.centralized import CentralizedPlanner

    print("\n[centralized benchmark, tau_c = 1: M=3, K=25]")
    cfg = ScenarioConfig().replace(**MOVING)
    for backend in ("sklearn", "batched"):
        timed = CpuTimed(CentralizedPlanner(tau_c=1, kmeans_backend=backend))
        run = rollout(timed, cfg, seed=0, steps=slots)
        _summary(f"kmeans_backend={backend} wall", run.decision_s[1:])
        _summary(f"kmeans_backend={backend} CPU", np.asarray(timed.cpu_s[1:]))


def bench_quality(seeds: list[int], slots: int) -> None:
    cfg = ScenarioConfig().replace(**MOVING)
    print(
        f"\n[quality: time-averaged sum-rate, {len(seeds)} seeds x {slots} slots, "
        "group random waypoint 0.8 m/s, M=3, K=25]"
    )
    makers = {
        "receding-horizon (H=5)": lambda: RecedingHorizonPlanner(horizon=5),
        "  + score_draws=8": lambda: RecedingHorizonPlanner(horizon=5, score_draws=8),
        "  mean-channel surrogate": lambda: RecedingHorizonPlanner(horizon=5, fading_aware=False),
        "  literal (see docstring)": lambda: RecedingHorizonPlanner(
            horizon=5,
            fading_aware=False,
            score_steps=1,
            continuation_slots=0,
            target_candidate=False,
        ),
    }
    if HAS_CENTRALIZED:
        from baselines.centralized import CentralizedPlanner

        for tau in (1, 10, 200):
            makers[f"centralized tau_c={tau}"] = lambda tau=tau: CentralizedPlanner(tau_c=tau)
    else:
        print("  (baselines.centralized not present: compared with hover only)")
    makers["hover"] = HoverPlanner
    table: dict[str, list[float]] = {k: [] for k in makers}
    late: dict[str, list[float]] = {k: [] for k in makers}
    notes = {}
    for seed in seeds:
        for name, make in makers.items():
            planner = make()
            run = rollout(planner, cfg, seed=seed, steps=slots)
            table[name].append(run.mean_sum_rate_bps)
            late[name].append(float(run.sum_rate_bps[slots // 3 :].mean()))
            assert run.violations.sum() == 0, (name, seed)
            if isinstance(planner, RecedingHorizonPlanner):
                c = notes.setdefault(name, Counter())
                c.update(planner.stats["choice"])
                c["failures"] += planner.stats["failures"]
    ref = "centralized tau_c=1" if HAS_CENTRALIZED else "hover"
    print(f"  {'planner':<26} {'mean R':>10} {'after T/3':>10} {'per seed (Gbps)':<30} vs {ref}")
    for name in makers:
        per_seed = " ".join(f"{v / 1e9:6.2f}" for v in table[name])
        ratio = np.mean(table[name]) / np.mean(table[ref])
        print(
            f"  {name:<26} {np.mean(table[name]) / 1e9:8.3f} G {np.mean(late[name]) / 1e9:8.3f} G"
            f" {per_seed:<30} {ratio:6.3f}"
        )
    for name, c in notes.items():
        print(f"  {name}: flown candidates {dict(c)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer slots and seeds")
    args = parser.parse_args()
    quick = args.quick
    print(
        f"python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs"
        f"{', quick' if quick else ''}; load average {os.getloadavg()[0]:.1f}"
    )
    small = ScenarioConfig().replace(**MOVING)
    big = ScenarioConfig(n_maps=6, n_ues=100).replace(**MOVING)
    bench_rh_time(small, slots=15 if quick else 40, cold_slots=4 if quick else 10, label="paper")
    bench_rh_time(big, slots=4 if quick else 12, cold_slots=2 if quick else 4, label="large")
    bench_snapshot(2 if quick else 5)
    bench_centralized_time(5 if quick else 20)
    bench_quality([0] if quick else [0, 1, 2], 60 if quick else 100)


if __name__ == "__main__":
    main()
