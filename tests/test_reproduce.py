"""``mapopt reproduce`` (``evaluation.study``): every figure, its CSV, the table and
results.md on tiny sizes; the settings, the estimate, resuming and the goals."""

from __future__ import annotations

import csv
import importlib.resources
import json
import re
import shlex
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from baselines.receding_horizon import SCALE_OPTIONS
from evaluation import cli, harness, plots, study
from evaluation.harness import BOUND_CPU_S_PER_SLOT, COST_MODEL, CostModel
from evaluation.policies import PolicySpec, parse_policy
from evaluation.stats import FAILS, HOLDS, UNSEPARATED
from evaluation.store import load_run, loads_json, run_paths

QUIET = {"progress": False, "log": lambda _text: None}
# Smaller than --quick: every figure and sweep, a few slots each (well under a minute).
TINY = study.study_settings(
    "reproduce",
    quick=True,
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
SWEEPS = ("fig4-static", "fig4-moving", "moving-long", "grid-M2-K10-v3", "scale-M2-K12")
FIG4 = ("centralized:tau=200", TINY.da_policy, TINY.rh_policy)  # the paper's figure 4
FIG5 = ("centralized", "centralized:tau=200", TINY.da_policy, TINY.rh_policy)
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
SIZES = re.compile(r"^\s*(\S+)\s+(\d+) planners x (\d+) runs x (\d+) slots")


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _meta(out: Path) -> dict:
    return loads_json((out / "reproduce.json").read_text())  # strict JSON


def _sizes(est: dict) -> dict[str, tuple[int, int, int]]:
    """experiment -> (planners, runs, slots), read from the estimate's printed lines."""
    found = (SIZES.match(line) for line in est["text"])
    return {m[1]: (int(m[2]), int(m[3]), int(m[4])) for m in found if m}


def _compare_commands(md: str) -> list[str]:
    return re.findall(r"`(mapopt compare [^`]*)`", md)


def _tree(where: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p): (p.stat().st_mtime_ns, p.read_bytes()) for p in where.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    return out, study.run("reproduce", TINY, out, **QUIET)


@pytest.fixture(scope="module")
def full_estimate(tmp_path_factory):
    """The estimate of the paper's sizes (nothing stored), with 2 runs at once."""
    where = tmp_path_factory.mktemp("nothing")
    return study.estimate("reproduce", study.study_settings("reproduce", jobs=2), where)


@pytest.mark.slow
def test_every_figure_and_csv_is_written(done):
    out, result = done
    for name in FILES:
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert Path(result.out_dir) == out
    assert {p.resolve() for p in result.files.values()} >= {(out / n).resolve() for n in FILES}
    exps = _meta(out)["experiments"]
    assert tuple(exps) == SWEEPS and set(result.summaries) == set(SWEEPS)
    for name in SWEEPS:  # one resumable sweep directory per experiment
        assert (out / "sweeps" / name / "summary.json").is_file()
        assert Path(exps[name]["dir"]) == out / "sweeps" / name and exps[name]["done"]


@pytest.mark.slow
def test_table_has_a_row_per_planner_and_served_at_most_one(done):
    out, _ = done
    rows = _rows(out / "figures" / "table_planners.csv")
    assert [r["policy"] for r in rows] == _meta(out)["experiments"]["moving-long"]["policies"]
    assert {"hover", "random", "receding-horizon", "da-ppo", "da-ppo:greedy=false"} <= {
        r["policy"] for r in rows
    }
    assert {"sa-ppo", "sa-ppo:greedy=false", *TINY.paper_policies} <= {r["policy"] for r in rows}
    taus = {f"centralized:tau={t}" for t in (10, 50, 200, 1000)} | {"centralized"}
    assert taus <= {r["policy"] for r in rows}
    for r in rows:
        assert 0.0 <= float(r["served_fraction"]) <= 1.0 + 1e-12, r
        assert float(r["sum_rate_mbps"]) > 0 and float(r["decision_ms"]) >= 0
        assert int(r["runs"]) == TINY.runs and int(r["steps"]) == TINY.steps
        assert float(r["worst_run_sum_rate_mbps"]) <= float(r["sum_rate_mbps"]) + 1e-9, r
    md = (out / "figures" / "table_planners.md").read_text()
    assert md.count("\n| ") == len(rows) + 1  # a row per planner and the demand bound
    grid = _rows(out / "figures" / "grid_generalisation.csv")
    assert grid and _meta(out)["experiments"]["grid-M2-K10-v3"]["policies"] == [
        "da-ppo",
        "hover",
        "centralized",
    ]
    for r in grid:
        assert 0.0 <= float(r["served_fraction"]) <= 1.0 + 1e-12, r


@pytest.mark.slow
def test_table_at_scale_has_its_planners_sizes_and_runs(done):
    out, _ = done
    rows = _rows(out / "figures" / "table_scale.csv")
    assert [r["policy"] for r in rows] == ["hover", "centralized", "da-ppo", TINY.scale_rh_policy]
    for r in rows:
        assert int(r["runs"]) == TINY.scale_runs and int(r["steps"]) == TINY.scale_steps
        assert float(r["sum_rate_mbps"]) > 0 and 0 <= float(r["served_fraction"]) <= 1 + 1e-12
    exp = _meta(out)["experiments"]["scale-M2-K12"]
    assert (exp["maps"], exp["ues"], exp["runs"], exp["steps"]) == (2, 12, 1, 4)
    assert exp["scenario"] == "moving" and exp["speed_mps"] == 0.8 and exp["done"]
    md = (out / "results.md").read_text()
    section = md[md.index("## At scale: 2 MAPs and 12 UEs") :]
    assert "1 deployments of 4 slots" in section and "figures/table_scale.csv" in section
    assert section.count("\n| ") == len(rows) + 2  # header, a row per planner, demand bound


def test_scale_experiment_sizes_full_and_quick(full_estimate, tmp_path):
    """The full plan runs (20, 1000) with 3 runs x 100 slots; --quick a much smaller K."""
    assert _sizes(full_estimate)["scale-M20-K1000"] == (4, 3, 100)
    # the receding horizon runs with its options for this size, which the policy string names
    assert parse_policy(study.StudySettings().scale_rh_policy).options == dict(SCALE_OPTIONS)
    only = study.estimate("reproduce", study.study_settings("reproduce", figures="scale"), tmp_path)
    assert list(only["per_experiment_cpu_s"]) == ["scale-M20-K1000"]
    extra = study.estimate("reproduce", study.StudySettings(figures=("extra",)), tmp_path)
    assert "scale-M20-K1000" not in extra["per_experiment_cpu_s"]
    quick = study.estimate("reproduce", study.study_settings("reproduce", quick=True), tmp_path)
    planners, runs, steps = _sizes(quick)["scale-M4-K40"]
    assert runs * steps <= 40
    assert quick["per_experiment_cpu_s"]["scale-M4-K40"] < 30  # keeps --quick fast
    five = study.estimate("reproduce", study.StudySettings(figures=("5",)), tmp_path)
    assert list(five["per_experiment_cpu_s"]) == ["moving-long"]  # the table only with extra
    assert _sizes(five)["moving-long"][0] == len(FIG5)
    with pytest.raises(ValueError, match="scale_ues"):
        study.StudySettings(scale_ues=0)


@pytest.mark.slow
def test_curves_have_every_slot_and_stay_under_the_demand(done):
    out, _ = done
    fig4 = _rows(out / "figures" / "fig4_sum_rate_static_moving.csv")
    assert len(fig4) == 2 * len(FIG4) * TINY.fig4_steps
    assert {r["policy"] for r in fig4} == set(FIG4)
    fig5 = _rows(out / "figures" / "fig5_sum_rate_long.csv")
    assert len(fig5) == len(FIG5) * TINY.steps
    assert {r["policy"] for r in fig5} == set(FIG5)
    for r in fig4 + fig5:
        assert 0 <= float(r["sum_rate_mbps_mean"]) <= float(r["demand_mbps_mean"]) + 1e-6
        assert 0 <= float(r["load_mean"]) <= 1
    fig6 = _rows(out / "figures" / "fig6_sum_rate_vs_tau.csv")
    taus = [int(r["tau_c"]) for r in fig6 if r["tau_c"]]
    assert taus == [1, 10, 50, 200, 1000]
    assert {r["policy"] for r in fig6} >= {TINY.da_policy, TINY.rh_policy, "demand"}
    fig3 = _rows(out / "figures" / "fig3_learning.csv")
    assert {r["algo"] for r in fig3} == {"DA-PPO", "SA-PPO"}


@pytest.mark.slow
def test_phases_line_reads_the_curves(done):
    """Per planner of figure 5: the settled rate (from slot min(100, T // 3)), when 95 % of it
    is first reached, the early peak and the settled load, computed here from the CSV."""
    out, _ = done
    md = (out / "results.md").read_text()
    fig5 = _rows(out / "figures" / "fig5_sum_rate_long.csv")
    steps = TINY.steps
    start = load_from = min(100, steps // 3)
    for p in FIG5:
        rows = [r for r in fig5 if r["policy"] == p]
        rate = np.array([float(r["sum_rate_mbps_mean"]) for r in rows]) / 1000.0
        load = np.array([float(r["load_mean"]) for r in rows])
        reached = int(np.argmax(rate >= 0.95 * rate[start:].mean()))
        line = (
            f"{study.label(p)}: {rate[start:].mean():.2f} over slots {start}-{steps - 1} Gbps; "
            f"95 % of its settled rate first at slot {reached}; highest of slots 0-{start - 1} "
            f"at slot {int(np.argmax(rate[:start]))}; mean MAP load "
            f"{load[load_from:].mean():.3f} over slots {load_from}-{steps - 1}"
        )
        assert line in md, line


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
    outs = {shlex.split(c)[shlex.split(c).index("--out") + 1] for c in _compare_commands(md)}
    assert outs == {str(out / "sweeps" / name) for name in SWEEPS}
    meta = _meta(out)
    assert meta["settings"]["runs"] == TINY.runs and all(
        e["done"] for e in meta["experiments"].values()
    )
    assert meta["command"].startswith("mapopt reproduce --quick ") and "--seed 0" in meta["command"]


@pytest.mark.slow
def test_report_prose_comes_from_the_template(done):
    out, result = done
    md = (out / "results.md").read_text()
    # the goals' table: a row per goal of the finished sweeps, each with its measured value
    section = md[md.index("## The learned planner against the model-based ones") :]
    table = section[section.index("| goal | sweep | measured | verdict |") :].split("\n\n")[0]
    rows = study.learned_goals(TINY, result.summaries)
    assert rows and table.count("\n| ") == len(rows)  # a row each, under the separator
    for row in rows:
        measured = row["measured"]
        assert f"| {measured} |" in table, measured
    assert "$" not in md and "<!--" not in md  # every field filled, no marker left
    assert "## The learned planner against the model-based ones" in md
    headings = [line for line in md.splitlines() if line.startswith("## ")]
    figures = [h.split(":")[0] for h in headings if h.startswith("## Figure")]
    assert figures == [f"## Figure {n}" for n in (3, 4, 5, 6)]
    template = importlib.resources.files("evaluation").joinpath("studies", "reproduce.md")
    patterns = [  # the template's headings, each $field matching its filled value
        re.sub(r"\\\$(\w+|\\\{\w+\\\})", ".+", re.escape(line)) + "$"
        for line in template.read_text().splitlines()
        if line.startswith("## ")
    ]
    for h in headings:
        assert any(re.match(p, h) for p in patterns), h


@pytest.mark.slow
def test_a_second_run_resumes_without_new_runs(done, tmp_path):
    out = tmp_path / "copy"  # the fixture's output stays as it was for the other tests
    shutil.copytree(done[0], out)
    six = TINY.replace(figures=("6",))
    est = study.estimate("reproduce", six, out)
    # figure 6: tau_c = 1 to 1000, DA-PPO and the receding horizon
    assert est["runs_pending"] == 0 and est["runs_total"] == 7 * TINY.runs
    before = _tree(out / "sweeps" / "moving-long" / "runs")
    again = study.run("reproduce", six, out, **QUIET)
    assert (out / "figures" / "fig6_sum_rate_vs_tau.png").is_file()
    assert set(again.summaries) == {"moving-long"}
    assert _tree(out / "sweeps" / "moving-long" / "runs") == before  # nothing played again
    total = est["runs_total"]
    assert f"this invocation computed 0 of {total} runs" in (out / "results.md").read_text()
    assert _meta(out)["estimate"]["runs_pending"] == 0


@pytest.mark.slow
def test_the_printed_compare_commands_resume_the_same_sweeps(done, capsys):
    """``mapopt compare`` with the printed arguments builds the same config and seeds: the
    stored runs and bounds are resumed (none computed again, no file of them touched)."""
    out, _ = done
    commands = _compare_commands((out / "results.md").read_text())
    assert len(commands) >= len(SWEEPS)
    for command in dict.fromkeys(commands):
        argv = shlex.split(command)[1:]
        runs = Path(argv[argv.index("--out") + 1]) / "runs"
        bound = runs.parent / "bound"  # the bounds too: the grid's subsample is in the command
        before, bounds = _tree(runs), _tree(bound)
        assert before and bounds, command
        assert cli.main([*argv, "--jobs", "1", "--no-progress"]) == 0, capsys.readouterr().err
        assert _tree(runs) == before, command
        assert _tree(bound) == bounds, command
    capsys.readouterr()


def test_full_plan_has_the_papers_sizes_and_an_estimate(full_estimate, tmp_path):
    sizes = _sizes(full_estimate)
    assert sizes["moving-long"][1:] == (50, 1000)
    assert sizes["fig4-static"][2] == 300 and sizes["fig4-moving"][1] == 50
    assert sum(n.startswith("grid-") for n in sizes) == 3 * 3 * 2
    assert set(sizes) == set(full_estimate["per_experiment_cpu_s"])
    est = full_estimate
    assert est["runs_pending"] == est["runs_total"] > 1000
    assert est["parallel"] <= 2 and 600 < est["wall_s"] < 48 * 3600
    one = study.estimate("reproduce", study.study_settings("reproduce", jobs=1), tmp_path)
    assert one["cpu_s"] == est["cpu_s"]
    if est["parallel"] == 2:  # two cores or more: two runs at once take less wall time
        assert one["wall_s"] > est["wall_s"]
    assert "runs to compute" in est["text"][-1]
    nothing = study.estimate("reproduce", study.StudySettings(figures=("3",)), tmp_path)
    assert nothing["runs_total"] == 0 and nothing["per_experiment_cpu_s"] == {}


def test_the_estimate_prices_each_run_with_the_cost_model(tmp_path):
    """The estimate's CPU seconds are the harness's cost model over the planned runs, plus the
    certified bound's per bounded slot of each run seed (none when ``bound_slots=0``)."""
    s = TINY.replace(figures=("scale",))
    est = study.estimate("reproduce", s, tmp_path)
    policies = ("hover", "centralized", s.da_policy, s.scale_rh_policy)
    cost = sum(COST_MODEL.run_cpu_s(p, 2, 12, 4, 0.8, False) for p in policies)
    bound = harness.bound_cpu_s(4, s.bound_slots, 2, 12)
    assert bound == pytest.approx(min(s.bound_slots, 4) * BOUND_CPU_S_PER_SLOT * (24 / 75) ** 2.6)
    assert s.bound_slots > 0
    scale = est["per_experiment_cpu_s"]["scale-M2-K12"]
    assert scale == pytest.approx(s.scale_runs * (cost + bound))
    assert est["runs_total"] == est["runs_pending"] == len(policies) * s.scale_runs
    unbounded = study.estimate("reproduce", s.replace(bound_slots=0), tmp_path)
    assert unbounded["per_experiment_cpu_s"]["scale-M2-K12"] == pytest.approx(s.scale_runs * cost)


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
    expected = study.estimate("reproduce", study.study_settings("reproduce", quick=True), out)
    assert [line.split(":")[0] for line in expected["text"]] == [
        line.split(":")[0] for line in text.strip().splitlines()
    ]
    assert not out.exists()
    rc = cli.main(["reproduce", "--figures", "3", "--out", str(out), "--no-progress"])
    printed, err = capsys.readouterr()
    assert rc == 0, err
    assert (out / "figures" / "fig3_learning.png").is_file()
    assert "results.md" in printed and "estimated" in err
    md = (out / "results.md").read_text()
    assert "## Figure 3: learning convergence" in md and "Figure 4" not in md


def test_the_recorded_command_gives_the_same_settings_back(capsys, tmp_path):
    """reproduce.json's command names only what differs from the defaults (the seed always),
    and that command, run again, records the same settings."""
    s = study.study_settings("reproduce", figures=("3",), paper_policies=(), grid_maps=(2, 4))
    result = study.run("reproduce", s, tmp_path / "a", **QUIET)
    meta = _meta(Path(result.out_dir))
    argv = ["--seed", "0", "--grid-maps", "2,4", "--paper-policies", "none", "--figures", "3"]
    assert meta["command"] == shlex.join(
        ["mapopt", "reproduce", *argv, "--out", str(tmp_path / "a")]
    )
    plain = study.run("reproduce", study.StudySettings(figures=("3",)), tmp_path / "b", **QUIET)
    command = _meta(Path(plain.out_dir))["command"]
    assert command == shlex.join(["mapopt", "reproduce", "--seed", "0", "--figures", "3",
                                  "--out", str(tmp_path / "b")])  # fmt: skip
    assert cli.main([*shlex.split(meta["command"])[1:-2], "--out", str(tmp_path / "c")]) == 0
    assert _meta(tmp_path / "c")["settings"] == meta["settings"]
    capsys.readouterr()


def test_settings_are_validated():
    with pytest.raises(ValueError, match="runs"):
        study.StudySettings(runs=0)
    with pytest.raises(ValueError, match="figures=.*the paper's figure numbers"):
        study.StudySettings(figures=("1",))  # the paper's Figs. 1-2 are diagrams
    with pytest.raises(ValueError, match="grid_speeds"):
        study.StudySettings(grid_speeds=(float("nan"),))
    assert study.StudySettings(figures="6,3").figures == ("3", "6")  # in the paper's order
    quick = study.study_settings("reproduce", quick=True)
    assert quick.figures == ("3", "4", "5", "6", "extra", "scale") and quick.quick
    assert (quick.runs, quick.steps) == (2, 60)
    assert study.study_settings("reproduce") == study.StudySettings()
    with pytest.raises(ValueError, match="grid_runs"):
        study.study_settings("reproduce", grid_runs=0)
    with pytest.raises(ValueError, match="study"):
        study.study_settings("bogus")
    assert study.STUDIES == ("reproduce", "robustness")


def test_sizes_capped_by_runs_and_steps_follow_them_unless_given():
    """figure 4's slots and the grid's runs and slots are at most --runs and --steps."""
    s = study.study_settings("reproduce", runs=3, steps=100)
    assert (s.grid_runs, s.fig4_steps, s.grid_steps) == (3, 100, 100)
    given = study.study_settings("reproduce", runs=3, steps=100, grid_runs=5, fig4_steps=200)
    assert (given.grid_runs, given.fig4_steps, given.grid_steps) == (5, 200, 100)
    big = study.study_settings("reproduce", runs=500, steps=5000)
    assert (big.grid_runs, big.fig4_steps, big.grid_steps) == (20, 300, 300)


def test_options_are_the_declared_settings_in_order():
    fields = set(study.StudySettings.__dataclass_fields__)
    rep = study.options("reproduce")
    assert set(rep) <= fields and list(rep)[:2] == ["runs", "steps"]
    assert {"figures", "da_policy", "paper_policies", "preset"} <= set(rep)
    assert all(isinstance(v, str) and v for v in rep.values())
    rob = study.options("robustness")
    # besides the settings, robustness's one switch of the runner: --doc (run(doc_dir=...))
    assert set(rob) - fields == {"doc"} and {"paper_dir", "retrained"} <= set(rob)
    assert "figures" not in rob and "preset" not in rob  # both presets, the extra part only
    with pytest.raises(ValueError, match="study"):
        study.options("bogus")


def test_learned_goals_read_each_target_from_the_runs():
    # DA-PPO from its own checkpoint: its other execution mode is that checkpoint sampled
    s = study.StudySettings(da_policy="da-ppo:checkpoint=runs/x.pt")
    greedy, sampled = s.da_policy, "da-ppo:checkpoint=runs/x.pt,greedy=false"
    central, rh = "centralized", s.rh_policy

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
    done = {"fig4-static": static, "moving-long": long, "grid-a": cell(1.05), "grid-b": cell(0.97)}
    rows = study.learned_goals(s, done)
    fields = ("goal", "sweep", "measured", "verdict")
    assert all(set(r) == set(fields) for r in rows)  # one dict per goal, these keys
    flat = [tuple(r[k] for k in fields) for r in rows]
    got = {(sweep_, goal): (measured, verdict) for goal, sweep_, measured, verdict in flat}
    assert len(got) == len(rows)
    name = {p: study.label(p) for p in (greedy, sampled, central, rh)}
    # static: greedy 99.8 / 100 with one deployment at 0.8; sampled 1.01 everywhere.
    # the greedy point estimate (0.998) is below 1, but the paired interval straddles 1: the
    # runs cannot tell, and the verdict says so instead of "does not hold"
    measured, verdict = got[("fig4-static", f"{name[greedy]} >= 1 x {name[central]}")]
    assert verdict == UNSEPARATED, measured
    low, high = (float(v) for v in measured.split("[")[1].rstrip("]").split(", "))
    assert low < 1.0 < high and measured.startswith("0.998 ")
    assert got[("fig4-static", f"{name[sampled]} >= 1 x {name[central]}")][1] == HOLDS
    lowest = got[("fig4-static", f"{name[greedy]}: no deployment below 0.9 x {name[central]}")]
    assert lowest == ("lowest 0.800; 1 of 10 below", FAILS)
    gap = got[("fig4-static", f"{name[greedy]} and {name[sampled]} within 1%")]
    assert gap == ("1.19% apart", FAILS)
    # moving: 102 / 104 = 0.981 of the receding horizon; 101 / 104 = 0.971; both >= 0.97
    measured, verdict = got[("moving-long", f"{name[greedy]} >= 0.97 x {name[rh]}")]
    assert measured.startswith("0.981 [0.981, 0.981]") and verdict == HOLDS
    assert got[("moving-long", f"{name[sampled]} >= 0.97 x {name[rh]}")][1] == HOLDS
    drift = [v for (w, k), v in got.items() if w == "moving-long" and "no drift" in k]
    assert [v[1] for v in drift] == [FAILS, HOLDS] and "(-2.0%)" in drift[0][0]
    grid = got[("grid-*", f"{name[greedy]} >= {name[central]} in every grid cell")]
    assert grid == ("lowest 0.970 (grid-b); 1 of 2 cells below", FAILS)
    assert sum(v == FAILS for _, v in got.values()) == 4
    assert sum(v == UNSEPARATED for _, v in got.values()) == 1
    assert study.learned_goals(s, {}) == []  # nothing finished: no rows


def test_refused_policies_fail_before_any_planner_or_file(monkeypatch, tmp_path):
    def refuse(self):
        raise AssertionError(f"built {self.text}")

    monkeypatch.setattr(PolicySpec, "make", refuse)
    bogus = TINY.replace(da_policy="da-ppo:bogus=1")  # a da-ppo string: settings accept it
    for call in (study.estimate, study.run):
        with pytest.raises(ValueError, match="bogus"):
            call("reproduce", bogus, tmp_path / "out")
    with pytest.raises(ValueError, match="--da-metrics"):
        study.run("reproduce", TINY.replace(da_metrics=str(tmp_path / "no.csv")), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_policy_aliases_are_resolved_once():
    assert study.label("centralized:tau_c=10") == study.label("centralized:tau=10")
    assert study.label("centralized:tau=10") != study.label("centralized")
    assert study.label("da-ppo:greedy=false") == "DA-PPO (sampled)"
    spellings = ("centralized:tau=10", "centralized:tau_c=10")
    cost = {p: COST_MODEL.run_cpu_s(p, 3, 25, 100) for p in spellings}
    assert len(set(cost.values())) == 1
    assert COST_MODEL.run_cpu_s("centralized", 3, 25, 100) != cost["centralized:tau=10"]


def test_cost_model_coefficients_act_on_their_planner_only():
    import dataclasses

    base = CostModel()
    slow = dataclasses.replace(base, rh_ms_per_slot_moving=2 * base.rh_ms_per_slot_moving)
    args = (3, 25, 100)
    assert slow.run_cpu_s("receding-horizon", *args) > base.run_cpu_s("receding-horizon", *args)
    for p in ("hover", "centralized", "da-ppo"):
        assert slow.run_cpu_s(p, *args) == base.run_cpu_s(p, *args), p
    static = base.run_cpu_s("receding-horizon", *args, static=True)
    assert static == slow.run_cpu_s("receding-horizon", *args, static=True)


def test_settings_take_numpy_numbers_and_lists():
    s = study.StudySettings(runs=np.int64(3), grid_maps=[2, 4], grid_speeds=np.array([0.8, 3.0]))
    assert s.runs == 3 and type(s.runs) is int
    assert s.grid_maps == (2, 4) and s.grid_speeds == (0.8, 3.0)
    with pytest.raises(ValueError, match="jobs=0"):
        study.StudySettings(jobs=0)
    with pytest.raises(ValueError, match="grid_ues"):
        study.StudySettings(grid_ues=())
    with pytest.raises(ValueError, match="rh_policy"):
        study.StudySettings(rh_policy="hover")
    with pytest.raises(ValueError, match="sa_policy"):
        study.StudySettings(sa_policy="da-ppo")


def test_cost_model_counts_the_receding_horizons_ue_groups_and_starts():
    model = COST_MODEL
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
    extra = study.StudySettings(figures=("extra",))
    with_paper = _sizes(study.estimate("reproduce", extra, tmp_path))["moving-long"][0]
    without = study.estimate("reproduce", extra.replace(paper_policies=()), tmp_path)
    assert _sizes(without)["moving-long"][0] == with_paper - len(extra.paper_policies) == 12
    assert study.StudySettings(da_policy="da-ppo-paper:greedy=false").da_policy.startswith("da-")
    with pytest.raises(ValueError, match="da_policy"):
        study.StudySettings(da_policy="sa-ppo")
    base = ["reproduce", "--quick", "--estimate", "--out", str(tmp_path / "r")]
    assert cli.main([*base, "--paper-policies", "none"]) == 0
    lines = capsys.readouterr().out.splitlines()
    quick = study.study_settings("reproduce", quick=True, paper_policies=())
    assert lines == study.estimate("reproduce", quick, tmp_path / "r")["text"]
    assert cli.main([*base, "--paper-policies", "da-ppo-paper:bogus=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'da-ppo-paper:bogus=1': unknown option" in err[0], err
    assert cli.main([*base, "--paper-policies", "da-ppo-paper:greedy"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mapopt: error: paper_policies: policy"), err


def test_the_estimate_counts_a_run_of_another_planner_identity_as_pending(tmp_path):
    s = TINY.replace(figures=("scale",), scale_ues=5, scale_runs=2, scale_steps=3)
    s = s.replace(scale_rh_policy="receding-horizon:horizon=1,max_ue_groups=4,n_random_starts=0")
    total = study.estimate("reproduce", s, tmp_path)["runs_total"]
    assert study.estimate("reproduce", s, tmp_path)["runs_pending"] == total == 8
    study.run("reproduce", s, tmp_path, **QUIET)
    assert study.estimate("reproduce", s, tmp_path)["runs_pending"] == 0
    js = run_paths(tmp_path / "sweeps" / "scale-M2-K5", "da-ppo", 1)[1]
    record = json.loads(js.read_text())
    record["planner_identity"]["tensors_sha256"] = "0" * 64  # played by other weights
    js.write_text(json.dumps(record))
    assert study.estimate("reproduce", s, tmp_path)["runs_pending"] == 1


def test_the_grid_bounds_a_stated_subsample():
    """The grid bounds 1 slot of the first 5 runs of each cell (a (6, 100) slot costs minutes),
    the other experiments --bound-slots slots of every run; --bound-slots 0 bounds nothing."""
    s = study.study_settings("reproduce")
    exps = study.plan(s)
    grid = [e for e in exps if e.name.startswith("grid-")]
    assert len(grid) == 18 and {(e.bound_slots, e.bound_runs) for e in grid} == {(1, 5)}
    rest = [e for e in exps if not e.name.startswith("grid-")]
    assert {(e.bound_slots, e.bound_runs) for e in rest} == {(s.bound_slots, None)}
    assert s.bound_slots == 4
    off = study.plan(s.replace(bound_slots=0))
    assert {e.bound_slots for e in off} == {0}


def test_the_rate_figures_draw_the_bound(done):
    """Figures 4 and 5 draw U(t) at the bounded slots (its mean across the runs), as the
    compare figure does, beside the demand bound."""
    _, r = done
    sm = r.summaries["moving-long"]
    assert sm.bound is not None and sm.bound.available and len(sm.bound.slots) > 0
    f = next(f for f in study.REP["figures"] if f["key"] == "5")
    pols = study._refs(f["policies"], TINY)
    panel = study._rate_panel(f, sm, pols, plots.policy_colours(list(pols)), "")
    bound = [i for i in panel.items if i.label == study.BOUND_LABEL]
    assert len(bound) == 1
    np.testing.assert_array_equal(bound[0].xs, sm.bound.slots)
    np.testing.assert_allclose(bound[0].mean, np.asarray(sm.bound.slot_bound_mbps) / 1e3)
