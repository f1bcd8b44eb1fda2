"""The certified bound U(t) in the harness: stored per run seed, scored as % of bound, drawn."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

import baselines.bound
from evaluation import harness, plots, store
from evaluation.harness import (
    BOUND_COLUMNS,
    DEFAULT_BOUND_SLOTS,
    PER_SLOT_COLUMNS,
    SUMMARY_KEYS,
    run_sweep,
    scenario_seed,
)
from evaluation.store import load_run
from mapopt import ScenarioConfig
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS

# small (a 100 m x 100 m x 60 m zone, 12 UEs), moving UEs: slots differ, some are not proven
CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12).replace(
    **{"mobility.model": "group_random_waypoint"}
)
POLICIES = ["hover", "random"]
RUNS, STEPS, SLOTS, SEED = 2, 20, 5, 7
NEW_KEYS = ("bound_share", "bound_share_low", "bound_share_high")


def _sweep(out, **kw):
    kw = {"progress": False, "plots": False, "bound_slots": SLOTS} | kw
    return run_sweep(CFG, POLICIES, runs=RUNS, steps=STEPS, seed=SEED, out_dir=out, **kw)


@pytest.fixture(scope="module")
def bounded(tmp_path_factory):
    """A tiny bounded sweep (2 planners, 2 runs, 20 slots, 5 bounded), with its figures."""
    out = tmp_path_factory.mktemp("bounded")
    return out, _sweep(out, plots=True)


def _copy(bounded, tmp_path):
    shutil.copytree(bounded[0], tmp_path / "copy")
    return tmp_path / "copy"


def test_every_planner_stays_below_the_bound(bounded):
    out, summary = bounded
    slots = baselines.bound.episode_slots(STEPS, SLOTS)
    assert summary.bound.slots == tuple(slots.tolist()) == (2, 6, 10, 14, 18)
    for r in range(RUNS):
        u = summary.bound.per_run[r]["bound_bps"]
        assert u.shape == (SLOTS,) and np.all(u > 0)
        for p in POLICIES:
            rate = load_run(out, p, r)["sum_rate_bps"][slots]
            assert np.all(rate <= u * (1 + 1e-9)), (p, r, rate / u)


def test_bound_share_is_the_ratio_of_sums(bounded):
    out, summary = bounded
    slots = np.asarray(summary.bound.slots)
    for p in POLICIES:
        share = [load_run(out, p, r)["sum_rate_bps"][slots].sum()
                 / summary.bound.per_run[r]["bound_bps"].sum() for r in range(RUNS)]  # fmt: skip
        s = summary.policies[p]
        assert 0 < s.bound_share <= 1
        assert s.bound_share == pytest.approx(np.mean(share), rel=1e-12)
        # fewer than 5 runs: the interval is the runs' min and max, as the table's ±95%
        assert (s.bound_share_low, s.bound_share_high) == pytest.approx((min(share), max(share)))


def test_summary_json_bound_csv_and_table(bounded):
    out, summary = bounded
    data = json.loads((out / "summary.json").read_text())
    b = data["bound"]
    assert b["available"] is True and b["note"] is None and b["method"] == "baselines.bound_episode"
    assert (b["requested"], b["steps"], b["runs"]) == (SLOTS, STEPS, RUNS)
    assert b["slots"] == [2, 6, 10, 14, 18]
    per_run = [summary.bound.per_run[r]["bound_bps"].mean() / 1e6 for r in range(RUNS)]
    assert b["per_run_bound_mbps"] == pytest.approx(per_run)
    assert b["bound_mbps"] == pytest.approx(np.mean(per_run))
    assert b["bound_low_mbps"] <= b["bound_mbps"] <= b["bound_high_mbps"]
    proven = np.concatenate([summary.bound.per_run[r]["proven"] for r in range(RUNS)])
    assert b["proven_share"] == pytest.approx(proven.mean())
    assert 0 <= b["median_s_per_slot"] < 60
    for p in POLICIES:
        assert data["policies"][p]["bound_share"] == summary.policies[p].bound_share
    with open(out / "bound.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == BOUND_COLUMNS and len(rows) == RUNS * SLOTS
    for row in rows:
        a, i = summary.bound.per_run[int(row["run"])], list(summary.bound.slots).index(
            int(row["slot"]))  # fmt: skip
        assert float(row["bound_bps"]) == a["bound_bps"][i]
        assert float(row["best_bps"]) <= float(row["bound_bps"])
        assert row["proven"] == str(bool(a["proven"][i]))
    table = summary.table()
    assert "% of bound" in table.splitlines()[1]
    share = f"{summary.policies['hover'].bound_share:.1%}"
    assert share in next(line for line in table.splitlines() if line.startswith("hover"))
    last = table.splitlines()[3 + len(POLICIES)]  # under the rows, above the verdicts
    assert last.startswith("U(t): certified upper bound on any planner's sum-rate")
    assert f"on {SLOTS} of {STEPS} slots per run; proven within 1 % on" in last
    assert f"{100 * b['proven_share']:.0f} % of them; docs/optimality.md" in last


def test_the_figure_draws_the_bound(bounded):
    out, summary = bounded
    assert (out / "sum_rate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    b = summary.bound
    fig = plots.sum_rate_figure(summary.per_slot, RUNS, CFG, (b.slots, b.slot_bound_mbps))
    lines = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_label() == plots.BOUND_LABEL]
    assert len(lines) == 1
    np.testing.assert_array_equal(lines[0].get_xdata(), b.slots)
    # drawn in Gbps, the figure's unit for sum-rates (stored in Mbps)
    drawn_gbps = np.asarray(b.slot_bound_mbps) * BPS_PER_MBPS / BPS_PER_GBPS
    np.testing.assert_allclose(lines[0].get_ydata(), drawn_gbps)
    u = np.stack([b.per_run[r]["bound_bps"] for r in range(RUNS)]) / BPS_PER_MBPS
    np.testing.assert_allclose(b.slot_bound_mbps, u.mean(axis=0))
    with pytest.raises(ValueError, match=r"bound\[1\]"):
        plots.sum_rate_figure(summary.per_slot, RUNS, CFG, (b.slots, b.slot_bound_mbps[:-1]))


def _forbid(monkeypatch, calls):
    """Count every episode played and every bound computed (by run seed)."""
    play, bound = harness.run_episode, baselines.bound.bound_episode

    def run_episode(planner, config, s_seed, p_seed, steps):
        calls.append(("run", s_seed))
        return play(planner, config, s_seed, p_seed, steps)

    def bound_episode(config, seed, steps, **kw):
        calls.append(("bound", seed))
        return bound(config, seed, steps, **kw)

    monkeypatch.setattr(harness, "run_episode", run_episode)
    monkeypatch.setattr(baselines.bound, "bound_episode", bound_episode)


def test_resume_recomputes_nothing(bounded, tmp_path, monkeypatch):
    out, calls = _copy(bounded, tmp_path), []
    _forbid(monkeypatch, calls)
    again = _sweep(out)
    assert calls == []
    assert again.to_dict() == bounded[1].to_dict()  # the stored bounds' numbers, as they were


@pytest.mark.parametrize("damage", ["record", "arrays", "missing"])
def test_a_damaged_bound_is_recomputed(bounded, tmp_path, monkeypatch, capsys, damage):
    out, calls = _copy(bounded, tmp_path), []
    npz, js = store.bound_paths(out, 1)
    if damage == "record":  # an edited field: the record's checksum fails
        js.write_text(js.read_text().replace('"wall_s": ', '"wall_s": 1'))
    elif damage == "arrays":  # another bound's arrays: the arrays' checksum fails
        a = dict(np.load(npz))
        np.savez_compressed(npz, **a | {"bound_bps": a["bound_bps"] * 2})
    else:
        npz.unlink()
    _forbid(monkeypatch, calls)
    again = _sweep(out)
    assert calls == [("bound", scenario_seed(SEED, 1))]  # that bound only, no run replayed
    named = {"record": js, "arrays": npz, "missing": None}[damage]
    err = capsys.readouterr().err
    assert named is None or f"{named}: " in err and "; recomputing" in err
    assert store.read_bound(out, 1, fingerprint=store.sweep_fingerprint(CFG, SEED, STEPS),
                            steps=STEPS, slots=np.asarray(again.bound.slots),
                            settings={"slots_requested": SLOTS, "max_programmes": 2,
                                      "gap_target": 0.01})  # fmt: skip
    np.testing.assert_array_equal(again.bound.per_run[0]["bound_bps"],
                                  bounded[1].bound.per_run[0]["bound_bps"])  # fmt: skip


def test_other_bound_settings_are_recomputed_not_the_runs(bounded, tmp_path, monkeypatch):
    out, calls = _copy(bounded, tmp_path), []
    _forbid(monkeypatch, calls)
    again = _sweep(out, bound_slots=3)
    assert sorted(calls) == sorted(("bound", scenario_seed(SEED, r)) for r in range(RUNS))
    assert again.bound.slots == (3, 10, 16)


def test_no_bound_gives_the_old_summary(bounded, tmp_path, monkeypatch):
    out, calls = _copy(bounded, tmp_path), []
    shutil.rmtree(out / "bound")
    (out / "bound.csv").unlink()
    _forbid(monkeypatch, calls)
    off = _sweep(out, bound_slots=0)
    assert calls == []  # the runs are kept; no bound is computed
    assert not (out / "bound").exists() and not (out / "bound.csv").exists()
    assert "bound" not in off.files and off.bound is None
    data = json.loads((out / "summary.json").read_text())
    assert data["bound"] is None
    on = bounded[1].to_dict()
    for p in POLICIES:
        s = data["policies"][p]
        assert list(s)[: len(SUMMARY_KEYS)] == list(SUMMARY_KEYS)
        assert all(s[k] is None for k in NEW_KEYS)
        assert {k: x for k, x in s.items() if k not in NEW_KEYS} == {
            k: x for k, x in on["policies"][p].items() if k not in NEW_KEYS}  # fmt: skip
    assert {k: x for k, x in data.items() if k not in ("bound", "policies")} == {
        k: x for k, x in json.loads(json.dumps(on)).items() if k not in ("bound", "policies")
    }
    # per_slot.csv is the same file, byte for byte, with or without the bound
    assert (out / "per_slot.csv").read_bytes() == (bounded[0] / "per_slot.csv").read_bytes()
    assert tuple((out / "per_slot.csv").read_text().splitlines()[0].split(",")) == PER_SLOT_COLUMNS
    # the table: no % of bound column, no U(t) line; the rest as with the bound
    table, with_bound = off.table().splitlines(), bounded[1].table().splitlines()
    assert "% of bound" not in table[1] and not any(t.startswith("U(t)") for t in table)
    rows = 3 + len(POLICIES)  # the reference line, header, rule and one row per policy
    assert table[0] == with_bound[0]
    assert table[rows:] == with_bound[rows + 1 :]


def test_the_default_bounds_a_few_slots():
    assert DEFAULT_BOUND_SLOTS == 4
    import inspect

    assert inspect.signature(run_sweep).parameters["bound_slots"].default == DEFAULT_BOUND_SLOTS


def test_more_slots_than_the_episode_bound_every_slot(tmp_path):
    s = run_sweep(CFG, ["hover"], runs=1, steps=3, seed=SEED, out_dir=tmp_path, progress=False,
                  plots=False, bound_slots=10)  # fmt: skip
    assert s.bound.slots == (0, 1, 2)
    assert "on 3 of 3 slots per run" in s.table().splitlines()[4]


@pytest.mark.parametrize("value", [-1, 1.5, True, "4", None, 10**13])
def test_bad_bound_slots_are_refused(tmp_path, value):
    with pytest.raises(ValueError, match=r"bound_slots=.* is invalid: must be an integer in \[0,"):
        _sweep(tmp_path, bound_slots=value)
    assert not (tmp_path / "runs").exists()  # refused before any run
    with pytest.raises(ValueError, match=r"bound_slots=.* is invalid"):
        harness.summarise(tmp_path, CFG, POLICIES, RUNS, STEPS, SEED, bound_slots=value)
    with pytest.raises(ValueError, match=r"bound_slots=.* is invalid"):
        harness.estimate_sweep(CFG, POLICIES, RUNS, STEPS, bound_slots=value)


def test_the_estimate_counts_the_bound():
    off = harness.estimate_sweep(CFG, POLICIES, RUNS, STEPS)
    on = harness.estimate_sweep(CFG, POLICIES, RUNS, STEPS, bound_slots=SLOTS)
    each = harness.BOUND_CPU_S_PER_SLOT * (CFG.n_maps * CFG.n_ues / 75) ** 2.6  # (3, 12)
    assert on.cpu_s == pytest.approx(off.cpu_s + RUNS * SLOTS * each)


def test_the_realistic_preset_has_no_bound_and_says_why(tmp_path, monkeypatch):
    cfg = ScenarioConfig.preset("realistic").replace(area_size_m=100.0, max_altitude_m=60.0,
                                                     n_ues=6)  # fmt: skip
    calls = []
    _forbid(monkeypatch, calls)
    s = run_sweep(cfg, ["hover"], runs=2, steps=3, seed=SEED, out_dir=tmp_path, progress=False,
                  plots=True, preset="realistic")  # fmt: skip
    assert [c for c in calls if c[0] == "bound"] == []  # refused up front, nothing computed
    assert not s.bound.available and s.bound.slots == () and s.bound.bound_mbps is None
    assert "config.link.shadowing_correlation='distance'" in s.bound.note
    assert s.policies["hover"].bound_share is None
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["bound"]["available"] is False and data["bound"]["note"] == s.bound.note
    assert not (tmp_path / "bound.csv").exists() and not (tmp_path / "bound").exists()
    table = s.table().splitlines()
    assert "% of bound" in table[1] and "n/a" in table[3]
    assert table[4].startswith("U(t): not available for this config (config.link.")
    assert table[4].endswith("; docs/optimality.md")


@pytest.mark.slow
def test_the_bound_runs_in_the_worker_pool(tmp_path):
    """jobs=2: the bound tasks go through the loky pool beside the runs; same slots, R <= U."""
    s = _sweep(tmp_path, jobs=2, bound_slots=2)
    assert s.bound.slots == (5, 15)
    for r in range(RUNS):
        assert store.bound_paths(tmp_path, r)[1].is_file()
        u = s.bound.per_run[r]["bound_bps"]
        for p in POLICIES:
            assert np.all(load_run(tmp_path, p, r)["sum_rate_bps"][[5, 15]] <= u * (1 + 1e-9))


def test_bound_runs_bounds_the_first_runs_only(bounded, tmp_path):
    """bound_runs=1 of 2 runs: one run seed's U(t) stored, % of bound over that run alone (the
    same as the full sweep's run 0), and the table says on which runs."""
    out, full = bounded
    summary = _sweep(tmp_path, bound_runs=1)
    assert sorted(p.name for p in (tmp_path / "bound").iterdir()) == [
        "run_00000.json",
        "run_00000.npz",
    ]
    assert summary.bound.runs == 1 and set(summary.bound.per_run) == {0}
    u = summary.bound.per_run[0]["bound_bps"]
    np.testing.assert_array_equal(u, full.bound.per_run[0]["bound_bps"])
    slots = np.asarray(summary.bound.slots)
    for p in POLICIES:
        share = load_run(out, p, 0)["sum_rate_bps"][slots].sum() / u.sum()
        assert summary.policies[p].bound_share == pytest.approx(share, rel=1e-12)
    assert f"slots per run of the first 1 of {RUNS} runs; proven" in summary.table()
    est = harness.estimate_sweep(CFG, POLICIES, RUNS, STEPS, 1, "local", SLOTS, 1)
    every = harness.estimate_sweep(CFG, POLICIES, RUNS, STEPS, 1, "local", SLOTS)
    one = harness.bound_cpu_s(STEPS, SLOTS, CFG.n_maps, CFG.n_ues)
    assert every.cpu_s - est.cpu_s == pytest.approx(one)


def test_the_bound_cost_grows_with_the_deployment():
    """The estimate's bounded slot: 0.4 s at (3, 25), more at (6, 100), capped."""
    assert harness.bound_cpu_s(300, 4) == pytest.approx(4 * harness.BOUND_CPU_S_PER_SLOT)
    assert harness.bound_cpu_s(300, 1, 6, 100) == pytest.approx(95, rel=0.1)  # measured 95 s
    assert harness.bound_cpu_s(300, 1, 20, 1000) == harness.BOUND_CPU_S_MAX_PER_SLOT
    assert harness.bound_cpu_s(3, 4) == pytest.approx(3 * harness.BOUND_CPU_S_PER_SLOT)
