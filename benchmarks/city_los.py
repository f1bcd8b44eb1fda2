"""Time of mapopt.city.los_mask for 20 MAPs x 1000 UEs (20 000 links) on one core.

python3 benchmarks/city_los.py [--repeats 30] [--backends numba numpy]
python3 benchmarks/city_los.py --env [--rounds 7] [--steps 200]

For each environment (ITU-R P.1410's generated city, seed 0) over a 200 m and a 1000 m
square: 20 MAPs uniform over the area at altitudes uniform in [10, 120] m (the zone of
``ScenarioConfig``), 1000 UEs uniform over its streets at 1.5 m, one seeded draw; the
``(20, 1, 3)`` MAPs against the ``(1, 1000, 3)`` UEs. Prints the median and the fastest of
``--repeats`` calls (after one warm-up call, which compiles or loads the numba kernel) in
ms and the median's ratio to issue 26's 5 ms target. Threads are limited to one before
numpy and numba load. Compare only numbers of one run: the machine's load moves them.

``--env``: the environment's batched step instead, at (M, K) = (3, 25) and 256
environments, the ``paper`` preset against the ``city`` preset (the same with the generated
city: LoS by geometry, MAP moves checked against the buildings), each also with moving UEs
(group random waypoint: every UE step checked too). The configurations are timed in
alternation, ``--rounds`` times (one reset, 10 warm-up steps, then ``--steps`` timed steps
of seeded random moves each); it prints the median agent-steps per second of each and the
city's ratio to the paper's, against issue 26's target of at least 0.5.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from mapopt.city import CITY_ENVIRONMENTS, generate_city, inside_buildings, los_mask  # noqa: E402

TARGET_MS = 5.0
#: Issue 26: the city preset's environment step keeps at least this share of the paper's.
TARGET_ENV_RATIO = 0.5


def links(city, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    side = city.area_size_m
    maps = np.c_[rng.uniform(0, side, (20, 2)), rng.uniform(10.0, 120.0, 20)]
    ues = np.empty((0, 2))
    while len(ues) < 1000:
        draw = rng.uniform(0, side, (2000, 2))
        ues = np.vstack([ues, draw[~inside_buildings(city, draw)]])
    ues = np.c_[ues[:1000], np.full(1000, 1.5)]
    return maps[:, None, :], ues[None, :, :]


def env_rate(config, num_envs: int, steps: int) -> float:
    """Agent-steps per second of one timed stretch of ``VectorEnv(config, num_envs)``."""
    from mapopt.env import VectorEnv

    env = VectorEnv(config, num_envs=num_envs)
    env.reset(seed=0)
    moves = np.random.default_rng(0).integers(0, 7, (steps + 10, num_envs, config.n_maps))
    for action in moves[:10]:  # warm-up: the numba kernels, the caches
        env.step(action)
    start = time.perf_counter()
    for action in moves[10:]:
        env.step(action)
    return steps * num_envs * config.n_maps / (time.perf_counter() - start)


def bench_env(rounds: int, steps: int, num_envs: int = 256) -> None:
    from mapopt import ScenarioConfig

    moving = {"mobility.model": "group_random_waypoint"}
    configs = {
        "paper": ScenarioConfig.preset("paper"),
        "city": ScenarioConfig.preset("city"),
        "paper, moving UEs": ScenarioConfig.preset("paper").replace(**moving),
        "city, moving UEs": ScenarioConfig.preset("city").replace(**moving),
    }
    rates: dict[str, list[float]] = {name: [] for name in configs}
    for _ in range(rounds):
        for name, cfg in configs.items():
            rates[name].append(env_rate(cfg, num_envs, steps))
    median = {name: float(np.median(r)) for name, r in rates.items()}
    print(
        f"VectorEnv step, (M, K) = (3, 25), num_envs = {num_envs}, {steps} steps, "
        f"median of {rounds} alternating rounds; load average {os.getloadavg()[0]:.2f}"
    )
    for name, rate in median.items():
        step_ms = 1e3 * num_envs * 3 / rate
        print(f"{name:18s} {rate:10.0f} agent-steps/s ({step_ms:6.2f} ms per batched step)")
    for base, city in (("paper", "city"), ("paper, moving UEs", "city, moving UEs")):
        ratio = median[city] / median[base]
        verdict = "meets" if ratio >= TARGET_ENV_RATIO else "misses"
        print(f"{city} / {base}: {ratio:.3f} ({verdict} the target >= {TARGET_ENV_RATIO:g})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--backends", nargs="+", default=["numba", "numpy"])
    parser.add_argument("--env", action="store_true", help="the environment step instead")
    parser.add_argument("--rounds", type=int, default=7, help="alternations of --env")
    parser.add_argument("--steps", type=int, default=200, help="timed steps per --env round")
    args = parser.parse_args()
    if args.env:
        bench_env(args.rounds, args.steps)
        return
    print(f"load average {os.getloadavg()[0]:.2f}; {args.repeats} calls each")
    print(
        f"{'environment':12s} {'area':>6s} {'backend':7s} {'median ms':>9s} {'min ms':>7s} "
        f"{'x target':>8s} {'LoS share':>9s}"
    )
    for environment in CITY_ENVIRONMENTS:
        for side in (200.0, 1000.0):
            city = generate_city(environment, side, seed=0)
            tx, rx = links(city, np.random.default_rng(0))
            for backend in args.backends:
                mask = los_mask(city, tx, rx, backend=backend)  # warm-up (compiles numba)
                times = []
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    los_mask(city, tx, rx, backend=backend)
                    times.append(time.perf_counter() - start)
                median = 1e3 * float(np.median(times))
                print(
                    f"{environment:12s} {side:6.0f} {backend:7s} {median:9.2f} "
                    f"{1e3 * min(times):7.2f} {median / TARGET_MS:8.2f} {mask.mean():9.3f}"
                )


if __name__ == "__main__":
    main()
