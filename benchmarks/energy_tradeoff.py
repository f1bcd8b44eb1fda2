"""Rate-energy trade-off of the receding-horizon optimizer (issue 12, item 4; not a test).

The optimizer maximises delivered bits minus ``energy_weight_bits_per_j`` times the
propulsion joules of its MAPs (``RecedingHorizonSettings``, docs/model.md section 19).
This sweeps that weight on the paper's moving scenario (M = 3, K = 25, group random
waypoint at 0.8 m/s) through the harness (``evaluation.harness.run_sweep``, policy
strings ``receding-horizon:energy_weight_bits_per_j=W``), beside hover and the
centralized benchmark (tau_c = 1), every policy on the same seeded realisations, and
writes a CSV and a PNG: the time-averaged sum-rate (Mbps) against the propulsion energy
per MAP over the episode (kJ), with 95 % confidence intervals over runs on both axes.
Run from the repository root::

    python3 benchmarks/energy_tradeoff.py            # 5 runs x 100 slots, about 14 min
    python3 benchmarks/energy_tradeoff.py --quick    # 2 runs x 10 slots, a smoke test
    python3 benchmarks/energy_tradeoff.py --figure docs/figures/energy_tradeoff.png

The runs go to ``runs/energy_tradeoff_<runs>x<steps>_seed<seed>`` (``--out``), where an
interrupted sweep resumes; the figure and the CSV (same name, ``.csv``) to ``--figure``,
by default into that directory. The table of docs/model.md section 19 ("Rate-energy
trade-off (measured)") comes from the CSV of the default run. The time is that of
one core of the development machine: at weights of 1e7 and more IPOPT needs several
times the iterations of weight 0 (the cheapest moves lie on the C5 sphere, at full
speed, in any direction), so those runs take 2-3 times as long.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evaluation.harness import Scores, run_sweep  # noqa: E402
from evaluation.plots import legend_right, new_figure, save_png  # noqa: E402
from evaluation.store import load_run  # noqa: E402
from mapopt import ScenarioConfig  # noqa: E402
from mapopt.energy import level_flight_power_w  # noqa: E402
from mapopt.units import BITS_PER_MBIT, J_PER_KJ  # noqa: E402

#: Energy weights of the sweep (bits per joule). A planner delivers about 20 Gbps with
#: 3 x 168 W (about 40 Mbit/J), so 1e6 prices a joule at 2.5 % of what it carries and 1e8
#: above it; at 1e8 every MAP already flies at full horizontal speed with no climb.
WEIGHTS_BITS_PER_J = (0.0, 1e6, 3e6, 1e7, 3e7, 1e8)
#: The reference policies drawn beside the receding horizon.
REFERENCES = {"hover": "hover", "centralized": "centralized tau_c = 1"}
CSV_COLUMNS = (
    "policy",
    "energy_weight_bits_per_j",
    "sum_rate_mbps",
    "sum_rate_ci95_mbps",
    "energy_per_map_kj",
    "energy_per_map_ci95_kj",
    "mean_power_per_map_w",
    "mbit_per_j",
    "mbit_per_j_ci95",
    "horizontal_speed_mps",
    "climb_rate_mps",
    "altitude_m",
    "decision_ms",
    "solver_failures",
    "runs",
    "steps",
)


def scenario() -> ScenarioConfig:
    """The paper's moving scenario: M = 3, K = 25, group random waypoint at 0.8 m/s."""
    return ScenarioConfig().replace(**{"mobility.model": "group_random_waypoint"})


def rh_policy(weight_bits_per_j: float) -> str:
    """The policy string of the receding horizon at one weight (``1e+07`` reads as a float)."""
    return f"receding-horizon:energy_weight_bits_per_j={weight_bits_per_j:g}"


def motion(out: Path, policy: str, runs: int, config: ScenarioConfig) -> tuple[float, ...]:
    """Mean horizontal speed (m/s), mean climb rate (m/s, descents count 0) and mean
    altitude (m) of the MAPs over every slot of every run, from the stored positions."""
    dt = config.slot_duration_s
    speed, climb, height = [], [], []
    for r in range(runs):
        pos = load_run(out, policy, r, config=config)["map_positions_m"]  # (T+1, M, 3)
        step = np.diff(pos, axis=0)
        speed.append(np.hypot(step[..., 0], step[..., 1]).mean() / dt)
        climb.append(np.maximum(step[..., 2], 0.0).mean() / dt)
        height.append(pos[1:, :, 2].mean())
    return float(np.mean(speed)), float(np.mean(climb)), float(np.mean(height))


def rows(
    scores: dict[str, Scores], weights: dict[str, float | None], out: Path, runs: int, steps: int
) -> list[dict[str, object]]:
    """One CSV row per policy (the harness's scores plus the MAPs' motion)."""
    config = scenario()
    table = []
    for policy, s in scores.items():
        speed, climb, height = motion(out, policy, runs, config)
        table.append(
            {
                "policy": policy,
                "energy_weight_bits_per_j": "" if weights[policy] is None else weights[policy],
                "sum_rate_mbps": s.sum_rate_mbps,
                "sum_rate_ci95_mbps": s.ci95_mbps,
                "energy_per_map_kj": s.energy_per_map_kj,
                "energy_per_map_ci95_kj": s.energy_per_map_ci95_kj,
                "mean_power_per_map_w": 1e3
                * s.energy_per_map_kj
                / (steps * config.slot_duration_s),
                "mbit_per_j": None
                if s.bits_per_joule is None
                else s.bits_per_joule / BITS_PER_MBIT,
                "mbit_per_j_ci95": None
                if s.bits_per_joule_ci95 is None
                else s.bits_per_joule_ci95 / BITS_PER_MBIT,
                "horizontal_speed_mps": speed,
                "climb_rate_mps": climb,
                "altitude_m": height,
                "decision_ms": s.decision_ms,
                "solver_failures": s.solver_failures,
                "runs": runs,
                "steps": steps,
            }
        )
    return table


def write_csv(path: Path, table: list[dict[str, object]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in table:
            writer.writerow(
                {
                    k: "" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)
                    for k, v in row.items()
                }
            )


def _weight_label(weight: float) -> str:
    if weight == 0:
        return "0"
    mantissa, exponent = f"{weight:.0e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def figure(table: list[dict[str, object]], runs: int, steps: int, dt: float):
    """Sum-rate (Mbps) against energy per MAP (kJ), 95 % CIs both ways, weights labelled."""
    fig = new_figure(7.8, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    rh = [r for r in table if r["energy_weight_bits_per_j"] != ""]

    def err(rows_: list[dict[str, object]], key: str) -> np.ndarray:
        return np.array([np.nan if r[key] is None else r[key] for r in rows_], float)

    x = err(rh, "energy_per_map_kj")
    y = err(rh, "sum_rate_mbps")
    ax.plot(x, y, color="tab:green", lw=1.0, alpha=0.6, zorder=1)
    ax.errorbar(
        x,
        y,
        xerr=err(rh, "energy_per_map_ci95_kj"),
        yerr=err(rh, "sum_rate_ci95_mbps"),
        fmt="o",
        color="tab:green",
        ms=5,
        capsize=3,
        label="receding horizon, energy weight\n(labels: bits per joule)",
        zorder=3,
    )
    for xi, yi, r in zip(x, y, rh, strict=True):
        ax.annotate(
            _weight_label(float(r["energy_weight_bits_per_j"])),
            (xi, yi),
            textcoords="offset points",
            xytext=(6, 5),
            fontsize="small",
            color="darkgreen",
        )
    styles = {"hover": ("s", "tab:gray"), "centralized": ("D", "tab:blue")}
    for policy, label in REFERENCES.items():
        ref = [r for r in table if r["policy"] == policy]
        marker, colour = styles[policy]
        ax.errorbar(
            err(ref, "energy_per_map_kj"),
            err(ref, "sum_rate_mbps"),
            xerr=err(ref, "energy_per_map_ci95_kj"),
            yerr=err(ref, "sum_rate_ci95_mbps"),
            fmt=marker,
            color=colour,
            ms=6,
            capsize=3,
            label=label,
            zorder=2,
        )
    config = scenario()
    top_speed = config.step_m / dt  # the cheapest flight within reach: level, at full speed
    floor_kj = level_flight_power_w(top_speed) * steps * dt / J_PER_KJ
    ax.axvline(
        floor_kj,
        color="black",
        ls=":",
        lw=1.0,
        label=f"least energy within reach\n(level flight at {top_speed:g} m/s)",
    )
    ax.set_xlabel(f"propulsion energy per MAP over {steps} slots (kJ)")
    ax.set_ylabel("time-averaged sum-rate (Mbps)")
    per_w = J_PER_KJ / (steps * dt)  # kJ over the episode -> mean power (W)
    top = ax.secondary_xaxis("top", functions=(lambda kj: kj * per_w, lambda w: w / per_w))
    top.set_xlabel("mean propulsion power per MAP (W)")
    ax.grid(alpha=0.3)
    ax.set_title(
        f"Receding horizon, sum-rate against propulsion energy\nM = 3, K = 25, UEs at 0.8 m/s, "
        f"{runs} runs x {steps} slots, 95 % confidence intervals",
        fontsize="medium",
    )
    handles, labels = ax.get_legend_handles_labels()
    order = [*range(1, len(labels)), 0]  # the energy floor (drawn first) listed last
    legend_right(ax, handles=[handles[i] for i in order], labels=[labels[i] for i in order])
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 runs x 10 slots (a smoke test)")
    parser.add_argument("--runs", type=int, default=None, help="deployments (default 5)")
    parser.add_argument("--steps", type=int, default=None, help="slots per run (default 100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--weights",
        type=float,
        nargs="+",
        default=list(WEIGHTS_BITS_PER_J),
        help="energy weights in bits per joule",
    )
    parser.add_argument("--out", type=Path, default=None, help="the sweep's run directory")
    parser.add_argument(
        "--figure", type=Path, default=None, help="the PNG (the CSV beside it, .csv)"
    )
    parser.add_argument("--jobs", type=int, default=1, help="runs at once (default 1)")
    args = parser.parse_args(argv)
    runs = args.runs if args.runs is not None else (2 if args.quick else 5)
    steps = args.steps if args.steps is not None else (10 if args.quick else 100)
    out = args.out or Path("runs") / f"energy_tradeoff_{runs}x{steps}_seed{args.seed}"
    png = args.figure or out / "energy_tradeoff.png"
    weights: dict[str, float | None] = {p: None for p in REFERENCES}
    weights.update({rh_policy(w): float(w) for w in args.weights})
    t0 = time.perf_counter()
    summary = run_sweep(
        scenario(), list(weights), runs, steps, args.seed, out, jobs=args.jobs, plots=False
    )
    print(summary.table())
    table = rows(summary.policies, weights, out, runs, steps)
    write_csv(png.with_suffix(".csv"), table)
    png.parent.mkdir(parents=True, exist_ok=True)
    save_png(figure(table, runs, steps, scenario().slot_duration_s), png)
    print(f"wrote {png} and {png.with_suffix('.csv')} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
