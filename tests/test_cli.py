"""``mapopt compare`` and ``mapopt snapshot``: outputs, and bad input as one line with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation import cli
from evaluation.policies import DEFAULT_POLICIES, REGISTRY, LazyFactory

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
    assert "hover" in out and "random" in out and "R [Mbps]" in out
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
    assert "sum-rate" in out and "Mbps" in out and len(out.strip().splitlines()) == 5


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
