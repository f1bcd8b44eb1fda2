"""Scale benchmark: the environment at (M, K) = (3, 25), (6, 100), (20, 1000).

    python3 benchmarks/scale.py                      # every table, this tree
    python3 benchmarks/scale.py --quick              # fewer steps and repeats
    python3 benchmarks/scale.py --against ../before  # the same tables for another checkout too

Tables (one function each, so that more can be added):

* :func:`env_table`: ``VectorEnv`` agent-steps/s at 256 envs with static UEs and
  with moving ones (group random waypoint), and their ratio;
* :func:`reset_table`: wall time of ``reset`` at (20, 1000) with 256 envs.

``--against DIR`` runs every measurement of this tree and of ``DIR`` alternately,
each in a fresh process whose ``PYTHONPATH`` is that tree (the trick of
``benchmarks/run.py --against``; its helper times ``bench_env`` only, so the
child here runs this file's own functions against the other tree's ``mapopt``).
Timings are the best of the repeats; compare only numbers of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

SIZES = ((3, 25), (6, 100), (20, 1000))
NUM_ENVS = 256


def _config(n_maps: int, n_ues: int, moving: bool):
    from mapopt import ScenarioConfig

    cfg = ScenarioConfig(n_maps=n_maps, n_ues=n_ues)
    if moving:
        cfg = cfg.replace(**{"mobility.model": "group_random_waypoint"})
    return cfg


def env_rate(n_maps: int, n_ues: int, moving: bool, num_envs: int, steps: int, repeats: int):
    """Best agent-steps/s of ``steps`` hover steps of a ``VectorEnv`` (after 2 warm-up steps)."""
    import numpy as np

    from mapopt.env import VectorEnv

    env = VectorEnv(_config(n_maps, n_ues, moving), num_envs)
    env.reset(seed=0)
    acts = np.full((num_envs, n_maps), 6)
    for _ in range(2):
        env.step(acts)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            env.step(acts)
        best = min(best, time.perf_counter() - start)
    return steps * num_envs * n_maps / best


def reset_seconds(n_maps: int, n_ues: int, num_envs: int, repeats: int) -> float:
    """Best wall time of ``VectorEnv.reset`` (static UEs: the clustering at reset is the same)."""
    from mapopt.env import VectorEnv

    env = VectorEnv(_config(n_maps, n_ues, False), num_envs)
    best = float("inf")
    for seed in range(repeats):
        start = time.perf_counter()
        env.reset(seed=seed)
        best = min(best, time.perf_counter() - start)
    return best


_FUNCTIONS = {"env_rate": env_rate, "reset_seconds": reset_seconds}


def _measure(tree: Path | None, name: str, *args) -> float:
    """``_FUNCTIONS[name](*args)`` here (``tree`` None) or in a fresh process on ``tree``."""
    if tree is None:
        return float(_FUNCTIONS[name](*args))
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps([name, *args])],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
    )
    return float(out.stdout.strip().splitlines()[-1])


def _steps(n_ues: int, quick: bool) -> tuple[int, int]:
    """(steps, repeats) of one env row: at least 10 steps, so that a moving row includes
    the full re-clustering that ``reward.target_full_refresh_period_slots`` = 10 makes."""
    if quick or n_ues > 100:
        return 10, 1
    return 30, 3


def env_table(trees: dict[str, Path | None], quick: bool, sizes=SIZES) -> dict:
    """Static and moving agent-steps/s at ``NUM_ENVS`` envs per size, and moving / static."""
    rows = {}
    print(f"== VectorEnv agent-steps/s, {NUM_ENVS} envs (best of 3 runs of 30 steps; 1 of 10")
    print("   steps at K > 100 or with --quick; moving: group random waypoint) ==")
    print(f"{'tree':8s} {'(M, K)':>10s} {'static':>10s} {'moving':>10s} {'moving/static':>14s}")
    for m, k in sizes:
        steps, repeats = _steps(k, quick)
        for label, tree in trees.items():
            static = _measure(tree, "env_rate", m, k, False, NUM_ENVS, steps, repeats)
            moving = _measure(tree, "env_rate", m, k, True, NUM_ENVS, steps, repeats)
            rows[(label, m, k)] = (static, moving)
            print(
                f"{label:8s} {str((m, k)):>10s} {static:10.0f} {moving:10.0f} "
                f"{moving / static:14.3f}",
                flush=True,
            )
        if len(trees) > 1:
            (a, b) = list(trees)[:2]
            sa, ma = rows[(a, m, k)]
            sb, mb = rows[(b, m, k)]
            print(
                f"{'':8s} {str((m, k)):>10s} {a}/{b}: static {sa / sb:.2f}x, moving {ma / mb:.2f}x"
            )
    return rows


def reset_table(
    trees: dict[str, Path | None], quick: bool, size=(20, 1000), num_envs: int = NUM_ENVS
) -> dict:
    """Wall time of ``reset`` at ``size`` with ``num_envs`` envs, per tree."""
    repeats = 1 if quick else 3
    rows = {}
    print(f"== reset at (M, K) = {size}, {num_envs} envs (best of {repeats}) ==")
    for label, tree in trees.items():
        seconds = _measure(tree, "reset_seconds", *size, num_envs, repeats)
        rows[label] = seconds
        print(
            f"{label:8s} {seconds:8.2f} s  ({seconds / num_envs * 1e3:.1f} ms per env)", flush=True
        )
    if len(trees) > 1:
        (a, b) = list(trees)[:2]
        print(f"{a}/{b}: {rows[a] / rows[b]:.3f}x the time")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--against", type=Path, default=None, help="another checkout to time too")
    parser.add_argument(
        "--against-sizes",
        default="3x25,6x100",
        help="sizes MxK whose env rows --against also times (default: 3x25,6x100)",
    )
    parser.add_argument(
        "--against-reset-envs",
        type=int,
        default=16,
        help="envs of the other tree's reset at (20, 1000) (default 16: it may take minutes)",
    )
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        name, *rest = json.loads(args.child)
        print(_FUNCTIONS[name](*rest))
        return
    here: dict[str, Path | None] = {"this": None}
    env_table(here, args.quick)
    reset_table(here, args.quick)
    if args.against is not None:
        if not (args.against / "mapopt" / "env").is_dir():
            parser.error(f"--against {args.against}: not a mapopt checkout")
        both = {"this": Path(__file__).resolve().parents[1], "other": args.against.resolve()}
        sizes = [tuple(int(v) for v in s.split("x")) for s in args.against_sizes.split(",")]
        env_table(both, args.quick, sizes)
        reset_table(both, args.quick, num_envs=args.against_reset_envs)


if __name__ == "__main__":
    main()
