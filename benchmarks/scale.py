"""Scale benchmark: the environment at (M, K) = (3, 25), (6, 100), (20, 1000).

    python3 benchmarks/scale.py                      # every table, this tree
    python3 benchmarks/scale.py --quick              # fewer steps and repeats
    python3 benchmarks/scale.py --against ../before  # the same tables for another checkout too
    python3 benchmarks/scale.py --sizes 3x25,6x100   # only these sizes
    python3 benchmarks/scale.py --tables planners,quality --figure docs/figures/scale_cost.png
    python3 benchmarks/scale.py --redraw F.csv --figure F.png  # the figure again from its CSV

Tables (one function each, so that more can be added; ``--tables`` picks them):

* :func:`env_table`: ``VectorEnv`` agent-steps/s at 256 envs with static UEs and
  with moving ones (group random waypoint), and their ratio;
* :func:`reset_table`: wall time of ``reset`` at (20, 1000) with 256 envs;
* :func:`planner_table`: per-slot decision time of each planner of :data:`PLANNERS`
  on one seeded episode of moving UEs (0.8 m/s): slot 0 apart (it plans from the
  initial deployment), the median and maximum of the later slots, as wall time and
  as process CPU time (what the planner costs when other jobs share the cores);
* :func:`quality_table`: the mean sum-rate of each planner over the same seeds and
  slots (common random numbers: every planner meets the same deployments, UE
  trajectories and channel draws), and its ratio to the centralized benchmark with
  tau_c = 1.

The planner and quality tables share their episodes (seed 0 is both the timed
episode and the first quality seed). Their slots per size are :data:`PLANNER_SLOTS`;
the receding horizon is capped at :data:`RH_SLOT_CAP` slots at (20, 1000), where a slot
of it took seconds when this was written. ``--figure PATH`` draws the cost against
the number of MAP-UE links M * K (env step per agent-step, decision time per slot) and
writes the numbers beside it as ``PATH`` with ``.csv``.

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
PLANNERS = ("hover", "centralized", "da-ppo", "receding-horizon")
"""Policy strings of the planner and quality tables (``centralized``: tau_c = 1, the
reference of the quality ratios)."""
REFERENCE = "centralized"
MOVING = {"mobility.model": "group_random_waypoint", "mobility.ue_speed_mps": 0.8}
PLANNER_SLOTS = {(3, 25): 50, (6, 100): 30, (20, 1000): 30}
"""Slots per episode of the planner and quality tables (other sizes: 10)."""
SCALE_RH = "receding-horizon:horizon=3,max_ue_groups=32,n_random_starts=0"
"""The receding horizon with its options for (20, 1000) (``SCALE_OPTIONS`` of
``baselines.receding_horizon``, spelled out: this file does not import the package). Since
issue 25 plain ``receding-horizon`` takes them by itself at this size (its size rule) and
adds a per-slot deadline; on an older tree plain means the paper's defaults."""
SCALE_PLANNERS = {(20, 1000): (SCALE_RH,)}
"""Planners timed at one size only, and on this tree only (the other may lack their options)."""
QUICK_SLOTS = 5
QUALITY_SEEDS = (0, 1)
RH_SLOT_CAP = {(20, 1000): 10}
"""Slots of the receding horizon with its defaults where a full episode of it would take too
long (before issue 11, about 4 s a slot at (20, 1000))."""
TABLES = ("env", "reset", "planners", "quality")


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


class CpuTimed:
    """Wraps a planner and records the process CPU time of each ``act``.

    Wall time (``Rollout.decision_s``) is what a deployment sees, but on a
    shared machine it also counts the other processes; CPU time does not.
    (Here, not in ``planners.py``: this script runs itself on another checkout
    and must not put this repository on ``sys.path``.)
    """

    def __init__(self, planner) -> None:
        self.planner, self.name, self.cpu_s = planner, planner.name, []

    def reset(self, initial_state, rng) -> None:
        self.planner.reset(initial_state, rng)

    def act(self, state):
        c0 = time.process_time()
        out = self.planner.act(state)
        self.cpu_s.append(time.process_time() - c0)
        return out


def planner_episode(policy: str, n_maps: int, n_ues: int, slots: int, seed: int) -> dict:
    """One seeded episode of ``policy`` (a policy string) on moving UEs.

    Returns ``mean_sum_rate_bps``, ``slots``, and the decision time in seconds of
    slot 0 and the median and maximum of slots 1 on, as ``{slot0,median,max}_{wall,cpu}_s``
    (wall: :func:`mapopt.planning.rollout`'s ``decision_s``; cpu: process CPU time), with
    native thread pools and torch limited to one thread, as in the harness's sweeps.
    """
    import numpy as np
    from threadpoolctl import threadpool_limits

    from evaluation.policies import parse_policy
    from mapopt import ScenarioConfig
    from mapopt.planning import rollout

    if slots < 2:
        raise ValueError(f"slots={slots!r} is invalid: must be an integer >= 2")
    cfg = ScenarioConfig().replace(n_maps=n_maps, n_ues=n_ues, **MOVING)
    timed = CpuTimed(parse_policy(policy).make())
    torch = sys.modules.get("torch")  # loaded by a learned planner only
    if torch is not None:
        torch.set_num_threads(1)
    with threadpool_limits(limits=1):  # one thread per planner, as the harness measures
        run = rollout(timed, cfg, seed=seed, steps=slots)
    out = {"slots": slots, "mean_sum_rate_bps": float(np.mean(run.sum_rate_bps))}
    for kind, t in (("wall", np.asarray(run.decision_s)), ("cpu", np.asarray(timed.cpu_s))):
        out[f"slot0_{kind}_s"] = float(t[0])
        out[f"median_{kind}_s"] = float(np.median(t[1:]))
        out[f"max_{kind}_s"] = float(np.max(t[1:]))
    return out


_FUNCTIONS = {
    "env_rate": env_rate,
    "reset_seconds": reset_seconds,
    "planner_episode": planner_episode,
}
_EPISODES: dict[tuple, dict] = {}
"""Episodes already run in this invocation, by (tree, policy, M, K, slots, seed)."""


def _episode(tree: Path | None, policy: str, m: int, k: int, slots: int, seed: int) -> dict:
    key = (str(tree), policy, m, k, slots, seed)
    if key not in _EPISODES:
        _EPISODES[key] = _measure(tree, "planner_episode", policy, m, k, slots, seed)
    return _EPISODES[key]


def _trees_for(trees: dict, policy: str, size: tuple[int, int]) -> list[tuple[str, Path | None]]:
    """The (label, tree) pairs that run ``policy`` at ``size``: every tree, or only the
    first (this one) for a planner of :data:`SCALE_PLANNERS`."""
    pairs = list(trees.items())
    return pairs[:1] if policy in SCALE_PLANNERS.get(size, ()) else pairs


def _short(policy: str) -> str:
    """A table label: the scale options of the receding horizon abbreviated."""
    return "receding-horizon/scale" if policy == SCALE_RH else policy


def _slots(policy: str, size: tuple[int, int], quick: bool) -> int:
    slots = QUICK_SLOTS if quick else PLANNER_SLOTS.get(size, 10)
    if policy == "receding-horizon":
        slots = min(slots, RH_SLOT_CAP.get(size, slots))
    return slots


def _measure(tree: Path | None, name: str, *args):
    """``_FUNCTIONS[name](*args)`` here (``tree`` None) or in a fresh process on ``tree``."""
    if tree is None:
        return _FUNCTIONS[name](*args)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps([name, *args])],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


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


def planner_table(
    trees: dict[str, Path | None], quick: bool, sizes=SIZES, planners=PLANNERS
) -> dict:
    """Per-slot decision time (slot 0, median and max of the later slots; wall and CPU)."""
    rows = {}
    print("== decision time per slot, moving UEs (0.8 m/s), seed 0: slot 0, then median and")
    print("   max of slots 1 on; wall and process CPU time, ms ==")
    print(
        f"{'tree':6s} {'(M, K)':>11s} {'planner':22s} {'slots':>5s} {'slot0 wall':>11s} "
        f"{'median wall':>11s} {'max wall':>10s} {'slot0 CPU':>10s} {'median CPU':>10s}"
    )
    for size in sizes:
        for policy in (*planners, *SCALE_PLANNERS.get(size, ())):
            for label, tree in _trees_for(trees, policy, size):
                r = _episode(tree, policy, *size, _slots(policy, size, quick), 0)
                rows[(label, *size, policy)] = r
                print(
                    f"{label:6s} {str(size):>11s} {_short(policy):22s} {r['slots']:5d} "
                    f"{1e3 * r['slot0_wall_s']:11.2f} {1e3 * r['median_wall_s']:11.2f} "
                    f"{1e3 * r['max_wall_s']:10.2f} {1e3 * r['slot0_cpu_s']:10.2f} "
                    f"{1e3 * r['median_cpu_s']:10.2f}",
                    flush=True,
                )
            if len(_trees_for(trees, policy, size)) > 1:
                a, b = list(trees)[:2]
                ra, rb = rows[(a, *size, policy)], rows[(b, *size, policy)]
                print(
                    f"{'':6s} {str(size):>11s} {policy:18s} {a}/{b} time: slot 0 "
                    f"{ra['slot0_wall_s'] / max(rb['slot0_wall_s'], 1e-9):.3f}x, median "
                    f"{ra['median_wall_s'] / max(rb['median_wall_s'], 1e-9):.3f}x"
                )
    return rows


def quality_table(
    trees: dict[str, Path | None],
    quick: bool,
    sizes=SIZES,
    planners=PLANNERS,
    seeds=QUALITY_SEEDS,
) -> dict:
    """Mean sum-rate of each planner over ``seeds`` and its ratio to :data:`REFERENCE`'s.

    Every planner runs the same seeds and slots, so the ratio compares planners on
    common random numbers; a capped planner (:data:`RH_SLOT_CAP`) is compared with the
    reference over its own, shorter episodes."""
    rows = {}
    print(f"== quality: mean sum-rate over seeds {list(seeds)}, moving UEs, and the ratio to")
    print(f"   {REFERENCE} (tau_c = 1) on the same seeds and slots ==")
    print(
        f"{'tree':6s} {'(M, K)':>11s} {'planner':22s} {'slots':>5s} {'sum-rate Mbps':>14s} "
        f"{'/ centralized':>14s}"
    )
    for size in sizes:
        for label, tree in trees.items():
            for policy in (*planners, *SCALE_PLANNERS.get(size, ())):
                if (label, tree) not in _trees_for(trees, policy, size):
                    continue
                slots = _slots(policy, size, quick)
                mine = [_episode(tree, policy, *size, slots, s)["mean_sum_rate_bps"] for s in seeds]
                ref = [
                    _episode(tree, REFERENCE, *size, slots, s)["mean_sum_rate_bps"] for s in seeds
                ]
                rate_bps, ref_bps = sum(mine) / len(mine), sum(ref) / len(ref)
                ratio = rate_bps / ref_bps if ref_bps > 0 else float("nan")
                row = {"slots": slots, "rate_bps": rate_bps, "ratio": ratio}
                rows[(label, *size, policy)] = row
                print(
                    f"{label:6s} {str(size):>11s} {_short(policy):22s} {slots:5d} "
                    f"{rate_bps / 1e6:14.1f} "
                    f"{ratio:14.3f}",
                    flush=True,
                )
    return rows


ENV_SERIES = ("env step, static UEs [per agent-step]", "env step, moving UEs [per agent-step]")


def cost_figure(path: Path, env_rows: dict, planner_rows: dict, label: str = "this") -> Path:
    """Cost against the number of MAP-UE links M * K, log-log: the env step per agent-step
    (static and moving, ``NUM_ENVS`` envs) and each planner's decision per slot (median of
    slots 1 on, and slot 0). Writes the numbers as ``path`` with ``.csv``, then the PNG
    ``path`` from them (``--redraw CSV`` draws it again from such a CSV)."""
    import csv

    series: dict[str, list[tuple[int, int, float]]] = {}
    for (tree, m, k), (static, moving) in env_rows.items():
        if tree == label:
            series.setdefault(ENV_SERIES[0], []).append((m, k, 1.0 / static))
            series.setdefault(ENV_SERIES[1], []).append((m, k, 1.0 / moving))
    for (tree, m, k, policy), r in planner_rows.items():
        if tree == label:
            series.setdefault(f"{_short(policy)} decision [median per slot]", []).append(
                (m, k, r["median_wall_s"])
            )
            name = f"{_short(policy)} decision [slot 0]"
            series.setdefault(name, []).append((m, k, r["slot0_wall_s"]))
    path.parent.mkdir(parents=True, exist_ok=True)
    csv_path = path.with_suffix(".csv")
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["series", "maps", "ues", "links", "wall_ms"])
        for name, points in series.items():
            for m, k, v in points:
                w.writerow([name, m, k, m * k, repr(v * 1e3)])
    return draw_cost(csv_path, path)


def draw_cost(csv_path: Path, path: Path) -> Path:
    """The PNG of :func:`cost_figure` from its CSV: two panels, each with its own small legend,
    as the two kinds of time are per different things: left the env step per agent-step, right
    each planner's decision per slot (one colour per planner; median solid, slot 0 dotted)."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    series: dict[str, list[tuple[int, int, float]]] = {}
    with Path(csv_path).open(newline="") as fh:
        for row in csv.DictReader(fh):
            point = (int(row["maps"]), int(row["ues"]), float(row["wall_ms"]))
            series.setdefault(row["series"], []).append(point)
    fig, (ax_env, ax_dec) = plt.subplots(1, 2, figsize=(12, 5), layout="constrained")
    colours: dict[str, str] = {}
    for name, points in series.items():
        if name == "hover decision [slot 0]":
            continue  # microseconds like its median: only clutter
        points.sort(key=lambda p: p[0] * p[1])
        xs, ys = [m * k for m, k, _ in points], [max(v, 1e-4) for _, _, v in points]
        if " decision" not in name:  # "env step, static UEs [per agent-step]": UEs static/moving
            label = name.split(", ")[-1].split(" [")[0]
            ax_env.plot(xs, ys, marker="o", color=f"C{len(ax_env.lines)}", label=label)
            continue
        owner = name.split(" decision")[0]
        colour = colours.setdefault(owner, f"C{len(colours) + 2}")  # C0, C1: the env panel's
        slot0 = "slot 0" in name
        style = {"marker": "s", "ls": ":"} if slot0 else {"marker": "o", "ls": "-"}
        ax_dec.plot(xs, ys, color=colour, label=None if slot0 else owner, **style)
    sizes = sorted(
        {(m, k) for pts in series.values() for m, k, _ in pts},
        key=lambda p: p[0] * p[1],
    )
    for ax in (ax_env, ax_dec):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks([m * k for m, k in sizes], [f"{m * k}\n(M={m}, K={k})" for m, k in sizes])
        ax.minorticks_off()
        ax.set_xlabel("MAP-UE links M * K (log)")
        ax.grid(alpha=0.3, which="both")
    ax_env.set_ylabel("wall time per agent-step [ms] (log)")
    ax_env.set_title(f"Env step ({NUM_ENVS} envs), per agent-step", fontsize="medium")
    ax_env.legend(fontsize="small", loc="upper left")  # no data there: the lines rise
    ax_dec.axhline(1e3, color="k", lw=0.8, ls="--")
    ax_dec.set_ylabel("wall time per decision [ms] (log)")
    ax_dec.set_title("Planner decision, one per slot", fontsize="medium")
    # right of the panel (figure legends: the constrained layout makes room for both): the
    # planners' colours, then what the line styles mean
    handles, labels = ax_dec.get_legend_handles_labels()
    fig.legend(handles, labels, title="planner", loc="outside right upper", fontsize="small")
    kinds = [
        Line2D([], [], color="0.3", marker="o", ls="-", label="median of slots 1 on"),
        Line2D([], [], color="0.3", marker="s", ls=":", label="slot 0 (first decision)"),
        Line2D([], [], color="k", lw=0.8, ls="--", label="the 1 s slot"),
    ]
    fig.legend(handles=kinds, loc="outside right lower", fontsize="small")
    fig.suptitle(
        "Cost against size (moving UEs at 0.8 m/s, seed 0; one run on a shared 2-core machine)",
        fontsize="medium",
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def parse_size(text: str) -> tuple[int, int]:
    """One size ``MxK`` of a benchmark's command line (``argparse`` type)."""
    try:
        m, k = (int(v) for v in text.lower().split("x"))
    except ValueError:
        msg = f"size {text!r} is invalid: must be MxK, e.g. 20x1000"
        raise argparse.ArgumentTypeError(msg) from None
    if m < 1 or k < 1:
        raise argparse.ArgumentTypeError(f"size {text!r} is invalid: M and K must be >= 1")
    return m, k


def _sizes(text: str) -> list[tuple[int, int]]:
    return [parse_size(item) for item in text.split(",")]


def _tables(text: str) -> tuple[str, ...]:
    names = tuple(t.strip() for t in text.split(","))
    bad = [t for t in names if t not in TABLES]
    if bad or not names:
        allowed = ", ".join(TABLES)
        raise argparse.ArgumentTypeError(f"tables {text!r} is invalid: must name some of {allowed}")
    return names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument(
        "--sizes", type=_sizes, default=list(SIZES), help="sizes MxK (default 3x25,6x100,20x1000)"
    )
    parser.add_argument(
        "--tables", type=_tables, default=TABLES, help=f"some of {','.join(TABLES)} (default all)"
    )
    parser.add_argument("--figure", type=Path, default=None, help="PNG of cost against M * K")
    parser.add_argument(
        "--redraw", type=Path, default=None, metavar="CSV", help="draw --figure from its CSV only"
    )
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
        print(json.dumps(_FUNCTIONS[name](*rest)))
        return
    if args.redraw is not None:
        if args.figure is None or not args.redraw.is_file():
            parser.error(f"--redraw {args.redraw}: needs an existing CSV and --figure PNG")
        print(f"figure: {draw_cost(args.redraw, args.figure)}")
        return
    if args.against is not None and not (args.against / "mapopt" / "env").is_dir():
        parser.error(f"--against {args.against}: not a mapopt checkout")
    sizes, tables = [tuple(s) for s in args.sizes], args.tables
    here: dict[str, Path | None] = {"this": None}
    env_rows: dict = {}
    planner_rows: dict = {}
    if "env" in tables:
        env_rows = env_table(here, args.quick, sizes)
    if "reset" in tables and (20, 1000) in sizes:
        reset_table(here, args.quick)
    # with --against, the planner and quality tables run once, both trees alternately
    if "planners" in tables and args.against is None:
        planner_rows = planner_table(here, args.quick, sizes)
    if "quality" in tables and args.against is None:
        quality_table(here, args.quick, sizes)
    if args.against is not None:
        both = {"this": Path(__file__).resolve().parents[1], "other": args.against.resolve()}
        if "env" in tables:
            env_table(both, args.quick, [z for z in _sizes(args.against_sizes) if z in sizes])
        if "reset" in tables:
            reset_table(both, args.quick, num_envs=args.against_reset_envs)
        if "planners" in tables:
            planner_rows = planner_table(both, args.quick, sizes)
        if "quality" in tables:
            quality_table(both, args.quick, sizes)
    if args.figure is not None:
        print(f"figure: {cost_figure(args.figure, env_rows, planner_rows)}")


if __name__ == "__main__":
    main()
