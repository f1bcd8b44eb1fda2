"""Time of mapopt.city.los_mask for 20 MAPs x 1000 UEs (20 000 links) on one core.

python3 benchmarks/city_los.py [--repeats 30] [--backends numba numpy]

For each environment (ITU-R P.1410's generated city, seed 0) over a 200 m and a 1000 m
square: 20 MAPs uniform over the area at altitudes uniform in [10, 120] m (the zone of
``ScenarioConfig``), 1000 UEs uniform over its streets at 1.5 m, one seeded draw; the
``(20, 1, 3)`` MAPs against the ``(1, 1000, 3)`` UEs. Prints the median and the fastest of
``--repeats`` calls (after one warm-up call, which compiles or loads the numba kernel) in
ms and the median's ratio to issue 26's 5 ms target. Threads are limited to one before
numpy and numba load. Compare only numbers of one run: the machine's load moves them.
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


def links(city, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    side = city.area_size_m
    maps = np.c_[rng.uniform(0, side, (20, 2)), rng.uniform(10.0, 120.0, 20)]
    ues = np.empty((0, 2))
    while len(ues) < 1000:
        draw = rng.uniform(0, side, (2000, 2))
        ues = np.vstack([ues, draw[~inside_buildings(city, draw)]])
    ues = np.c_[ues[:1000], np.full(1000, 1.5)]
    return maps[:, None, :], ues[None, :, :]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--backends", nargs="+", default=["numba", "numpy"])
    args = parser.parse_args()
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
