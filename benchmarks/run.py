"""Speed benchmarks of the shared model and the environment (not timed tests).

Run from the repository root::

    python3 benchmarks/run.py            # everything, a few minutes
    python3 benchmarks/run.py --quick    # fewer repetitions
    python3 benchmarks/run.py --against ../other-checkout   # this tree vs another, same run
    python3 benchmarks/run.py --presets  # paper against realistic preset, same run

Prints absolute figures and ratios. ``docs/performance.md`` records a run.
``--against DIR`` times the batched step at 256 envs of this tree and of the
checkout in ``DIR`` in alternating child processes (so both see the same machine
load) and prints the median of each and their ratio.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import os
import platform
import pstats
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mapopt import ScenarioConfig, evaluate_snapshot
from mapopt.env import VectorEnv


def _best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_env(
    num_envs_list: list[int], steps: int, repeats: int, config: ScenarioConfig | None = None
) -> dict[int, float]:
    """Agent-steps per second of VectorEnv on the paper's scenario (or ``config``), random
    moves.

    Rewards, observations, clustering and the automatic resets are included.
    """
    cfg = ScenarioConfig() if config is None else config
    rates: dict[int, float] = {}
    for b in num_envs_list:
        env = VectorEnv(cfg, num_envs=b)
        env.reset(seed=0)
        acts = np.random.default_rng(0).integers(0, 7, (steps, b, cfg.n_maps))

        def run(env=env, acts=acts) -> None:
            for a in acts:
                env.step(a)

        run()  # warm-up
        seconds = _best_of(run, repeats)
        rates[b] = steps * b * cfg.n_maps / seconds
        print(
            f"VectorEnv num_envs={b:5d}: {rates[b]:10.0f} agent-steps/s "
            f"({seconds / steps * 1e3:7.3f} ms per batched step, "
            f"{rates[b] / rates[num_envs_list[0]]:5.1f}x num_envs={num_envs_list[0]})"
        )
    return rates


def profile_env(num_envs: int, steps: int) -> str:
    """Where the time of one batched step goes (cProfile, cumulative)."""
    env = VectorEnv(num_envs=num_envs)
    env.reset(seed=0)
    acts = np.random.default_rng(1).integers(0, 7, (steps, num_envs, 3))
    prof = cProfile.Profile()
    prof.enable()
    for a in acts:
        env.step(a)
    prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out).strip_dirs()
    stats.sort_stats("cumulative").print_stats(r"core|network|scenario|targets|kinematics", 14)
    return out.getvalue()


def bench_snapshot(ue_counts: list[int], repeats: int) -> None:
    """evaluate_snapshot wall time against the number of UEs (M = 3)."""
    rng = np.random.default_rng(0)
    maps = np.array([[50.0, 50.0, 30.0], [150.0, 60.0, 40.0], [100.0, 150.0, 35.0]])
    base = None
    for k in ue_counts:
        ues = rng.uniform(0, 200, (k, 2))
        demand = np.full(k, 1e9)
        gen = np.random.default_rng(1)
        n = max(1, 2000 // k)

        def run(ues=ues, demand=demand, gen=gen, n=n) -> None:
            for _ in range(n):
                evaluate_snapshot(maps, ues, demand, rng=gen)

        seconds = _best_of(run, repeats) / n
        base = seconds if base is None else base
        print(
            f"evaluate_snapshot K={k:5d}: {seconds * 1e6:9.1f} us per call "
            f"({seconds / base:6.2f}x K={ue_counts[0]}, {seconds / k * 1e9:8.1f} ns per UE)"
        )


def _child_rate(tree: Path, num_envs: int, steps: int) -> float:
    """Agent-steps/s of one ``bench_env`` run of the code in ``tree``, in a fresh process."""
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "from benchmarks.run import bench_env;"
        "import contextlib, io;"
        "buf = io.StringIO();"
        "ctx = contextlib.redirect_stdout(buf);"
        "ctx.__enter__();"
        "r = bench_env([int(sys.argv[2])], int(sys.argv[3]), 1)[int(sys.argv[2])];"
        "ctx.__exit__(None, None, None);"
        "print(r)"
    )
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(
        [sys.executable, "-c", code, str(tree), str(num_envs), str(steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
    )
    return float(out.stdout.strip().splitlines()[-1])


def compare_trees(other: Path, num_envs: int, steps: int, rounds: int) -> float:
    """Median agent-steps/s of this tree over ``other``'s, measured alternately."""
    here = Path(__file__).resolve().parents[1]
    mine, theirs = [], []
    for _ in range(rounds):
        mine.append(_child_rate(here, num_envs, steps))
        theirs.append(_child_rate(other.resolve(), num_envs, steps))
    a, b = statistics.median(mine), statistics.median(theirs)
    print(f"this tree:  median {a:10.0f} agent-steps/s over {rounds} runs (num_envs={num_envs})")
    print(f"other tree: median {b:10.0f} agent-steps/s over {rounds} runs ({other})")
    print(f"ratio this / other: {a / b:.3f}")
    return a / b


def preset_configs() -> dict[str, ScenarioConfig]:
    """The configurations of :func:`compare_presets`: the paper preset, the paper with
    distance-correlated shadowing and the MBS band shared (issue 12's benchmark), the paper
    with shadowing as a field over positions, and the realistic preset (those two and the
    TR 36.777 air-to-ground channel)."""
    paper = ScenarioConfig.preset("paper")
    shared = paper.replace(
        **{"link.shadowing_correlation": "distance", "mbs.bandwidth_mode": "shared"}
    )
    return {
        "paper": paper,
        "paper+shadowing+mbs-share": shared,
        "paper+shadowing-field": paper.replace(**{"link.shadowing_correlation": "field"}),
        "realistic": ScenarioConfig.preset("realistic"),
    }


def compare_presets(num_envs: int, steps: int, rounds: int) -> dict[str, float]:
    """Median agent-steps/s of each of :func:`preset_configs`, timed in alternation in one
    process (each round times every configuration once), and its ratio to the paper's."""
    configs = preset_configs()
    rates: dict[str, list[float]] = {name: [] for name in configs}
    quiet = io.StringIO()
    for _ in range(rounds):
        for name, cfg in configs.items():
            with contextlib.redirect_stdout(quiet):  # bench_env prints each rate
                rates[name].append(bench_env([num_envs], steps, 1, cfg)[num_envs])
    medians = {name: statistics.median(r) for name, r in rates.items()}
    for name, rate in medians.items():
        print(
            f"{name:28s} median {rate:10.0f} agent-steps/s over {rounds} rounds "
            f"(num_envs={num_envs}), {rate / medians['paper']:.3f}x the paper preset"
        )
    return medians


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repetitions")
    parser.add_argument(
        "--against",
        type=Path,
        metavar="DIR",
        help="compare the batched step at 256 envs with the checkout in DIR, alternating",
    )
    parser.add_argument("--rounds", type=int, default=7, help="alternations for --against")
    parser.add_argument(
        "--presets",
        action="store_true",
        help="only the batched step at 256 envs of the paper and realistic presets, alternating",
    )
    args = parser.parse_args()
    if args.presets:
        compare_presets(256, 100 if args.quick else 300, 3 if args.quick else args.rounds)
        return
    if args.against is not None:
        if not (args.against / "mapopt" / "env").is_dir():
            parser.error(f"--against {args.against}: not a mapopt checkout")
        compare_trees(args.against, 256, 100 if args.quick else 300, args.rounds)
        return
    steps, repeats = (100, 2) if args.quick else (300, 3)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} CPUs")
    print("== environment throughput (paper scenario: M = 3, K = 25) ==")
    bench_env([1, 64, 256, 1024], steps, repeats)
    print("== evaluate_snapshot against K (M = 3, one channel draw) ==")
    bench_snapshot([25, 100, 1000], repeats + 2)
    print("== presets: batched step at 256 envs, alternating (ratio to the paper preset) ==")
    compare_presets(256, steps, repeats)
    print("== profile of VectorEnv.step, num_envs = 256 (cumulative, mapopt functions) ==")
    print(profile_env(256, steps))


if __name__ == "__main__":
    main()
