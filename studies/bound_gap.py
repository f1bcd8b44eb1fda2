"""Measure bound_snapshot on random snapshots, and bound_episode on seeded episodes, of the
paper's scenario (docs/optimality.md).

python3 studies/bound_gap.py [--snapshots 20] [--budget-s 2] [--interference-rows]
python3 studies/bound_gap.py --episode [--seeds 2] [--steps 200] [--slots 20] [--budget-s 1]
    [--interference-rows]
python3 studies/bound_gap.py --tightness [--seeds 2] [--steps 200] [--slots 10]
    [--budgets harness,0.2,1,5] [--scale-slots 3] [--scale-budget-s 30]

Snapshots (mean channel): per (M, K), the median and largest wall time per snapshot, the
proven gap (bound / best found - 1) and the share of the bound that solve_snapshot's "nlp"
placement reaches. ``--episode``: the (3, 25) moving scenario with the slots' channel
draws; per bounded slot the time and the proven gap, and the share R(t) / U(t) of hover,
centralized (tau_c = 1) and the receding horizon on those slots (median, least, mean), and
the time-averaged gap (sum of U(t) over the sum of the best found, minus 1).
``--tightness`` (issue 24's table): the (3, 25) moving scenario with draws at each of
``--budgets`` per slot ("harness": the sweep's work limit, two programmes of at most 200
nodes), per budget the time-averaged gap, the median and largest slot gap, and the median
and 95th-percentile time per slot; then ``--scale-slots`` slots of the (20, 1000) moving
scenario at ``--scale-budget-s`` (0 skips them): per slot the proven gap and the time.
``--interference-rows`` adds step 7's rows (``interference_rows=True``; off by default, as
in ``bound_snapshot``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines import (
    CentralizedPlanner,
    HoverPlanner,
    RecedingHorizonPlanner,
    bound_episode,
    bound_snapshot,
    solve_snapshot,
)
from evaluation.harness import BOUND_GAP_TARGET, BOUND_MAX_PROGRAMMES
from mapopt import ScenarioConfig
from mapopt.planning import rollout
from mapopt.scenario import deploy_ues, draw_demands


def snapshots(args: argparse.Namespace) -> None:
    for m, k in [(3, 25), (2, 25)]:
        cfg = ScenarioConfig(n_maps=m, n_ues=k)
        times, gaps, nlp_share, proven = [], [], [], 0
        for seed in range(args.snapshots):
            rng = np.random.default_rng(seed)
            ues = deploy_ues(rng, 1, cfg).positions_m(cfg.link.ue_height_m)[0]
            demand = draw_demands(rng, (k,), cfg)
            t0 = time.perf_counter()
            res = bound_snapshot(ues, demand, m, cfg, time_budget_s=args.budget_s,
                                 interference_rows=args.rows)  # fmt: skip
            times.append(time.perf_counter() - t0)
            gaps.append(res.gap)
            proven += res.proven
            _, nlp = solve_snapshot(ues, demand, cfg, n_maps=m, method="nlp", seed=seed)
            assert nlp.sum_rate_bps <= res.bound_bps, (seed, nlp.sum_rate_bps, res.bound_bps)
            nlp_share.append(nlp.sum_rate_bps / res.bound_bps)
        t, g, s = np.array(times), np.array(gaps), np.array(nlp_share)
        print(
            f"(M, K) = ({m}, {k}), {args.snapshots} snapshots, budget {args.budget_s} s: "
            f"time median {np.median(t) * 1e3:.0f} ms, max {t.max() * 1e3:.0f} ms; "
            f"gap median {np.median(g):.4f}, max {g.max():.4f}, proven (<= 1 %) {proven}; "
            f"nlp / bound median {np.median(s):.4f}, min {s.min():.4f}"
        )


def episodes(args: argparse.Namespace) -> None:
    cfg = ScenarioConfig(n_maps=3, n_ues=25).replace(
        **{"mobility.model": "group_random_waypoint", "episode_length_slots": args.steps}
    )
    planners = {
        "hover": HoverPlanner,
        "centralized tau_c=1": lambda: CentralizedPlanner(tau_c=1),
        "receding horizon": RecedingHorizonPlanner,
    }
    times, gaps, proven, shares = [], [], [], {name: [] for name in planners}
    bounds, bests = [], []
    early = []  # slots whose reachable boxes are smaller than the zone
    for seed in range(args.seeds):
        ep = bound_episode(cfg, seed, args.steps, slots=args.slots, time_budget_s=args.budget_s,
                           interference_rows=args.rows)  # fmt: skip
        times.extend(ep.elapsed_s)
        bounds.extend(ep.bound_bps)
        bests.extend(ep.best_bps)
        gaps.extend(ep.gap)
        proven.extend(ep.proven)
        early.extend((ep.slots + 1) * cfg.step_m < cfg.area_size_m)
        for name, make in planners.items():
            rate = rollout(make(), cfg, seed, args.steps).sum_rate_bps[ep.slots]
            assert np.all(rate <= ep.bound_bps), (name, seed, rate / ep.bound_bps)
            shares[name].extend(rate / ep.bound_bps)
        print(f"seed {seed}: slots {ep.slots.tolist()}")
        print("  gap", np.round(ep.gap, 4).tolist())
    t, g, e = np.array(times), np.array(gaps), np.array(early)
    print(
        f"(3, 25) moving, {args.seeds} episodes x {args.slots} slots of {args.steps}, budget "
        f"{args.budget_s} s per slot: time median {np.median(t) * 1e3:.0f} ms, max "
        f"{t.max() * 1e3:.0f} ms; gap median {np.median(g):.4f}, max {g.max():.4f}, proven "
        f"(<= 1 %) {int(np.sum(proven))} / {g.size}; gap median where the boxes are smaller "
        f"than the zone {np.median(g[e]) if e.any() else float('nan'):.4f} ({int(e.sum())} slots),"
        f" elsewhere {np.median(g[~e]) if (~e).any() else float('nan'):.4f}; time-averaged gap "
        f"{np.sum(bounds) / np.sum(bests) - 1:.4f}"
    )
    for name, s in shares.items():
        s = np.array(s)
        print(
            f"  {name}: R / U median {np.median(s):.4f}, least {s.min():.4f}, mean {s.mean():.4f}"
        )


def _slot_table(cfg: ScenarioConfig, seeds: range, steps: int, slots: int, budget: str,
                rows: bool) -> dict[str, float]:  # fmt: skip
    work = budget == "harness"
    bounds, bests, gaps, times = [], [], [], []
    for seed in seeds:
        ep = bound_episode(
            cfg, seed, steps, slots=slots, gap_target=BOUND_GAP_TARGET,
            time_budget_s=1.0 if work else float(budget),
            max_programmes=BOUND_MAX_PROGRAMMES if work else None, interference_rows=rows,
        )  # fmt: skip
        bounds.extend(ep.bound_bps)
        bests.extend(ep.best_bps)
        gaps.extend(ep.gap)
        times.extend(ep.elapsed_s)
    g, t = np.array(gaps), np.array(times)
    return {
        "averaged": float(np.sum(bounds) / np.sum(bests) - 1.0),
        "median": float(np.median(g)),
        "largest": float(g.max()),
        "proven": int(np.sum(g <= BOUND_GAP_TARGET)),
        "n": int(g.size),
        "t50": float(np.median(t)),
        "t95": float(np.percentile(t, 95)),
    }


def tightness(args: argparse.Namespace) -> None:
    cfg = ScenarioConfig(n_maps=3, n_ues=25).replace(
        **{"mobility.model": "group_random_waypoint", "episode_length_slots": args.steps}
    )
    bound_episode(cfg, 0, 2, slots=1, time_budget_s=0.1)  # imports and compilation
    seeds = range(args.seeds)
    print(
        f"(3, 25) moving, seeds 0-{args.seeds - 1} x {args.slots} slots of {args.steps}, "
        f"gap target {BOUND_GAP_TARGET}"
    )
    print("| budget per slot | time-averaged gap | gap: median, largest | proven | "
          "time per slot: median, 95th pct |")  # fmt: skip
    print("|---|---:|---:|---:|---:|")
    for budget in args.budgets.split(","):
        r = _slot_table(cfg, seeds, args.steps, args.slots, budget.strip(), args.rows)
        name = "harness (2 programmes)" if budget.strip() == "harness" else f"{budget} s"
        print(
            f"| {name} | {r['averaged']:.4f} | {r['median']:.4f}, {r['largest']:.4f} | "
            f"{r['proven']} / {r['n']} | {r['t50'] * 1e3:.0f} ms, {r['t95'] * 1e3:.0f} ms |",
            flush=True,
        )
    if args.scale_slots <= 0:
        return
    big = ScenarioConfig(n_maps=20, n_ues=1000).replace(
        **{"mobility.model": "group_random_waypoint", "episode_length_slots": args.steps}
    )
    ep = bound_episode(big, 0, args.steps, slots=args.scale_slots,
                       time_budget_s=args.scale_budget_s, gap_target=0.05)  # fmt: skip
    print(f"(20, 1000) moving, seed 0, budget {args.scale_budget_s} s, gap target 0.05")
    print("| slot | U(t) [Gbps] | best [Gbps] | proven gap | time [s] |")
    print("|---:|---:|---:|---:|---:|")
    for t, u, b, g, s in zip(ep.slots, ep.bound_bps, ep.best_bps, ep.gap, ep.elapsed_s,
                             strict=True):  # fmt: skip
        print(f"| {t} | {u / 1e9:.3f} | {b / 1e9:.3f} | {g:.4f} | {s:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--snapshots", type=int, default=20)
    parser.add_argument("--budget-s", type=float, default=None, help="2 s; --episode: 1 s")
    parser.add_argument("--episode", action="store_true", help="bound seeded episodes")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--slots", type=int, default=20)
    parser.add_argument("--tightness", action="store_true", help="issue 24's gap table")
    parser.add_argument("--budgets", default="harness,0.2,1,5",
                        help="--tightness: per-slot budgets in s, or 'harness'")  # fmt: skip
    parser.add_argument("--scale-slots", type=int, default=3)
    parser.add_argument("--scale-budget-s", type=float, default=30.0)
    parser.add_argument("--interference-rows", dest="rows", action="store_true",
                        help="bound with the interference rows (step 7)")  # fmt: skip
    args = parser.parse_args()
    if args.budget_s is None:
        args.budget_s = 1.0 if args.episode else 2.0
    if args.tightness:
        tightness(args)
    else:
        episodes(args) if args.episode else snapshots(args)


if __name__ == "__main__":
    main()
