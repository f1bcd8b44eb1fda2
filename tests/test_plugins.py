"""Issue 25: planners from outside the package, by reference (``FILE.py:FACTORY``,
``MODULE:FACTORY``) and by entry point (group ``mapopt.planners``), in compare's workers and in
the resume identity; the example planner alone and in ``mapopt compare``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation import policies as pol
from evaluation.cli import main
from evaluation.policies import (
    REGISTRY,
    PolicyError,
    PolicyUnavailable,
    describe_policies,
    entry_point_problems,
    parse_policies,
    parse_policy,
)
from mapopt import ScenarioConfig
from mapopt.planning import rollout

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_planner.py"
SMALL = ["--maps", "2", "--ues", "6", "--runs", "1", "--steps", "3", "--no-progress", "--no-plots"]

PLANNER = '''
import numpy as np


class Still:
    """Every MAP hovers (displacements of zero)."""

    def __init__(self, speed_mps, label):
        self.speed_mps, self.name = speed_mps, label

    def reset(self, initial_state, rng):
        self.m = initial_state.map_positions_m.shape[0]

    def act(self, state):
        return np.zeros((self.m, 3))


def make(speed_mps: float = 1.0, label: str = "still", loud: bool = False):
    """A planner that hovers.

    speed_mps: how fast it would fly, were it to
    loud (bool): say more
    """
    return Still(speed_mps, label)


def make_nothing():
    return 42
'''


@pytest.fixture
def plugin_file(tmp_path, monkeypatch):
    """``still.py`` in a fresh current directory."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "still.py").write_text(PLANNER)
    return tmp_path / "still.py"


# -- the reference form of a policy string ---------------------------------------------------


@pytest.mark.parametrize(
    ("text", "name", "options"),
    [
        ("still.py:make", "still.py:make", {}),
        ("./still.py:make:speed_mps=2.5", "./still.py:make", {"speed_mps": 2.5}),
        (
            "dir/sub/still.py:make:speed_mps=2,label=x",
            "dir/sub/still.py:make",
            {"speed_mps": 2, "label": "x"},
        ),  # fmt: skip
        ("my_pkg.planners:make:loud=true", "my_pkg.planners:make", {"loud": True}),
        ("myplanners:make", "myplanners:make", {}),
    ],
)
def test_a_reference_parses_with_its_options(text, name, options):
    spec = parse_policy(text)
    assert (spec.name, spec.options) == (name, options)
    assert parse_policy(spec.canonical).options == options


def test_a_reference_keeps_its_options_in_a_policy_list():
    specs = parse_policies("hover,still.py:make:speed_mps=2,label=x,random")
    assert [s.name for s in specs] == ["hover", "still.py:make", "random"]
    assert specs[1].options == {"speed_mps": 2, "label": "x"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("still.py", "a plug-in is MODULE:FACTORY or FILE.py:FACTORY"),
        ("pkg.mod", "a plug-in is MODULE:FACTORY or FILE.py:FACTORY"),
        ("still.py:make,speed_mps=2", r"options follow a second ':' \(still.py:make:speed_mps=2\)"),
        ("still.py:speed_mps=2", r"options follow a second ':' \(still.py:FACTORY:speed_mps=2\)"),
        ("still.py:1make", "a plug-in is MODULE:FACTORY"),
    ],
)
def test_a_malformed_reference_is_refused_in_one_line(text, message):
    with pytest.raises(PolicyError, match=message):
        parse_policy(text)


def test_a_built_in_name_is_never_taken_for_a_module():
    with pytest.raises(PolicyError, match="option 'make' is not key=value"):
        parse_policy("hover:make")


# -- building a file plug-in ------------------------------------------------------------------


def test_a_file_plugin_plays_an_episode_with_its_identity(plugin_file):
    planner = parse_policy("still.py:make:speed_mps=2").make()
    assert planner.name == "still" and planner.planner.speed_mps == 2
    run = rollout(planner, ScenarioConfig(n_maps=2, n_ues=5), seed=0, steps=3)
    assert int(np.sum(run.violations)) == 0
    ident = planner.identity
    assert ident["plugin"] == "still.py:make" and ident["options"] == {"speed_mps": 2}
    assert len(ident["source_sha256"]) == 64


def test_a_class_is_a_factory_too(plugin_file):
    planner = parse_policy("still.py:Still:speed_mps=3,label=x").make()
    assert (planner.name, planner.planner.speed_mps) == ("x", 3)
    with pytest.raises(PolicyError, match=r"unknown option 'sped_mps'; did you mean 'speed_mps'"):
        parse_policy("still.py:Still:sped_mps=3").make()


def test_editing_the_file_changes_the_identity(plugin_file):
    before = parse_policy("still.py:make").make().identity
    plugin_file.write_text(PLANNER + "\n# edited\n")
    after = parse_policy("still.py:make").make().identity
    assert before["source_sha256"] != after["source_sha256"]
    assert {k: v for k, v in before.items() if k != "source_sha256"} == {
        k: v for k, v in after.items() if k != "source_sha256"
    }


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "still.py:make:speed=2",
            r"unknown option 'speed'; did you mean 'speed_mps'\? "
            r"\(options of still.py:make: speed_mps, label, loud\)",
        ),  # fmt: skip
        ("still.py:make:speed_mps=fast", r"speed_mps=fast is invalid: must be a finite number"),
        ("still.py:make:loud=3", r"loud=3 is invalid: must be True or False"),
        ("still.py:make_nothing", r"returned int 42, not a planner: an object with methods"),
    ],
)
def test_a_plugins_options_and_result_are_checked(plugin_file, text, message):
    with pytest.raises(PolicyError, match=message) as err:
        parse_policy(text).make()
    assert f"policy {text!r}" in str(err.value)


@pytest.mark.parametrize(
    ("source", "text", "message"),
    [
        (None, "missing.py:make", "no file missing.py"),
        (PLANNER, "still.py:mkae", r"still.py has no 'mkae'; did you mean 'make'\?"),
        ("def make(:\n", "still.py:make", "cannot be loaded: SyntaxError"),
        ("raise RuntimeError('boom')\n", "still.py:make", "RuntimeError: boom"),
        (None, "hovr:make", r"no module named 'hovr'.*or did you mean the policy 'hover'\?"),
    ],
)
def test_a_plugin_that_cannot_load_is_unavailable(tmp_path, monkeypatch, source, text, message):
    monkeypatch.chdir(tmp_path)
    if source is not None:
        (tmp_path / "still.py").write_text(source)
    with pytest.raises(PolicyUnavailable, match=message):
        parse_policy(text).make()


def test_describe_policies_reads_a_plugins_signature_and_docstring(plugin_file):
    (entry,) = describe_policies(["still.py:make:speed_mps=3"])
    assert entry["description"] == "A planner that hovers." and entry["source"] == "plug-in"
    options = {o["name"]: o for o in entry["options"]}
    assert list(options) == ["speed_mps", "label", "loud"]
    assert options["speed_mps"]["type"] == "float" and options["speed_mps"]["default"] == 1.0
    assert options["speed_mps"]["help"] == "how fast it would fly, were it to"
    assert options["loud"]["help"] == "say more" and options["label"]["help"] == ""


def test_a_module_of_the_current_directory_is_found_without_it_on_sys_path(tmp_path):
    """What the console script does: no cwd on sys.path; the module is still found."""
    (tmp_path / "still_mod.py").write_text(PLANNER)
    code = (
        "import sys; sys.path[:] = [p for p in sys.path if p not in ('', '.')]\n"
        "from evaluation.cli import main; sys.exit(main())"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", code, "policies", "--json", "still_mod:make"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    (entry,) = json.loads(proc.stdout)
    assert entry["name"] == "still_mod:make" and entry["error"] is None


# -- entry points -----------------------------------------------------------------------------


@pytest.fixture
def entry_points(tmp_path, monkeypatch):
    """A distribution on sys.path declaring entry points of group mapopt.planners."""

    def install(lines: str) -> None:
        (tmp_path / "ep_planners.py").write_text(PLANNER)
        info = tmp_path / "ep_planners-1.0.dist-info"
        info.mkdir()
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-planners\nVersion: 1.0\n")
        (info / "entry_points.txt").write_text(f"[mapopt.planners]\n{lines}\n")
        monkeypatch.syspath_prepend(str(tmp_path))
        REGISTRY.refresh()

    yield install
    monkeypatch.undo()
    REGISTRY.refresh()


def test_an_entry_point_is_a_policy_name(entry_points):
    entry_points("still = ep_planners:make")
    assert "still" in REGISTRY and list(REGISTRY)[-1] == "still"
    planner = parse_policy("still:speed_mps=4").make()
    assert planner.planner.speed_mps == 4
    assert planner.identity["plugin"] == "entry point still = 'ep_planners:make' (ep-planners)"
    assert planner.identity["source_sha256"] is not None
    (entry,) = describe_policies(["still"])
    assert entry["source"].startswith("entry point still") and entry["options"]
    assert entry_point_problems() == ()


def test_an_entry_point_that_clashes_with_a_built_in_is_refused(entry_points):
    entry_points("hover = ep_planners:make\nBad_Name = ep_planners:make")
    problems = entry_point_problems()
    assert len(problems) == 2
    assert any("entry point hover = 'ep_planners:make'" in p and "built-in" in p for p in problems)
    assert any("Bad_Name" in p and "lower-case" in p for p in problems)
    assert REGISTRY["hover"] is pol._BUILT_IN["hover"]


def test_a_broken_entry_point_is_unavailable_for_its_name_only(entry_points):
    entry_points("ghost = no_such_module_xyz:make\nstill = ep_planners:make")
    with pytest.raises(PolicyUnavailable, match="policy 'ghost' is not available: entry point"):
        parse_policy("ghost").make()
    assert parse_policy("still").make().name == "still"
    assert parse_policy("hover").make() is not None
    ghost = next(d for d in describe_policies() if d["name"] == "ghost")
    assert "ModuleNotFoundError" in ghost["error"]


def test_compare_warns_of_a_refused_entry_point_and_runs(entry_points, tmp_path, capsys):
    entry_points("hover = ep_planners:make")
    out = tmp_path / "o"
    assert main(["compare", *SMALL, "--jobs", "1", "--policies", "hover", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "mapopt: warning: entry point hover = 'ep_planners:make'" in err


# -- compare: the example, the workers and the resume identity --------------------------------


def test_the_example_runs_as_a_script():
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--steps", "5"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "nearest-centroid, 5 slots, seed 0: mean sum-rate" in proc.stdout
    assert "violations 0" in proc.stdout


def test_the_example_runs_in_compare(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)  # the README's command, from the repository root
    out = tmp_path / "o"
    policies = "hover,examples/my_planner.py:make_planner"
    rc = main(["compare", *SMALL, "--jobs", "1", "--policies", policies, "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["policies"]) == {"hover", "examples/my_planner.py:make_planner"}
    assert "examples/my_planner.py:make_planner" in capsys.readouterr().out


def _record(out: Path, policy: str) -> dict:
    (path,) = (out / "runs").glob(f"*{policy.split(':')[0].replace('.', '')[:4]}*/run_00000.json")
    return json.loads(path.read_text())


@pytest.mark.slow
def test_a_plugin_runs_in_loky_workers_and_an_edit_recomputes(plugin_file, capsys):
    """Workers import the module from the driver's directory; its identity is stored, and an
    edited file plays its stored runs again."""
    out, args = plugin_file.parent / "o", [*SMALL, "--runs", "2", "--jobs", "2"]
    policies = ["--policies", "still.py:make:speed_mps=2,still_mod:make", "--out", "o"]
    (plugin_file.parent / "still_mod.py").write_text(PLANNER)
    assert main(["compare", *args, *policies]) == 0
    record = json.loads(next((out / "runs").glob("still.py*/run_00001.json")).read_text())
    assert record["planner_identity"]["options"] == {"speed_mps": 2}
    capsys.readouterr()
    assert main(["compare", *args, *policies]) == 0
    assert "recomputing" not in capsys.readouterr().err
    plugin_file.write_text(PLANNER + "\n# edited\n")
    assert main(["compare", *args, *policies]) == 0
    err = capsys.readouterr().err
    assert err.count("played by another 'still.py:make:speed_mps=2' (source_sha256:") == 2
    assert "still_mod:make' (" not in err  # the module's own file did not change
