"""``mapopt reproduce``: every figure, its CSV, the table and results.md, on tiny sizes."""

from __future__ import annotations

import csv
import dataclasses
import shlex
import string
from pathlib import Path

import numpy as np
import pytest

from baselines.receding_horizon import SCALE_OPTIONS
from evaluation import cli
from evaluation import reproduce as rep
from evaluation.policies import parse_policy, split_policy_list
from evaluation.stats import UNSEPARATED
from evaluation.store import load_run, loads_json

# Smaller than --quick: every figure and sweep, a few slots each (well under a minute).
TINY = rep.quick_settings(
    runs=2,
    steps=6,
    fig4_steps=5,
    grid_runs=1,
    grid_steps=4,
    grid_maps=(2,),
    grid_ues=(10,),
    grid_speeds=(3.0,),
    scale_maps=2,
    scale_ues=12,
    scale_runs=1,
    scale_steps=4,
    jobs=1,
)
FILES = (
    "figures/fig3_learning.png",
    "figures/fig3_learning.csv",
    "figures/fig4_sum_rate_static_moving.png",
    "figures/fig4_sum_rate_static_moving.csv",
    "figures/fig5_sum_rate_long.png",
    "figures/fig5_sum_rate_long.csv",
    "figures/fig6_sum_rate_vs_tau.png",
    "figures/fig6_sum_rate_vs_tau.csv",
    "figures/table_planners.csv",
    "figures/table_planners.md",
    "figures/grid_generalisation.png",
    "figures/grid_generalisation.csv",
    "figures/grid_generalisation.md",
    "figures/table_scale.csv",
    "figures/table_scale.md",
    "results.md",
    "reproduce.json",
)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    result = rep.reproduce(TINY, out, progress=False, log=lambda _text: None)
    return out, result


@pytest.mark.slow
def test_every_figure_and_csv_is_written(done):
    out, result = done
    for name in FILES:
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert {p.resolve() for p in result.files.values()} >= {(out / n).resolve() for n in FILES}
    for exp in rep.plan(TINY):  # one resumable sweep directory per experiment
        assert (out / "sweeps" / exp.name / "summary.json").is_file()


@pytest.mark.slow
def test_table_has_a_row_per_planner_and_served_at_most_one(done):
    out, _ = done
    rows = _rows(out / "figures" / "table_planners.csv")
    assert [r["policy"] for r in rows] == list(rep.table_policies(TINY))
    assert {"hover", "random", "receding-horizon", "da-ppo", "da-ppo:greedy=false"} <= {
        r["policy"] for r in rows
    }
    assert {f"centralized:tau={t}" for t in rep.TAU_VALUES if t > 1} <= {r["policy"] for r in rows}
    for r in rows:
        assert 0.0 <= float(r["served_fraction"]) <= 1.0 + 1e-12, r
        assert float(r["sum_rate_mbps"]) > 0 and float(r["decision_ms"]) >= 0
        assert int(r["runs"]) == TINY.runs and int(r["steps"]) == TINY.steps
        assert float(r["worst_run_sum_rate_mbps"]) <= float(r["sum_rate_mbps"]) + 1e-9, r
    md = (out / "figures" / "table_planners.md").read_text()
    assert md.count("\n| ") == len(rows) + 1  # a row per planner and the demand bound
    for r in _rows(out / "figures" / "grid_generalisation.csv"):
        assert 0.0 <= float(r["served_fraction"]) <= 1.0 + 1e-12, r


@pytest.mark.slow
def test_table_at_scale_has_its_planners_sizes_and_runs(done):
    out, _ = done
    rows = _rows(out / "figures" / "table_scale.csv")
    assert [r["policy"] for r in rows] == list(rep.scale_policies(TINY))
    assert [r["policy"] for r in rows] == [
        "hover",
        "centralized",
        TINY.da_policy,
        TINY.scale_rh_policy,
    ]
    for r in rows:
        assert int(r["runs"]) == TINY.scale_runs and int(r["steps"]) == TINY.scale_steps
        assert float(r["sum_rate_mbps"]) > 0 and 0 <= float(r["served_fraction"]) <= 1 + 1e-12
    meta = loads_json((out / "reproduce.json").read_text())
    exp = meta["experiments"]["scale-M2-K12"]
    assert (exp["maps"], exp["ues"], exp["runs"], exp["steps"]) == (2, 12, 1, 4)
    assert exp["scenario"] == "moving" and exp["done"]
    md = (out / "results.md").read_text()
    section = md[md.index("## At scale: 2 MAPs and 12 UEs") :]
    assert "1 deployments of 4 slots" in section and "figures/table_scale.csv" in section
    assert section.count("\n| ") == len(rows) + 2  # header, a row per planner, demand bound


def test_scale_experiment_sizes_full_and_quick():
    """The full plan runs (20, 1000) with 3 runs x 100 slots; --quick a much smaller K."""
    full = {e.name: e for e in rep.plan(rep.Settings())}["scale-M20-K1000"]
    assert (full.maps, full.ues, full.runs, full.steps, full.scenario) == (
        20,
        1000,
        3,
        100,
        "moving",
    )
    assert "centralized" in full.policies
    # the receding horizon runs with its options for this size, which the policy string names
    assert rep.DEFAULT_SCALE_RH_POLICY in full.policies
    assert parse_policy(rep.DEFAULT_SCALE_RH_POLICY).options == dict(SCALE_OPTIONS)
    only_scale = rep.plan(rep.Settings(figures=("scale",)))
    assert [e.name for e in only_scale] == ["scale-M20-K1000"]
    assert "scale-M20-K1000" not in {e.name for e in rep.plan(rep.Settings(figures=("extra",)))}
    quick = {e.name: e for e in rep.plan(rep.quick_settings())}["scale-M4-K40"]
    assert quick.ues <= 50 and quick.runs * quick.steps <= 40
    est = rep.estimate([quick], Path("nonexistent"), jobs=1)
    assert est["cpu_s"] < 30  # keeps --quick fast
    assert rep.plan(rep.Settings(figures=("5",)))[-1].name == "moving-long"  # only with extra
    with pytest.raises(ValueError, match="scale_ues"):
        rep.Settings(scale_ues=0)


@pytest.mark.slow
def test_curves_have_every_slot_and_stay_under_the_demand(done):
    out, _ = done
    fig4 = _rows(out / "figures" / "fig4_sum_rate_static_moving.csv")
    assert len(fig4) == 2 * len(rep.fig4_policies(TINY)) * TINY.fig4_steps
    fig5 = _rows(out / "figures" / "fig5_sum_rate_long.csv")
    assert len(fig5) == len(rep.fig5_policies(TINY)) * TINY.steps
    assert {r["policy"] for r in fig5} == set(rep.fig5_policies(TINY))
    for r in fig4 + fig5:
        assert 0 <= float(r["sum_rate_mbps_mean"]) <= float(r["demand_mbps_mean"]) + 1e-6
        assert 0 <= float(r["load_mean"]) <= 1
    fig6 = _rows(out / "figures" / "fig6_sum_rate_vs_tau.csv")
    taus = [int(r["tau_c"]) for r in fig6 if r["tau_c"]]
    assert taus == list(rep.TAU_VALUES)
    assert {r["policy"] for r in fig6} >= {TINY.da_policy, TINY.rh_policy, "demand"}
    fig3 = _rows(out / "figures" / "fig3_learning.csv")
    assert {r["algo"] for r in fig3} == {"DA-PPO", "SA-PPO"}


@pytest.mark.slow
def test_planners_share_the_realisations(done):
    out, _ = done
    sweep = out / "sweeps" / "moving-long"
    for r in range(TINY.runs):
        ref = load_run(sweep, "hover", r)["total_demand_bps"]
        for p in (TINY.da_policy, "centralized", TINY.rh_policy):
            np.testing.assert_array_equal(load_run(sweep, p, r)["total_demand_bps"], ref)


@pytest.mark.slow
def test_results_md_names_each_figure_command_and_seed(done):
    out, _ = done
    md = (out / "results.md").read_text()
    for name in FILES[:-2]:
        if not name.endswith(".md"):
            assert name in md, name
    assert "Seed 0" in md and "mapopt reproduce --quick" in md and "Quick mode" in md
    assert "this invocation computed" not in md  # the fixture computed every run itself
    for exp in rep.plan(TINY):
        assert exp.compare_command(out) in md or exp.name.startswith("grid-")
    meta = loads_json((out / "reproduce.json").read_text())  # strict JSON
    assert meta["settings"]["runs"] == TINY.runs and all(
        e["done"] for e in meta["experiments"].values()
    )


@pytest.mark.slow
def test_a_second_run_resumes_without_new_runs(done):
    out, _ = done
    again = rep.reproduce(TINY.replace(figures=("6",)), out, progress=False, log=lambda _t: None)
    assert again.estimate["runs_pending"] == 0
    assert (out / "figures" / "fig6_sum_rate_vs_tau.png").is_file()
    total = again.estimate["runs_total"]
    assert f"this invocation computed 0 of {total} runs" in (out / "results.md").read_text()


@pytest.mark.slow
def test_sweeps_are_the_ones_compare_would_run(done):
    """``mapopt compare`` with the printed arguments builds the same config (same run files)."""
    out, _ = done
    parser = cli.build_parser()
    for exp in rep.plan(TINY):
        argv = shlex.split(exp.compare_command(out))[1:]
        args = parser.parse_args(argv)
        assert cli._config_from(args) == exp.config, exp.name
        assert split_policy_list(args.policies) == list(exp.policies)


def test_full_plan_has_the_papers_sizes_and_an_estimate(tmp_path):
    full = rep.Settings()
    exps = {e.name: e for e in rep.plan(full)}
    assert exps["moving-long"].runs == 50 and exps["moving-long"].steps == 1000
    assert exps["fig4-static"].steps == 300 and exps["fig4-moving"].runs == 50
    assert sum(n.startswith("grid-") for n in exps) == 3 * 3 * 2
    est = rep.estimate(list(exps.values()), tmp_path, jobs=2)
    assert est["runs_pending"] == est["runs_total"] > 1000
    assert 600 < est["wall_s"] < 48 * 3600
    assert rep.plan(full.replace(figures=("3",))) == []


@pytest.mark.parametrize(
    "argv",
    [
        ["reproduce", "--figures", "7"],
        ["reproduce", "--figures", "1"],
        ["reproduce", "--figures", "3,,4"],
        ["reproduce", "--figures", "4,4"],
        ["reproduce", "--runs", "0"],
        ["reproduce", "--steps", "x"],
        ["reproduce", "--jobs", "0"],
        ["reproduce", "--grid-maps", "2,x"],
        ["reproduce", "--grid-speeds", "-1"],
        ["reproduce", "--figures", "3", "--da-metrics", "/nonexistent/metrics.csv"],
        ["reproduce", "--figures", "4", "--da-policy", "hover"],
        ["reproduce", "--figures", "4", "--da-policy", "da-ppo:bogus=1"],
        ["reproduce", "--figures", "5", "--rh-policy", "nonsense"],
        ["reproduce", "--quick", "--bogus"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, argv):
    rc = cli.main([*argv, "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mapopt: error: "), err
    assert "Traceback" not in out + err
    assert not (tmp_path / "out").exists()


def test_cli_estimate_and_figure_3(capsys, tmp_path):
    out = tmp_path / "r"
    assert cli.main(["reproduce", "--quick", "--estimate", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "moving-long" in text and "runs to compute" in text
    assert not out.exists()
    rc = cli.main(["reproduce", "--figures", "3", "--out", str(out), "--no-progress"])
    printed, err = capsys.readouterr()
    assert rc == 0, err
    assert (out / "figures" / "fig3_learning.png").is_file()
    assert "results.md" in printed and "estimated" in err
    md = (out / "results.md").read_text()
    assert "## Figure 3: learning convergence" in md and "Figure 4" not in md


def test_settings_are_validated():
    with pytest.raises(ValueError, match="runs"):
        rep.Settings(runs=0)
    with pytest.raises(ValueError, match="figures=.*the paper's figure numbers"):
        rep.Settings(figures=("1",))  # the paper's Figs. 1-2 are diagrams
    with pytest.raises(ValueError, match="grid_speeds"):
        rep.Settings(grid_speeds=(float("nan"),))
    assert rep.quick_settings().figures == rep.FIGURE_KEYS
    assert rep.settings_argv(rep.Settings()) == ["--seed", "0"]


def test_phases_line_reads_the_curves():
    from types import SimpleNamespace

    rate_gbps = np.r_[np.linspace(10.0, 20.0, 50), np.full(50, 20.0), np.full(400, 18.0)]
    rate_mbps, load = rate_gbps * rep.MBPS_PER_GBPS, np.full(500, 0.3)
    per_slot = {"hover": {"sum_rate_mbps_mean": rate_mbps, "load_mean": load}}
    line = rep._phases_line(SimpleNamespace(steps=500, per_slot=per_slot), ["hover"])
    # settled (slots 100-499) = 18: 95 % of it (17.1) is first reached at slot 35
    assert "20.00 over slots 100-249" not in line and "18.00 over slots 100-249" in line
    assert "18.00 over slots 250-499" in line
    assert "first at slot 35" in line and "highest of slots 0-99 at slot 49" in line
    assert "mean MAP load 0.300 over slots 50-499" in line


def test_learned_goals_read_each_target_from_the_runs():
    from types import SimpleNamespace

    s = rep.Settings()
    greedy, sampled = s.da_policy, rep._greedy_twin(s.da_policy)
    central, rh = rep.centralized_policy(1), s.rh_policy

    def sweep(runs, steps=300, curves=None):
        policies = {
            p: SimpleNamespace(per_run_sum_rate_mbps=tuple(r), sum_rate_mbps=float(np.mean(r)))
            for p, r in runs.items()
        }
        per_slot = {p: {"sum_rate_mbps_mean": c} for p, c in (curves or {}).items()}
        return SimpleNamespace(policies=policies, per_slot=per_slot, steps=steps)

    ten = np.full(10, 100.0)
    static = sweep({central: ten, greedy: np.r_[np.full(9, 102.0), 80.0], sampled: ten + 1})
    drifting = np.r_[np.full(500, 100.0), np.full(500, 98.0)]  # -2 % in the second half
    long = sweep(
        {central: ten, rh: ten + 4, greedy: ten + 2, sampled: ten + 1},
        steps=1000,
        curves={greedy: drifting, sampled: np.full(1000, 101.0)},
    )
    cell = lambda da: sweep({central: ten, greedy: ten * da})  # noqa: E731
    done = {"fig4-static": static, rep.LONG_SWEEP: long, "grid-a": cell(1.05), "grid-b": cell(0.97)}
    got = {(g.sweep, g.goal): g for g in rep.learned_goals(s, done)}
    verdict = {k: g.holds for k, g in got.items()}
    name = {p: rep.label(p) for p in (greedy, sampled, central, rh)}
    # static: greedy 99.8 / 100 with one deployment at 0.8; sampled 1.01 everywhere
    assert verdict[("fig4-static", f"{name[greedy]} >= 1 x {name[central]}")] is False
    # its point estimate (0.998) is below 1, but the paired interval straddles 1: the runs
    # cannot tell, and the verdict says so instead of "does not hold"
    straddle = got[("fig4-static", f"{name[greedy]} >= 1 x {name[central]}")]
    assert straddle.verdict == UNSEPARATED, straddle
    low, high = (float(v) for v in straddle.measured.split("[")[1].rstrip("]").split(", "))
    assert low < 1.0 < high
    assert verdict[("fig4-static", f"{name[sampled]} >= 1 x {name[central]}")] is True
    lowest = got[("fig4-static", f"{name[greedy]}: no deployment below 0.9 x {name[central]}")]
    assert not lowest.holds and lowest.measured == "lowest 0.800; 1 of 10 below"
    gap = got[("fig4-static", f"{name[greedy]} and {name[sampled]} within 1%")]
    assert not gap.holds and gap.measured == "1.19% apart"
    # moving: 102 / 104 = 0.981 of the receding horizon; 101 / 104 = 0.971; both >= 0.97
    assert got[(rep.LONG_SWEEP, f"{name[greedy]} >= 0.97 x {name[rh]}")].measured.startswith(
        "0.981 [0.981, 0.981]"
    )
    assert verdict[(rep.LONG_SWEEP, f"{name[sampled]} >= 0.97 x {name[rh]}")] is True
    drift = [g for (w, k), g in got.items() if w == rep.LONG_SWEEP and "no drift" in k]
    assert [g.holds for g in drift] == [False, True] and "(-2.0%)" in drift[0].measured
    grid = got[("grid-*", f"{name[greedy]} >= {name[central]} in every grid cell")]
    assert not grid.holds and grid.measured == "lowest 0.970 (grid-b); 1 of 2 cells below"
    md = rep.goals_markdown(list(got.values()))
    assert md.count("\n") == len(got) + 1 and md.count("**does not hold**") == 4
    assert md.count(f"| {UNSEPARATED} |") == 1
    assert rep.learned_goals(s, {}) == []  # nothing finished: no rows


def test_report_prose_comes_from_the_template(done, monkeypatch):
    _, result = done
    md = rep._report_markdown(result, "mapopt reproduce", None)  # results.md of the fixture
    assert "$" not in md and "<!--" not in md  # every field filled, no marker left
    assert "## The learned planner against the model-based ones" in md
    headings = [line for line in md.splitlines() if line.startswith("## Figure")]
    assert [h.split(":")[0] for h in headings] == [f"## Figure {n}" for n in (3, 4, 5, 6)]
    blocks = dict(rep.report_template())
    assert all(any(h in b.template for b in blocks.values()) for h in headings)
    blocks["fig5"] = string.Template("## Figure 5, reworded for $runs runs")
    monkeypatch.setattr(rep, "report_template", lambda: blocks)
    changed = rep._report_markdown(result, "mapopt reproduce", None)
    assert f"## Figure 5, reworded for {TINY.runs} runs" in changed
    assert "## Figure 5: sum-rate and load" not in changed


def test_check_builds_no_planner(monkeypatch):
    from evaluation.policies import PolicySpec

    def refuse(self):
        raise AssertionError(f"built {self.text}")

    monkeypatch.setattr(PolicySpec, "make", refuse)
    rep.check(TINY)  # every policy of every sweep: parsed and its options checked, none built
    with pytest.raises(ValueError, match="bogus"):
        rep.check(TINY.replace(da_policy="da-ppo:bogus=1"))


def test_policy_aliases_are_resolved_once():
    assert rep.label("centralized:tau_c=10") == rep.label("centralized:tau=10")
    assert rep.label("centralized:tau=10") != rep.label("centralized")
    model = rep.COST_MODEL
    spellings = ("centralized:tau=10", "centralized:tau_c=10")
    cost = {p: model.run_cpu_s(p, 3, 25, 100) for p in spellings}
    assert len(set(cost.values())) == 1
    assert model.run_cpu_s("centralized", 3, 25, 100) != cost["centralized:tau=10"]
    twin = rep._greedy_twin("da-ppo:checkpoint=runs/x.pt")
    assert twin == "da-ppo:checkpoint=runs/x.pt,greedy=false"


def test_cost_model_coefficients_act_on_their_planner_only():
    base = rep.CostModel()
    slow = dataclasses.replace(base, rh_ms_per_slot_moving=2 * base.rh_ms_per_slot_moving)
    args = (3, 25, 100)
    assert slow.run_cpu_s("receding-horizon", *args) > base.run_cpu_s("receding-horizon", *args)
    for p in ("hover", "centralized", "da-ppo"):
        assert slow.run_cpu_s(p, *args) == base.run_cpu_s(p, *args), p
    static = base.run_cpu_s("receding-horizon", *args, static=True)
    assert static == slow.run_cpu_s("receding-horizon", *args, static=True)
    exps = rep.plan(TINY)
    est = rep.estimate(exps, Path("nonexistent"), jobs=1, model=slow)
    assert est["cpu_s"] > rep.estimate(exps, Path("nonexistent"), jobs=1)["cpu_s"]


def test_settings_take_numpy_numbers_and_lists():
    s = rep.Settings(runs=np.int64(3), grid_maps=[2, 4], grid_speeds=np.array([0.8, 3.0]))
    assert s.runs == 3 and type(s.runs) is int
    assert s.grid_maps == (2, 4) and s.grid_speeds == (0.8, 3.0)
    with pytest.raises(ValueError, match="jobs=0"):
        rep.Settings(jobs=0)
    with pytest.raises(ValueError, match="grid_ues"):
        rep.Settings(grid_ues=())
    with pytest.raises(ValueError, match="rh_policy"):
        rep.Settings(rh_policy="hover")


def test_cost_model_counts_the_receding_horizons_ue_groups_and_starts():
    model = rep.COST_MODEL
    rh = "receding-horizon"
    # at the paper's size the UEs fit in the groups: the cap changes nothing
    assert model.run_cpu_s(f"{rh}:max_ue_groups=32", 3, 25, 100) == model.run_cpu_s(rh, 3, 25, 100)
    # at K = 1000 the NLP has max_ue_groups columns, not K (none: every UE a column)
    capped = model.run_cpu_s(f"{rh}:max_ue_groups=32", 20, 1000, 100)
    assert (
        capped
        < model.run_cpu_s(rh, 20, 1000, 100)
        < model.run_cpu_s(f"{rh}:max_ue_groups=none", 20, 1000, 100)
    )
    # fewer first-slot starts, less; the later slots are the same
    one_slot = model.run_cpu_s(f"{rh}:n_random_starts=0", 3, 25, 1)
    assert one_slot < model.run_cpu_s(rh, 3, 25, 1)
    fewer = model.run_cpu_s(f"{rh}:n_random_starts=0", 3, 25, 101) - one_slot
    assert fewer == pytest.approx(model.run_cpu_s(rh, 3, 25, 101) - model.run_cpu_s(rh, 3, 25, 1))


def test_paper_policies_are_in_the_table_and_set_from_the_command_line(capsys, tmp_path):
    table = rep.table_policies(rep.Settings())
    assert {"da-ppo-paper:greedy=false", "da-ppo-paper"} <= set(table)
    assert "da-ppo-paper" not in rep.table_policies(rep.Settings(paper_policies=()))
    assert rep.Settings(da_policy="da-ppo-paper:greedy=false").da_policy.startswith("da-ppo-p")
    with pytest.raises(ValueError, match="da_policy"):
        rep.Settings(da_policy="sa-ppo")
    base = ["reproduce", "--quick", "--estimate", "--out", str(tmp_path / "r")]
    assert cli.main([*base, "--paper-policies", "none"]) == 0
    assert "da-ppo-paper" not in capsys.readouterr().out
    assert rep.settings_argv(rep.Settings(paper_policies=())) == [
        "--seed",
        "0",
        "--paper-policies",
        "none",
    ]
    assert cli.main([*base, "--paper-policies", "da-ppo-paper:bogus=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'da-ppo-paper:bogus=1': unknown option" in err[0], err
    assert cli.main([*base, "--paper-policies", "da-ppo-paper:greedy"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mapopt: error: paper_policies: policy"), err


def test_the_estimate_counts_a_run_of_another_planner_identity_as_pending(tmp_path):
    import json

    from evaluation.harness import run_sweep
    from evaluation.store import run_paths

    exp = rep.Experiment("tiny", "static", 2, 5, 0.8, ("hover", "da-ppo"), 2, 3, 0)
    run_sweep(exp.config, list(exp.policies), 2, 3, 0, tmp_path / "sweeps" / "tiny",
              progress=False, plots=False)  # fmt: skip
    assert rep.estimate([exp], tmp_path, jobs=1)["runs_pending"] == 0
    js = run_paths(tmp_path / "sweeps" / "tiny", "da-ppo", 1)[1]
    record = json.loads(js.read_text())
    record["planner_identity"]["tensors_sha256"] = "0" * 64  # played by other weights
    js.write_text(json.dumps(record))
    assert rep.estimate([exp], tmp_path, jobs=1)["runs_pending"] == 1
