"""LoS share by elevation angle over generated cities, against Al-Hourani's S-curve.

python3 studies/city_los.py [--cities 4] [--links 10000] [--out docs/figures]

For each environment of ``mapopt.city.CITY_ENVIRONMENTS`` (ITU-R P.1410's
``(alpha, beta, gamma)``) the share of links in line of sight, by geometry
(``mapopt.city.los_mask``), per 5 degree bin of elevation, beside the closed form
``1 / (1 + a exp(-b (theta - a)))`` with the environment's ``(a, b)`` of
``mapopt.config.ENVIRONMENT_PRESETS`` (Al-Hourani, Kandeepan, Lardner, IEEE WCL 2014,
whose S-curve was fitted to LoS in such cities). Writes ``city_los_validation.png`` and
``city_los_validation.csv`` and prints the largest absolute difference per environment.

The sampling, fixed before the first result was seen:

- cities: ``--cities`` seeds (0, 1, ...) per environment; each a square of side
  ``400 m + 2 s`` with ``s = (5.3 gamma - 1.5 m) / tan(5 deg)``, the ground distance over
  which a link rising at 5 degrees from a UE stays below ``5.3 gamma`` (a Rayleigh draw
  exceeds it with probability ``exp(-14) = 8e-7``; the script checks that no roof does),
  so the part of every link that a building could block lies inside the city;
- ground users: uniform over the streets (outside every footprint) of the central
  400 m x 400 m square, at 1.5 m (``LinkConfig.ue_height_m``);
- aerial ends: elevation uniform in [5, 90] degrees, azimuth uniform, altitude uniform in
  [100, 1000] m (Al-Hourani's low-altitude platforms), at the ground distance that gives
  that elevation; ``--links`` links per city, all drawn from one seeded generator;
- per bin: the share of links in LoS with its Wilson 95 % interval; the closed form is
  averaged over the same links' angles (the S-curve is not linear within a bin).

Added after the first results showed gaps of up to 0.36 (the sampling above unchanged):
the column ``itu_p1410_formula``, ITU-R P.1410's statistical LoS probability of the same
links (:func:`itu_formula`), the model the S-curve was fitted to; it tells a fault of the
fit from a difference between that model's geometry and a city's (docs/city.md).

Below 5 degrees the cities would have to be several times larger (``s`` grows as
``1 / tan``); those angles are left out.
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from mapopt.channel import los_probability
from mapopt.city import CITY_ENVIRONMENTS, generate_city, inside_buildings, los_mask
from mapopt.config import ENVIRONMENT_PRESETS

ROOT = Path(__file__).resolve().parents[1]
UE_HEIGHT_M = 1.5
CENTRE_M = 400.0
MIN_ELEVATION_DEG = 5.0
ALTITUDE_RANGE_M = (100.0, 1000.0)
TALLEST_IN_GAMMA = 5.3
BINS_DEG = np.arange(MIN_ELEVATION_DEG, 90.0 + 1e-9, 5.0)


def street_points(city, rng: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
    """``n`` points uniform over the streets of the square [lo, hi]^2 (rejection)."""
    out = np.empty((0, 2))
    while len(out) < n:
        draw = rng.uniform(lo, hi, (2 * n, 2))
        out = np.vstack([out, draw[~inside_buildings(city, draw)]])
    return out[:n]


def itu_formula(environment: str, ground_m: np.ndarray, altitude_m: np.ndarray) -> np.ndarray:
    """ITU-R P.1410's statistical LoS probability of a link (the formula the S-curve fits).

    ``prod_{n=0..m} [1 - exp(-(h_tx - (n + 1/2) (h_tx - h_rx) / (m + 1))^2 / (2 gamma^2))]``
    with ``m = floor(r sqrt(alpha beta) / 1000 - 1)`` buildings met over the ground
    distance ``r``, evenly spaced, the first half a spacing from the ground user.
    """
    alpha, beta, gamma = CITY_ENVIRONMENTS[environment]
    m = np.floor(ground_m * math.sqrt(alpha * beta) / 1000.0 - 1.0).astype(int)
    p = np.ones_like(ground_m)
    for n in range(int(m.max()) + 1):
        ray = altitude_m - (n + 0.5) * (altitude_m - UE_HEIGHT_M) / np.maximum(m + 1, 1)
        p = np.where(n <= m, p * (1 - np.exp(-(ray**2) / (2 * gamma**2))), p)
    return p


def sample_links(environment: str, seed: int, n_links: int) -> tuple[np.ndarray, ...]:
    """(elevation in degrees, LoS, ITU-R P.1410 formula) of ``n_links`` links over the city
    of ``seed``."""
    gamma = CITY_ENVIRONMENTS[environment][2]
    reach = (TALLEST_IN_GAMMA * gamma - UE_HEIGHT_M) / math.tan(math.radians(MIN_ELEVATION_DEG))
    side = CENTRE_M + 2 * reach
    city = generate_city(environment, side, seed=seed)
    if city.heights_m.max() >= TALLEST_IN_GAMMA * gamma:
        raise RuntimeError(f"{environment} seed {seed}: a roof above {TALLEST_IN_GAMMA} gamma")
    rng = np.random.default_rng(1000 + seed)
    half = side / 2
    ues = street_points(city, rng, n_links, half - CENTRE_M / 2, half + CENTRE_M / 2)
    elevation = rng.uniform(MIN_ELEVATION_DEG, 90.0, n_links)
    azimuth = rng.uniform(0.0, 2 * math.pi, n_links)
    altitude = rng.uniform(*ALTITUDE_RANGE_M, n_links)
    ground = (altitude - UE_HEIGHT_M) / np.tan(np.radians(elevation))
    aerial = np.c_[
        ues[:, 0] + ground * np.cos(azimuth), ues[:, 1] + ground * np.sin(azimuth), altitude
    ]
    rx = np.c_[ues, np.full(n_links, UE_HEIGHT_M)]
    return elevation, los_mask(city, aerial, rx), itu_formula(environment, ground, altitude)


def wilson(k: np.ndarray, n: np.ndarray, z: float = 1.96) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial share ``k / n``."""
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    return centre - half, centre + half


def study(n_cities: int, n_links: int) -> list[dict]:
    rows = []
    for environment in CITY_ENVIRONMENTS:
        start = time.perf_counter()
        parts = [sample_links(environment, seed, n_links) for seed in range(n_cities)]
        elevation = np.concatenate([p[0] for p in parts])
        los = np.concatenate([p[1] for p in parts])
        preset = ENVIRONMENT_PRESETS[environment]
        closed = los_probability(elevation, preset["los_a"], preset["los_b"])
        itu = np.concatenate([p[2] for p in parts])
        which = np.clip(np.digitize(elevation, BINS_DEG) - 1, 0, len(BINS_DEG) - 2)
        n = np.bincount(which, minlength=len(BINS_DEG) - 1).astype(float)
        k = np.bincount(which, weights=los, minlength=len(BINS_DEG) - 1)
        model = np.bincount(which, weights=closed, minlength=len(BINS_DEG) - 1) / n
        formula = np.bincount(which, weights=itu, minlength=len(BINS_DEG) - 1) / n
        ci_lo, ci_hi = wilson(k, n)
        for b in range(len(BINS_DEG) - 1):
            rows.append(
                {
                    "environment": environment,
                    "angle_lo_deg": BINS_DEG[b],
                    "angle_hi_deg": BINS_DEG[b + 1],
                    "n_links": int(n[b]),
                    "simulated_share": k[b] / n[b],
                    "ci95_lo": ci_lo[b],
                    "ci95_hi": ci_hi[b],
                    "closed_form": model[b],
                    "difference": k[b] / n[b] - model[b],
                    "itu_p1410_formula": formula[b],
                }
            )
        worst = max(
            (r for r in rows if r["environment"] == environment), key=lambda r: abs(r["difference"])
        )
        print(
            f"{environment:12s} links {los.size:6d}  max |sim - closed| = "
            f"{abs(worst['difference']):.3f} at {worst['angle_lo_deg']:.0f}-"
            f"{worst['angle_hi_deg']:.0f} deg  ({time.perf_counter() - start:.1f} s)"
        )
    return rows


def write(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with open(out / "city_los_validation.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for r in rows:
            writer.writerow({k: f"{v:.4f}" if isinstance(v, float) else v for k, v in r.items()})
    fig, axes = plt.subplots(2, 2, figsize=(9, 7), sharex=True, sharey=True)
    for ax, environment in zip(axes.ravel(), CITY_ENVIRONMENTS, strict=True):
        sel = [r for r in rows if r["environment"] == environment]
        mid = np.array([(r["angle_lo_deg"] + r["angle_hi_deg"]) / 2 for r in sel])
        sim = np.array([r["simulated_share"] for r in sel])
        lo = np.array([r["ci95_lo"] for r in sel])
        hi = np.array([r["ci95_hi"] for r in sel])
        preset = ENVIRONMENT_PRESETS[environment]
        theta = np.linspace(MIN_ELEVATION_DEG, 90.0, 200)
        ax.plot(
            theta,
            los_probability(theta, preset["los_a"], preset["los_b"]),
            "k-",
            label=f"S-curve, a={preset['los_a']}, b={preset['los_b']}",
        )
        itu = np.array([r["itu_p1410_formula"] for r in sel])
        ax.plot(mid, itu, "--", color="C1", label="ITU-R P.1410 formula, same links")
        ax.fill_between(mid, lo, hi, color="C0", alpha=0.3, label="geometry, 95 % band")
        ax.plot(mid, sim, "o", color="C0", ms=4, label="geometry, share per 5 deg bin")
        alpha, beta, gamma = CITY_ENVIRONMENTS[environment]
        worst = max(abs(r["difference"]) for r in sel)
        ax.set_title(
            f"{environment} ({alpha:g}, {beta:g}/km$^2$, {gamma:g} m): max |diff| {worst:.3f}",
            fontsize=9,
        )
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        # the legend where the curves are not: low angles are all NLoS among highrises
        ax.legend(loc="upper left" if environment == "highrise" else "lower right", fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("elevation angle (deg)")
    for ax in axes[:, 0]:
        ax.set_ylabel("LoS probability")
    fig.suptitle(
        "LoS by geometry over ITU-R P.1410 cities vs Al-Hourani's closed form", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(out / "city_los_validation.png", dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cities", type=int, default=4, help="cities (seeds) per environment")
    parser.add_argument("--links", type=int, default=10000, help="links per city")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    write(study(args.cities, args.links), args.out)


if __name__ == "__main__":
    main()
