"""``mapopt compare`` and ``mapopt snapshot``: outputs, and bad input as one line with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation import cli
from evaluation.policies import DEFAULT_POLICIES, REGISTRY, LazyFactory
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--area-m", "100", "--ues", "10", "--steps", "4", "--runs", "2", "--no-progress"]


def _fails_cleanly(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert lines[0].startswith("mapopt: error: ")
    assert "Traceback" not in err + out
    return lines[0]


@pytest.fixture
def ue_csv(tmp_path):
    path = tmp_path / "ues.csv"
    path.write_text("x,y,demand_bps\n40,40,1e9\n45,50,1e9\n150,160,5e8\n160,150,1e9\n")
    return path


# -- help ----------------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [["--help"], ["compare", "--help"], ["snapshot", "--help"]])
def test_help(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "usage: mapopt" in out
    if argv[0] == "compare":
        assert "receding-horizon:horizon=5,replan_every=1" in out and "--backend" in out


# -- compare -------------------------------------------------------------------------------


@pytest.mark.slow
def test_compare_writes_outputs_and_prints_a_table(capsys, tmp_path):
    out_dir = tmp_path / "cmp"
    argv = ["compare", *SMALL, "--policies", "hover,random", "--out", str(out_dir)]
    rc = cli.main(argv + ["--no-plots"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "hover" in out and "random" in out and "R [Gbps]" in out
    data = json.loads((out_dir / "summary.json").read_text())
    assert list(data["policies"]) == ["hover", "random"]
    assert data["steps"] == 4 and data["runs"] == 2
    assert data["config"]["mobility"]["model"] == "group_random_waypoint"  # moving by default
    assert (out_dir / "per_slot.csv").is_file()
    # the same command again resumes (nothing to run) and gives the same numbers, as JSON
    assert cli.main(argv + ["--no-plots", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["policies"]["hover"]["sum_rate_mbps"] == data["policies"]["hover"]["sum_rate_mbps"]


@pytest.mark.slow
def test_compare_default_policies_are_the_available_ones(capsys, tmp_path, monkeypatch):
    argv = ["compare", *SMALL, "--steps", "2", "--runs", "1", "--no-plots", "--json"]
    rc = cli.main(argv + ["--out", str(tmp_path / "all")])
    out, err = capsys.readouterr()
    assert rc == 0, err
    # the test extra installs every planner: all defaults run, in the documented order
    assert list(json.loads(out)["policies"]) == list(DEFAULT_POLICIES)
    assert "skipping" not in err
    # an unavailable default is left out with one line on stderr
    import evaluation.policies

    def only_hover(policies):
        return {p: None if p == "hover" else "not installed" for p in policies}

    monkeypatch.setattr(evaluation.policies, "available", only_hover)
    rc = cli.main(argv + ["--out", str(tmp_path / "hover")])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert list(json.loads(out)["policies"]) == ["hover"]
    assert err.count("\n") == 1 and "skipping unavailable" in err


@pytest.mark.parametrize(
    "extra",
    [
        ["--policies", "greedy"],
        ["--policies", "hover,,random"],
        ["--policies", "centralized:tau"],
        ["--policies", "centralized:tau=0"],
        ["--policies", "hover:tau=3"],
        ["--policies", "hover,hover"],
        ["--runs", "-1"],
        ["--runs", "0"],
        ["--steps", "0"],
        ["--steps", "x"],
        ["--maps", "-2"],
        ["--ues", "-1"],
        ["--area-m", "-5"],
        ["--jobs", "0"],
        ["--scenario", "walking"],
        ["--backend", "dask"],
        ["--address", "auto"],
        ["--bogus"],
        ["--area-m", "10"],  # the clusters do not fit: the config's own check
    ],
)
def test_compare_bad_input(capsys, tmp_path, extra):
    _fails_cleanly(capsys, ["compare", *SMALL, "--out", str(tmp_path / "o"), *extra])


def test_compare_unavailable_policy(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(REGISTRY, "ghost", LazyFactory("no_such_module_xyz", "P"))
    line = _fails_cleanly(
        capsys, ["compare", *SMALL, "--policies", "hover,ghost", "--out", str(tmp_path)]
    )
    assert "not available" in line
    assert not (tmp_path / "summary.json").exists()


def test_compare_out_is_a_file(capsys, tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    _fails_cleanly(capsys, ["compare", *SMALL, "--policies", "hover", "--out", str(path)])


def test_compare_other_sweep_in_out_dir(capsys, tmp_path):
    argv = ["compare", *SMALL, "--policies", "hover", "--out", str(tmp_path), "--no-plots"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    assert "another config" in _fails_cleanly(capsys, [*argv, "--seed", "5"])


def test_console_script_bad_input_has_no_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "evaluation.cli", "compare", "--policies", "nope"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


# -- snapshot ------------------------------------------------------------------------------


def test_snapshot_csv_and_json(capsys, tmp_path, ue_csv):
    rc = cli.main(["snapshot", str(ue_csv), "--maps", "2", "--method", "kmeans", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    res = json.loads(out)
    assert len(res["map_positions_m"]) == 2 and all(len(p) == 3 for p in res["map_positions_m"])
    assert 0 < res["sum_rate_mbps"] <= res["total_demand_mbps"] + 1e-9
    assert res["total_demand_mbps"] == pytest.approx(3500.0)
    path = tmp_path / "ues.json"
    path.write_text(json.dumps([[40, 40], {"x": 45, "y": 50}, [150, 160], [160, 150]]))
    rc = cli.main(["snapshot", str(path), "--maps", "2", "--method", "kmeans"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "sum-rate" in out and "Gbps" in out and len(out.strip().splitlines()) == 5
    assert "Mbps" not in out  # the JSON keeps Mbps keys; the text shows one unit


def test_snapshot_bound_certifies_the_solution(capsys, ue_csv):
    argv = ["snapshot", str(ue_csv), "--maps", "2", "--method", "kmeans", "--bound"]
    assert cli.main([*argv, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    # the bound is above the solution printed, and the gap reported is the one between them
    assert res["sum_rate_mbps"] <= res["bound_best_mbps"] * (1 + 1e-9) <= res["bound_mbps"]
    assert res["solution_gap"] == pytest.approx(res["bound_mbps"] / res["sum_rate_mbps"] - 1)
    assert res["bound_gap"] <= res["solution_gap"] + 1e-12 and res["bound_s"] > 0
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "certified bound" in out and "proven gap" in out
    _fails_cleanly(capsys, [*argv, "--bound-time", "0"])
    assert cli.main([*argv, "--preset", "realistic", "--json"]) == 0  # TR 36.777: bounded
    realistic = json.loads(capsys.readouterr().out)
    assert realistic["sum_rate_mbps"] <= realistic["bound_mbps"]


def test_snapshot_map_aware_needs_a_city_and_reaches_the_solver(capsys, monkeypatch, ue_csv):
    import baselines.snapshot
    from mapopt import ScenarioConfig
    from mapopt.city import inside_buildings, scenario_city

    _fails_cleanly(capsys, ["snapshot", str(ue_csv), "--map-aware"])  # open ground: refused
    seen: dict = {}
    real = baselines.snapshot.solve_snapshot

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(baselines.snapshot, "solve_snapshot", spy)
    argv = ["snapshot", str(ue_csv), "--maps", "2", "--method", "kmeans", "--preset", "city"]
    assert cli.main([*argv, "--map-aware", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["map_aware"] is True and seen["map_aware"] is True
    city = scenario_city(ScenarioConfig.preset("city"))
    assert not inside_buildings(city, np.array(res["map_positions_m"])).any()
    assert cli.main(argv) == 0 and seen["map_aware"] is False
    assert "map-aware" not in capsys.readouterr().out


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("empty.csv", ""),
        ("header.csv", "a,b\n1,2\n"),
        ("noy.csv", "x,z\n1,2\n"),
        ("onlyheader.csv", "x,y\n"),
        ("text.csv", "x,y\n1,two\n"),
        ("fields.csv", "x,y\n1,2,3\n"),
        ("nan.csv", "x,y\n1,nan\n"),
        ("bad.json", "[[1, 2], "),
        ("shape.json", "[[1]]"),
        ("mixed.json", "[[1, 2], [1, 2, 1]]"),
        ("keys.json", '[{"x": 1, "q": 2}]'),
        ("obj.json", '{"a": 1}'),
        ("str.json", '[["a", "b"]]'),
        ("negdemand.csv", "x,y,demand_bps\n10,10,-5\n"),
        ("high.csv", "x,y,z\n10,10,500\n"),  # a UE above the MAPs' zone: the solver's check
    ],
)
def test_snapshot_malformed_input(capsys, tmp_path, name, content):
    path = tmp_path / name
    path.write_text(content)
    _fails_cleanly(capsys, ["snapshot", str(path), "--method", "kmeans"])


def test_snapshot_bad_arguments(capsys, tmp_path, ue_csv):
    _fails_cleanly(capsys, ["snapshot", str(tmp_path / "missing.csv")])
    _fails_cleanly(capsys, ["snapshot", str(tmp_path)])  # a directory
    binary = tmp_path / "blob.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    _fails_cleanly(capsys, ["snapshot", str(binary)])
    _fails_cleanly(capsys, ["snapshot", str(ue_csv), "--maps", "-1"])
    _fails_cleanly(capsys, ["snapshot", str(ue_csv), "--method", "simplex"])
    _fails_cleanly(capsys, ["snapshot"])
    _fails_cleanly(capsys, ["snapshot", str(ue_csv), "--maps", "3", "--method", "grid"])


# -- issue 10: first use, processes, input ---------------------------------------------------


def _run_cli(*argv, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "evaluation.cli", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        **kwargs,
    )


def test_bare_mapopt_lists_the_commands(capsys):
    assert cli.main([]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    for command in ("simulate", "compare", "snapshot", "train", "reproduce"):
        assert command in err
    assert "Traceback" not in err


def test_simulate_and_compare_default_to_the_same_scenario():
    parser = cli.build_parser()
    simulate = parser.parse_args(["simulate"])
    compare = parser.parse_args(["compare"])
    assert simulate.scenario == compare.scenario == "moving"
    one = {"episode_length_slots": 1}  # they differ in --steps only (300 and 200)
    assert (simulate.steps, compare.steps) == (300, 200)
    assert cli._config_from(simulate).replace(**one) == cli._config_from(compare).replace(**one)
    # the network options are the config's fields: type, check and default come from it
    args = parser.parse_args(["simulate", "--maps", "5", "--ue-speed-mps", "2", "--area-m", "300"])
    cfg = cli._config_from(args)
    assert (cfg.n_maps, cfg.mobility.ue_speed_mps, cfg.area_size_m) == (5, 2.0, 300.0)
    assert cfg.mobility.model == "group_random_waypoint" and cfg.episode_length_slots == 300


def test_default_compare_out_is_named_from_the_settings():
    from mapopt import ScenarioConfig

    cfg = ScenarioConfig()
    base = cli.default_compare_out(cfg, 0, 200, ["hover", "random"])
    assert base.startswith("results/compare-") and len(base) == len("results/compare-") + 8
    assert base == cli.default_compare_out(cfg, 0, 200, ["hover", "random"])  # resumes
    others = {
        cli.default_compare_out(cfg, 1, 200, ["hover", "random"]),
        cli.default_compare_out(cfg, 0, 100, ["hover", "random"]),
        cli.default_compare_out(cfg, 0, 200, ["hover"]),
        cli.default_compare_out(cfg.replace(n_ues=10), 0, 200, ["hover", "random"]),
    }
    assert base not in others and len(others) == 4


def test_two_different_compares_with_the_default_out_do_not_clash(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["compare", *SMALL, "--steps", "2", "--runs", "1", "--policies", "hover", "--no-plots"]
    assert cli.main(argv) == 0
    assert cli.main([*argv, "--seed", "5"]) == 0
    out, err = capsys.readouterr()
    assert len(list((tmp_path / "results").glob("compare-*"))) == 2, (out, err)


def test_compare_table_columns_are_explained_in_help_and_readme(capsys):
    with pytest.raises(SystemExit):
        cli.main(["compare", "--help"])
    help_text = capsys.readouterr().out
    readme = (ROOT / "README.md").read_text()
    for column in ("R [Gbps]", "±95%", "served", "load", "cover", "viol", "ms/slot", "p95 ms"):
        assert column in help_text, column
        assert f"`{column}`" in readme, column
    assert "fail " in help_text and "`fail`" in readme


def test_units_of_the_readme_are_those_of_the_cli():
    # the README's table of results is in the CLI table's unit (figures state theirs on axes)
    readme = (ROOT / "README.md").read_text()
    assert "R [Mbps]" not in readme and "| R [Gbps] |" in readme
    # its rows are those of the generated table docs/results.md shows (stored in Mbps), in Gbps
    import csv

    with (ROOT / "docs" / "figures" / "table_planners.csv").open(newline="") as fh:
        rows = {r["policy"]: r for r in csv.DictReader(fh)}
    shown = [line for line in readme.splitlines() if line.startswith("| ") and "| `" in line]
    assert len(shown) >= 4
    for line in shown:  # every planner row of the README's table
        policy = line.split("`")[1]
        assert readme_rate_cells(policy, rows[policy]) in line, line
        # and its share of the certified bound U(t), in percent (docs/optimality.md)
        assert f"| {100 * float(rows[policy]['bound_share']):.1f} |" in line, line


def readme_rate_cells(policy: str, row: dict[str, str]) -> str:
    """The README table's cells ``policy string | R [Gbps]`` of a table_planners.csv row (the
    README's table was written from the CSV with this)."""
    mean, ci = (float(row[k]) * BPS_PER_MBPS / BPS_PER_GBPS for k in ("sum_rate_mbps", "ci95_mbps"))
    return f"`{policy}` | {mean:.2f} +/- {ci:.2f} |"


def test_compare_prints_the_conditions_of_the_decision_times(capsys, tmp_path):
    argv = ["compare", *SMALL, "--steps", "2", "--runs", "1", "--policies", "hover"]
    assert cli.main([*argv, "--no-plots", "--jobs", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    footer = next(line for line in out.splitlines() if line.startswith("decision times:"))
    assert "1 thread per planner" in footer and "--jobs 1" in footer
    assert "local backend" in footer and "cores" in footer and "load average" in footer


def test_large_sweeps_print_their_estimate_first(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "LARGE_SWEEP_BYTES", 0)
    argv = ["compare", *SMALL, "--steps", "2", "--runs", "1", "--policies", "hover"]
    assert cli.main([*argv, "--no-plots", "--jobs", "1", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert err.startswith("mapopt: estimate: 1 runs: about ")
    assert "GiB of memory" in err and "available" in err


def test_a_sweep_that_does_not_fit_in_memory_is_refused_up_front(capsys, tmp_path, monkeypatch):
    from evaluation import harness

    monkeypatch.setattr(harness, "available_memory_bytes", lambda: 2**20)
    out_dir = tmp_path / "o"
    line = _fails_cleanly(capsys, ["compare", *SMALL, "--policies", "hover", "--out", str(out_dir)])
    assert "does not fit in memory" in line and "GiB" in line and "0.0 GiB available" in line
    assert not out_dir.exists()  # nothing started
    from mapopt import ScenarioConfig

    with pytest.raises(ValueError, match="does not fit in memory"):  # the API refuses too
        harness.run_sweep(ScenarioConfig(), ["hover"], 1, 2, 0, out_dir, progress=False)


def test_memory_estimate_grows_with_the_sizes():
    from evaluation import harness
    from evaluation.harness import estimate_sweep, run_bytes
    from mapopt import ScenarioConfig

    small, big = ScenarioConfig(), ScenarioConfig().replace(n_ues=100_000)
    assert run_bytes(big, 200) == 200 * (40 + 24) + 201 * (72 + 9 * 100_000)
    a = estimate_sweep(small, ["hover"], 4, 200, jobs=2)
    b = estimate_sweep(big, ["hover"], 4, 200, jobs=2)
    assert b.memory_bytes > a.memory_bytes + 4 * run_bytes(big, 200)
    assert b.cpu_s > a.cpu_s and b.parallel == a.parallel == 2
    # the receding horizon's NLP grows with K, M and the horizon (measured 3.4 MB per UE)
    rh = harness.planner_bytes("receding-horizon", small.replace(n_ues=100))
    assert rh == 230_000 * 100 * 3 * 5
    assert harness.planner_bytes("receding-horizon:horizon=10", small) == 2 * (
        harness.planner_bytes("receding-horizon", small)
    )
    assert harness.planner_bytes("hover", big) == 0


def test_the_quick_start_compare_prints_no_estimate_and_ues_1e5_is_refused(capsys):
    from evaluation import harness
    from mapopt import ScenarioConfig

    cfg = ScenarioConfig().replace(**{"mobility.model": "group_random_waypoint"})
    quick = harness.estimate_sweep(cfg, list(DEFAULT_POLICIES), 4, 200, jobs=-1)
    assert quick.wall_s < cli.LARGE_SWEEP_S and quick.memory_bytes < cli.LARGE_SWEEP_BYTES
    # the case: 10^5 UEs with every default planner (the receding horizon's NLP)
    line = _fails_cleanly(capsys, ["compare", "--ues", "100000", "--no-progress"])
    assert "does not fit in memory" in line and "GiB available" in line


def test_decisions_run_on_one_thread_and_the_limits_come_back(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    from threadpoolctl import threadpool_info

    from evaluation import harness
    from mapopt import ScenarioConfig

    seen = []

    class Counting:
        name = "counting"

        def reset(self, initial_state, rng):
            pass

        def act(self, state):
            pools = [p["num_threads"] for p in threadpool_info()]
            seen.append((torch.get_num_threads(), max(pools, default=1)))
            return np.full(state.map_positions_m.shape[0], 0, dtype=np.int64)

    monkeypatch.setitem(REGISTRY, "counting", Counting)
    torch.set_num_threads(2)
    try:
        harness.run_sweep(
            ScenarioConfig().replace(n_ues=5),
            ["counting"],
            1,
            3,
            0,
            tmp_path,
            progress=False,
            plots=False,
        )
        assert seen and all(s == (1, 1) for s in seen), seen
        assert torch.get_num_threads() == 2  # restored after the run
    finally:
        torch.set_num_threads(1)


def _children(pid):
    """Pids of the live processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry.name))
    return out


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_workers_exit_when_compare_is_killed(tmp_path):
    import os
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "evaluation.cli", "compare", "--policies", "hover,random"]
        + ["--ues", "10", "--steps", "5000", "--runs", "4", "--jobs", "2", "--no-progress"]
        + ["--no-plots", "--out", str(tmp_path / "o")],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 90
        workers = []
        while time.monotonic() < deadline and not (tmp_path / "o" / "sweep.json").exists():
            time.sleep(0.2)
        while time.monotonic() < deadline:
            workers = [
                p for p in _children(proc.pid) if b"loky" in Path(f"/proc/{p}/cmdline").read_bytes()
            ]
            if len(workers) >= 2:
                break
            time.sleep(0.2)
        assert len(workers) >= 2, "the sweep started no worker processes"
        time.sleep(1.0)  # let them start their runs
        descendants = _children(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in descendants):
        time.sleep(0.2)
    left = [p for p in descendants if _alive(p)]
    for pid in left:  # do not leave them behind for the rest of the suite
        os.kill(pid, signal.SIGKILL)
    assert not left, f"processes alive 10 s after their parent was killed: {left}"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_ctrl_c_of_a_parallel_compare_ends_cleanly(tmp_path):
    import os
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "evaluation.cli", "compare", "--policies", "hover,random"]
        + ["--ues", "10", "--steps", "3000", "--runs", "4", "--jobs", "2", "--no-progress"]
        + ["--no-plots", "--out", str(tmp_path / "o")],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        # a pytest started with SIGINT ignored (nohup, `&`) would pass the ignore on, and
        # Python then installs no KeyboardInterrupt: the child gets the default back
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and len(_children(proc.pid)) < 3:
        time.sleep(0.2)
    time.sleep(2.0)
    descendants = _children(proc.pid)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.decode().strip().splitlines() == [
        f"mapopt: interrupted; finished runs are kept in {tmp_path / 'o'}: "
        "run the same command again to resume"
    ]
    time.sleep(1.0)
    assert not [p for p in descendants if _alive(p)]


@pytest.mark.slow
def test_parallel_compare_prints_no_warning(tmp_path):
    proc = _run_cli(
        "compare",
        *SMALL,
        "--policies",
        "hover,random",
        "--jobs",
        "2",
        "--no-plots",
        "--out",
        str(tmp_path / "o"),
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "", proc.stderr
    assert "hover" in proc.stdout


@pytest.mark.parametrize(
    "argv",
    [
        ["snapshot", "examples/ues.csv", "--method", "kmeans"],
        ["compare", *SMALL, "--steps", "2", "--runs", "1", "--policies", "hover", "--jobs", "1"],
    ],
)
def test_a_closed_pipe_ends_quietly(tmp_path, argv):
    if argv[0] == "compare":
        argv = [*argv, "--no-plots", "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(
        [sys.executable, "-m", "evaluation.cli", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before the command prints (as with `| head -0`)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


def test_the_shipped_example_ue_file_works(capsys):
    readme = (ROOT / "README.md").read_text()
    assert "mapopt snapshot examples/ues.csv" in readme
    rc = cli.main(["snapshot", str(ROOT / "examples" / "ues.csv"), "--method", "kmeans", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    res = json.loads(out)
    assert res["n_ues"] >= 10 and 0 < res["served_fraction"] <= 1


@pytest.mark.parametrize("x", ["-50", "3000", "200.5"])
def test_snapshot_refuses_ues_outside_the_area(capsys, tmp_path, x):
    path = tmp_path / "out.csv"
    path.write_text(f"x,y\n10,10\n{x},20\n")
    line = _fails_cleanly(capsys, ["snapshot", str(path), "--method", "kmeans"])
    assert f"{path} line 3" in line and "outside the area [0, 200]" in line
    path = tmp_path / "out.json"
    path.write_text(f'[[10, 10], {{"x": 5, "y": {x}}}]')
    line = _fails_cleanly(capsys, ["snapshot", str(path), "--method", "kmeans"])
    assert f"{path} item 1" in line and "outside the area" in line


def test_snapshot_edge_of_the_area_is_inside(capsys, tmp_path):
    path = tmp_path / "edge.csv"
    path.write_text("x,y\n0,0\n200,200\n100,50\n")
    assert cli.main(["snapshot", str(path), "--method", "kmeans", "--maps", "2"]) == 0


def test_snapshot_negative_demand_names_file_and_line(capsys, tmp_path):
    path = tmp_path / "neg.csv"
    path.write_text("x,y,demand_bps\n10,10,1e9\n\n20,20,-3\n")
    line = _fails_cleanly(capsys, ["snapshot", str(path), "--method", "kmeans"])
    assert f"{path} line 4" in line and "demand_bps -3 is negative" in line


def test_json_outputs_of_simulate_and_snapshot_are_strict(capsys, ue_csv):
    from evaluation.store import loads_json

    assert cli.main(["simulate", "--steps", "2", "--json"]) == 0
    loads_json(capsys.readouterr().out)
    assert cli.main(["snapshot", str(ue_csv), "--maps", "2", "--method", "kmeans", "--json"]) == 0
    loads_json(capsys.readouterr().out)


def test_train_json_summary_writes_null_for_a_missing_metric(capsys, monkeypatch, tmp_path):
    import learned.train
    from learned.train import TrainResult

    def fake_train(cfg):
        fields = {f.name for f in __import__("dataclasses").fields(TrainResult)}
        paths = {k: tmp_path / k for k in ("run_dir", "metrics_path", "checkpoint_path")}
        values = {**paths, "policy_path": tmp_path / "p.pt", "updates_done": 0, "runs_done": 0}
        values |= {"agent_steps": 0, "wall_s": 0.5, "interrupted": False}
        values |= {"final_metrics": {"reward_mean": float("nan"), "sum_rate_mbps": 3.5}}
        return TrainResult(**{k: v for k, v in values.items() if k in fields})

    monkeypatch.setattr(learned.train, "train", fake_train)
    assert cli.main(["train", "--algo", "da-ppo", "--out", str(tmp_path), "--json"]) == 0
    from evaluation.store import loads_json

    out = loads_json(capsys.readouterr().out)  # strict JSON: no NaN
    assert out["reward_mean"] is None and out["coverage"] is None
    assert out["sum_rate_mbps"] == 3.5 and out["algo"] == "da-ppo" and out["runs"] == 0
