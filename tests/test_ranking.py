"""Issue 25: the compare table ranks (paired differences to a reference, in-range intervals),
the figures' bands stay in range, the time left is re-estimated from finished runs, and the
learned planners raise no joblib "worker stopped" false alarm."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from evaluation import harness, plots
from evaluation.harness import run_sweep
from evaluation.stats import BOOTSTRAP, MIN_MAX, bounded_interval
from evaluation.store import load_run
from mapopt import ScenarioConfig
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS

ROOT = Path(__file__).resolve().parents[1]
CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12).replace(
    **{"mobility.model": "group_random_waypoint"}
)
POLICIES = ["hover", "random"]


def _sweep(out, runs, policies=POLICIES, **kw):
    kw = {"progress": False, "plots": False} | kw
    return run_sweep(CFG, policies, runs=runs, steps=4, seed=7, out_dir=out, **kw)


@pytest.fixture(scope="module")
def five(tmp_path_factory):
    out = tmp_path_factory.mktemp("five")
    return _sweep(out, 5), out


def _per_run(out, policy, runs):
    return np.array([load_run(out, policy, r)["sum_rate_bps"].mean() / 1e6 for r in range(runs)])


def _synthetic(summary, per_run: dict[str, list[float]]):
    """``summary`` with the given per-run sum-rates (and their means) in place of its own."""
    base = next(iter(summary.policies.values()))
    scores = {p: dataclasses.replace(base, per_run_sum_rate_mbps=tuple(x),
                                     sum_rate_mbps=float(np.mean(x)), runs=len(x))
              for p, x in per_run.items()}  # fmt: skip
    return dataclasses.replace(summary, policies=scores, runs=len(next(iter(per_run.values()))))


# -- stats.bounded_interval ----------------------------------------------------------------


def test_fewer_than_five_runs_give_their_min_and_max():
    b = bounded_interval([3.0, 1.0, 2.0, 5.0], np.random.default_rng(0))
    assert (b.lo, b.hi, b.method, b.n) == (1.0, 5.0, MIN_MAX, 4)


def test_the_bootstrap_stays_in_range_where_the_t_interval_does_not():
    coverage = np.array([1.0, 1.0, 1.0, 1.0, 0.2])  # a fraction in [0, 1]
    half = stats.t.ppf(0.975, 4) * coverage.std(ddof=1) / math.sqrt(5)
    assert coverage.mean() + half > 1.0  # the t interval passes 1
    b = bounded_interval(coverage, np.random.default_rng(3))
    assert b.method == BOOTSTRAP and 0.2 <= b.lo < coverage.mean() < b.hi <= 1.0


def test_the_bootstrap_of_slots_resamples_runs_and_stays_within_each_slot():
    x = np.random.default_rng(1).uniform(0.0, 10.0, size=(8, 6))
    b = bounded_interval(x, np.random.default_rng(2))
    assert b.lo.shape == b.hi.shape == (6,)
    assert np.all(x.min(axis=0) <= b.lo) and np.all(b.lo <= x.mean(axis=0))
    assert np.all(x.mean(axis=0) <= b.hi) and np.all(b.hi <= x.max(axis=0))
    one = bounded_interval(x[:, 2], np.random.default_rng(2))  # the same resampled runs
    assert (one.lo, one.hi) == (b.lo[2], b.hi[2])


def test_the_bootstrap_is_the_generators():
    x = [4.0, 9.0, 1.0, 7.0, 3.0, 8.0]
    a, b = (bounded_interval(x, np.random.default_rng(5)) for _ in range(2))
    assert (a.lo, a.hi) == (b.lo, b.hi)
    c = bounded_interval(x, np.random.default_rng(6))
    assert (a.lo, a.hi) != (c.lo, c.hi)


@pytest.mark.parametrize(
    ("samples", "rng", "error", "name"),
    [
        ([1.0, 2.0], None, TypeError, "rng"),
        ([1.0, 2.0], 0, TypeError, "rng"),
        ([1.0, float("nan")], np.random.default_rng(0), ValueError, "samples"),
        ([], np.random.default_rng(0), ValueError, "samples"),
        (np.zeros((2, 2, 2)), np.random.default_rng(0), ValueError, "samples"),
    ],
)
def test_bad_bounded_interval_arguments_are_named(samples, rng, error, name):
    with pytest.raises(error, match=name):
        bounded_interval(samples, rng)


def test_huge_values_give_a_finite_bootstrap():
    b = bounded_interval([1e308, 1.5e308, 1.7e308, 1.2e308, 1.1e308], np.random.default_rng(0))
    assert math.isfinite(b.lo) and math.isfinite(b.hi) and 1e308 <= b.lo <= b.hi <= 1.7e308


# -- the table and summary.json ------------------------------------------------------------


def test_the_table_names_the_best_mean_as_reference_and_pairs_by_seed(five):
    summary, out = five
    best = max(POLICIES, key=lambda p: summary.policies[p].sum_rate_mbps)
    other = next(p for p in POLICIES if p != best)
    table = summary.table()
    assert table.splitlines()[0].startswith(f"reference {best} (the best mean)")
    diff = _per_run(out, other, 5) - _per_run(out, best, 5)  # run r against run r
    half = stats.t.ppf(0.975, 4) * diff.std(ddof=1) / math.sqrt(5)
    entry = summary.ranking()["policies"][other]
    assert entry["difference_mbps"] == pytest.approx(diff.mean(), rel=1e-12)
    assert entry["difference_low_mbps"] == pytest.approx(diff.mean() - half, rel=1e-12)
    assert entry["difference_high_mbps"] == pytest.approx(diff.mean() + half, rel=1e-12)
    assert entry["separable"] == (diff.mean() + half < 0 or diff.mean() - half > 0)
    row = next(line for line in table.splitlines() if line.startswith(other))
    d, h = diff.mean() * BPS_PER_MBPS / BPS_PER_GBPS, half * BPS_PER_MBPS / BPS_PER_GBPS  # shown
    assert f"{d:+.3f}" in row and f"[{d - h:+.3f}," in row
    assert next(line for line in table.splitlines() if line.startswith(best)).count(" ref ") == 1
    assert "percentile bootstrap" in table.splitlines()[-1] and "sweep seed 7" in table


def test_the_tables_interval_lies_within_the_runs(five):
    summary, out = five
    for p in POLICIES:
        x, entry = _per_run(out, p, 5), summary.ranking()["policies"][p]
        assert x.min() <= entry["sum_rate_low_mbps"] <= summary.policies[p].sum_rate_mbps
        assert summary.policies[p].sum_rate_mbps <= entry["sum_rate_high_mbps"] <= x.max()


def test_few_runs_show_their_min_and_max(tmp_path):
    summary = _sweep(tmp_path, 2)
    for p in POLICIES:
        entry = summary.ranking()["policies"][p]
        x = np.array(summary.policies[p].per_run_sum_rate_mbps)  # those of the runs above
        assert x == pytest.approx(_per_run(tmp_path, p, 2), rel=1e-12)
        assert (entry["sum_rate_low_mbps"], entry["sum_rate_high_mbps"]) == (x.min(), x.max())
        mean = summary.policies[p].sum_rate_mbps
        row = next(line for line in summary.table().splitlines() if line.startswith(p))
        lo, hi = ((v - mean) * BPS_PER_MBPS / BPS_PER_GBPS for v in (x.min(), x.max()))  # Gbps
        assert f"{lo:+.3f}/{hi:+.3f}" in row
    assert "min and max of the 2 runs" in summary.table().splitlines()[-1]


def test_separable_and_not_separable_are_said_in_rank_order(five):
    summary = _synthetic(five[0], {"low": [100.0, 110.0, 90.0, 105.0, 95.0],
                                   "top": [300.0, 310.0, 290.0, 305.0, 295.0],
                                   "near": [301.0, 280.0, 320.0, 290.0, 311.0]})  # fmt: skip
    rank = summary.ranking()
    assert rank["reference"] == "near" and rank["order"] == ["near", "top", "low"]
    lines = summary.table().splitlines()
    assert "vs near: separable at 95 %: low; not separable at 95 %: top" in lines
    assert lines[-2].startswith("ranked: near ~ top > low")
    assert [n["separable"] for n in rank["neighbours"]] == [False, True]


def test_a_given_reference_is_used_and_recorded(five):
    summary = five[0]
    table = summary.table(reference="hover")
    assert table.splitlines()[0].startswith("reference hover (as asked)")
    assert summary.ranking("hover")["reference_rule"] == "given"
    assert dataclasses.replace(summary, reference="hover").to_dict()["ranking"]["reference"] == (
        "hover"
    )


def test_a_reference_outside_the_sweep_is_refused_by_name(five, tmp_path):
    with pytest.raises(ValueError, match="reference='greedy' is invalid"):
        five[0].table(reference="greedy")
    with pytest.raises(ValueError, match="reference='centralized' is invalid"):
        _sweep(tmp_path, 1, reference="centralized")
    assert not (tmp_path / "runs").exists()  # refused before any run


def test_summary_json_gains_the_ranking_and_keeps_its_keys(five):
    summary, out = five
    data = json.loads((out / "summary.json").read_text())
    assert list(data)[:7] == ["policies", "config", "preset", "energy_model", "seed", "steps",
                              "runs"]  # fmt: skip
    rank = data["ranking"]
    assert rank == json.loads(json.dumps(summary.ranking()))
    assert rank["pairing"] == "deployment seed" and rank["interval"]["method"] == BOOTSTRAP
    ref = rank["reference"]
    assert rank["policies"][ref]["separable"] is None
    assert rank["policies"][ref]["difference_low_mbps"] is None


def test_one_run_has_no_interval_and_no_verdict(tmp_path):
    summary = _sweep(tmp_path, 1)
    rank = summary.ranking()
    other = next(p for p in POLICIES if p != rank["reference"])
    assert rank["policies"][other]["difference_low_mbps"] is None
    assert rank["policies"][other]["separable"] is False
    row = next(line for line in summary.table().splitlines() if line.startswith(other))
    assert row.count("n/a") == 2  # the interval and the paired interval
    json.dumps(summary.to_dict(), allow_nan=False)  # strict JSON: no NaN


def test_one_policy_has_nothing_to_rank(tmp_path):
    table = _sweep(tmp_path, 2, policies=["hover"]).table()
    assert "one policy: nothing to rank" in table and " ref " in table


def test_the_help_describes_the_new_columns_and_lines():
    for text in ("Δ ref", "Δ 95%", "deployment seed", "percentile bootstrap", "reference"):
        assert text in harness.TABLE_HELP, text


# -- the figures' bands --------------------------------------------------------------------


def test_few_runs_are_drawn_thin_instead_of_a_band(tmp_path):
    summary = _sweep(tmp_path, 2)
    fig = plots.sum_rate_figure(summary.per_slot, summary.runs, CFG)
    ax = fig.axes[0]
    assert not ax.collections  # no band
    assert len(ax.lines) == len(POLICIES) * (1 + 2) + 1  # mean, two runs each, the demand
    assert "each run (thin)" in fig._suptitle.get_text()


def test_the_bootstrap_band_stays_within_the_physical_range(five):
    summary = five[0]
    for p, c in summary.per_slot.items():
        assert np.all(c["sum_rate_mbps_lo"] >= 0.0)
        assert np.all(c["sum_rate_mbps_hi"] <= c["demand_mbps_mean"] * (1 + 1e-9) + 1e-9), p
        assert np.all(c["coverage_lo"] >= 0.0) and np.all(c["coverage_hi"] <= 1.0)
        assert np.all(c["sum_rate_mbps_runs"].min(axis=0) <= c["sum_rate_mbps_lo"])
    fig = plots.load_figure(summary.per_slot, summary.runs, CFG)
    assert "bootstrap band" in fig._suptitle.get_text()
    for ax in fig.axes:
        for band in ax.collections:
            ys = np.concatenate([path.vertices[:, 1] for path in band.get_paths()])
            assert ys.min() >= 0.0 and ys.max() <= 1.0


def test_a_bad_band_of_a_line_is_named():
    panel = plots.Panel(items=[plots.Line("x", [1.0, 2.0], band=([0.0], [3.0]))])
    with pytest.raises(ValueError, match=r"items\[0\]\.band"):
        plots._figure([panel])
    panel = plots.Panel(items=[plots.Line("x", [1.0, 2.0], runs=[1.0, 2.0])])
    with pytest.raises(ValueError, match=r"items\[0\]\.runs"):
        plots._figure([panel])


# -- the time left ---------------------------------------------------------------------------


def test_the_time_left_is_the_measured_time_per_policy():
    left, real = harness._remaining_wall_s(["a", "a", "b"], {"a": [3.0, 5.0]},
                                           {"a": 1.0, "b": 2.0}, 1)  # fmt: skip
    # a: its runs after the first (which pays one-time costs); b: its model time x 5 / 1
    assert real and left == pytest.approx(5.0 + 5.0 + 2.0 * 5.0)


def test_one_run_of_each_policy_gives_the_time_left_without_scaling_the_others():
    left, real = harness._remaining_wall_s(["a", "b"], {"a": [3.0]}, {"a": 1.0, "b": 2.0}, 1)
    assert real and left == pytest.approx(3.0 + 2.0)


def test_before_any_run_the_time_left_is_the_models():
    left, real = harness._remaining_wall_s(["a", "b"], {}, {"a": 1.0, "b": 2.0}, 2)
    assert not real and left == 2.0  # the slower run, more workers than runs


def test_a_sweep_prints_its_time_left_estimated_then_measured(tmp_path, capsys):
    _sweep(tmp_path, 2, progress=True)
    err = capsys.readouterr().err
    assert "left (estimated)" in err and "left (measured)" in err


# -- no joblib false alarm -------------------------------------------------------------------

# In every interpreter of the sweep (its loky workers too): loky's memory-leak check made to
# find a "leak" after every task, as it does where psutil sees a worker grow by 300 MB, and to
# take as long as its garbage collection does there (the parent has handed out the next run
# by the time the worker stops: that is when loky warns).
_LEAK_EVERYWHERE = """
import time
from joblib.externals.loky import process_executor as pe
pe._USE_PSUTIL, pe._MEMORY_LEAK_CHECK_DELAY, pe._MAX_MEMORY_LEAK_SIZE = True, -1.0, -1
pe._get_memory_usage = lambda pid, force_gc=False: time.sleep(0.3) or 0
"""


@pytest.mark.slow
def test_learned_planners_on_two_jobs_raise_no_worker_stopped_warning(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_LEAK_EVERYWHERE)
    script = textwrap.dedent(
        f"""
        import json, warnings
        from evaluation import harness
        from mapopt import ScenarioConfig
        cfg = ScenarioConfig.from_dict(json.loads({json.dumps(CFG.to_dict())!r}))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            harness.run_sweep(cfg, ["hover", "da-ppo", "sa-ppo"], runs=2, steps=3, seed=7,
                              out_dir={str(tmp_path / "out")!r}, jobs=2, progress=False,
                              plots=False)
        print(json.dumps([str(w.message) for w in caught]))
        """
    )
    path = os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))
    env = os.environ | {"PYTHONPATH": path}
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    caught = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not [w for w in caught if "worker stopped" in w], caught
    assert "worker stopped" not in proc.stderr.lower(), proc.stderr
