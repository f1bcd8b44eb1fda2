"""Per-slot decision time of the centralized benchmark at scale (not a timed test).

Run from the repository root::

    python3 benchmarks/scale_planners.py                    # (3, 25), (6, 100), (20, 1000)
    python3 benchmarks/scale_planners.py --sizes 20x1000 --slots 10
    python3 benchmarks/scale_planners.py --search astar     # networkx A* instead

Each size runs one seeded episode of moving UEs (group random waypoint at
0.8 m/s) with ``CentralizedPlanner(tau_c=1)``, which re-clusters and re-plans
every slot, and prints the decision time of slot 0 and the median and maximum
of the later slots, as wall time (what a deployment sees) and as process CPU
time (what the planner itself costs when other jobs share the cores). Slot 0
is reported apart: it plans every MAP's path from the initial deployment, and
it is where one-off costs (library loading, caches) would show.
:func:`centralized_decision_times` returns the same figures for other scripts
(``benchmarks/scale.py`` tabulates every planner).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from baselines.centralized import SEARCHES, CentralizedPlanner  # noqa: E402
from benchmarks.scale import MOVING, SIZES, CpuTimed, parse_size  # noqa: E402
from mapopt import ScenarioConfig  # noqa: E402
from mapopt.planning import rollout  # noqa: E402


def centralized_decision_times(
    n_maps: int, n_ues: int, slots: int = 20, seed: int = 0, tau_c: int = 1, **options
) -> dict[str, float]:
    """Decision time in seconds of ``CentralizedPlanner(tau_c, **options)`` on moving UEs.

    Returns ``slot0_wall_s``, ``median_wall_s``, ``max_wall_s`` (slots 1 on),
    the same three as ``*_cpu_s`` (process CPU time), and ``slots``.
    """
    if slots < 2:
        raise ValueError(f"slots={slots!r} is invalid: must be an integer >= 2")
    cfg = ScenarioConfig().replace(n_maps=n_maps, n_ues=n_ues, **MOVING)
    timed = CpuTimed(CentralizedPlanner(tau_c=tau_c, **options))
    run = rollout(timed, cfg, seed=seed, steps=slots)
    wall, cpu = np.asarray(run.decision_s), np.asarray(timed.cpu_s)
    out: dict[str, float] = {"slots": float(slots)}
    for kind, t in (("wall", wall), ("cpu", cpu)):
        out[f"slot0_{kind}_s"] = float(t[0])
        out[f"median_{kind}_s"] = float(np.median(t[1:]))
        out[f"max_{kind}_s"] = float(np.max(t[1:]))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=list(SIZES), metavar="MxK")
    parser.add_argument("--slots", type=int, default=20, help="slots per episode (>= 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--search", choices=SEARCHES, default="dijkstra")
    args = parser.parse_args(argv)
    if args.slots < 2:
        parser.error(f"--slots {args.slots} is invalid: must be >= 2")
    print(f"[centralized, tau_c = 1, search={args.search}, moving UEs, {args.slots} slots]")
    print(
        f"  {'(M, K)':<11} {'slot 0 wall':>12} {'median wall':>12} {'max wall':>10}"
        f" {'slot 0 CPU':>11} {'median CPU':>11}"
    )
    for m, k in args.sizes:
        r = centralized_decision_times(m, k, args.slots, args.seed, search=args.search)
        print(
            f"  {f'({m}, {k})':<11} {1e3 * r['slot0_wall_s']:9.1f} ms"
            f" {1e3 * r['median_wall_s']:9.1f} ms {1e3 * r['max_wall_s']:7.1f} ms"
            f" {1e3 * r['slot0_cpu_s']:8.1f} ms {1e3 * r['median_cpu_s']:8.1f} ms",
            flush=True,
        )


if __name__ == "__main__":
    main()
