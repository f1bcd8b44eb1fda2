"""Measure bound_snapshot on random snapshots of the paper's scenario (docs/optimality.md).

python3 studies/bound_gap.py [--snapshots 20] [--budget-s 2]

Prints, per (M, K): the median and largest wall time per snapshot, the proven gap
(bound / best found - 1) over the snapshots, and the share of the bound that
solve_snapshot's "nlp" placement reaches.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines import bound_snapshot, solve_snapshot
from mapopt import ScenarioConfig
from mapopt.scenario import deploy_ues, draw_demands


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--snapshots", type=int, default=20)
    parser.add_argument("--budget-s", type=float, default=2.0)
    args = parser.parse_args()
    for m, k in [(3, 25), (2, 25)]:
        cfg = ScenarioConfig(n_maps=m, n_ues=k)
        times, gaps, nlp_share, proven = [], [], [], 0
        for seed in range(args.snapshots):
            rng = np.random.default_rng(seed)
            ues = deploy_ues(rng, 1, cfg).positions_m(cfg.link.ue_height_m)[0]
            demand = draw_demands(rng, (k,), cfg)
            t0 = time.perf_counter()
            res = bound_snapshot(ues, demand, m, cfg, time_budget_s=args.budget_s)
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


if __name__ == "__main__":
    main()
