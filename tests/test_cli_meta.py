"""Issue 25: ``mapopt policies``, ``--version``, the glossary, "did you mean" in every one-line
error, and the package's metadata files (LICENSE, CHANGELOG, py.typed)."""

from __future__ import annotations

import json
import re
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

from evaluation.cli import main
from evaluation.policies import DESCRIPTIONS, REGISTRY

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mapopt", "baselines", "learned", "evaluation")
GLOSSARY = ("MAP", "MBS", "UE", "P1", "C1-C3", "C4", "C5", "tau_c", "L_i(t)", "Eq. (")


def _fails_cleanly(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mapopt: error: "), captured.err
    assert "Traceback" not in captured.err and not captured.out
    return lines[0]


# -- mapopt policies -------------------------------------------------------------------------


def test_policies_lists_every_planner_and_its_options(capsys):
    assert main(["policies"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for name in REGISTRY:
        assert any(line.startswith(f"{name}: {DESCRIPTIONS[name]}") for line in lines), name
    assert any(
        line.split()[:4] == ["tau_c", "(or", "tau)", "int,"] and "default 1" in line
        and "an integer in [1, inf]" in line and "re-clusterings" in line
        for line in lines
    ), out  # fmt: skip
    assert any(line.split()[:3] == ["horizon", "int,", "default"] for line in lines)
    assert any(line.split()[0] == "greedy" and "bool" in line for line in lines)


def test_policies_json_gives_types_defaults_and_help(capsys):
    assert main(["policies", "--json"]) == 0
    found = {entry["name"]: entry for entry in json.loads(capsys.readouterr().out)}
    assert list(found) == list(REGISTRY)
    assert found["hover"]["options"] == [] and found["hover"]["error"] is None
    tau = found["centralized"]["options"][0]
    assert tau == {
        "name": "tau_c",
        "aliases": ["tau"],
        "type": "int",
        "default": 1,
        "allowed": "an integer in [1, inf]",
        "help": "Slots between two re-clusterings (the paper's tau_c).",
    }
    horizon = next(o for o in found["receding-horizon"]["options"] if o["name"] == "horizon")
    assert horizon["default"] == 5 and horizon["help"]
    # every option of every built-in has a type, and one of its help (the field docstrings)
    assert all(o["type"] and o["help"] for e in found.values() for o in e["options"])


def test_policies_describes_only_the_names_given(capsys):
    assert main(["policies", "--json", "centralized:tau=10", "hover"]) == 0
    assert [e["name"] for e in json.loads(capsys.readouterr().out)] == ["centralized", "hover"]


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["policies", "hovr"], "unknown policy 'hovr'; did you mean 'hover'?"),
        (["policies", "--jsn"], "unrecognized arguments: --jsn; did you mean '--json'?"),
        (["policies", ""], "policy: an empty value"),
    ],
)
def test_policies_bad_input_is_one_line(capsys, argv, said):
    assert said in _fails_cleanly(capsys, argv)


# -- did you mean, everywhere ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["compar"], "invalid choice: 'compar' (choose from"),
        (["simulate", "--scenario", "movng"], "; did you mean 'moving'?"),
        (["compare", "--rnus", "3"], "unrecognized arguments: --rnus 3; did you mean '--runs'?"),
        (["simulate", "--set", "mbs.heigth_m=30"], "did you mean 'mbs.height_m'?"),
        (["compare", "--policies", "centralised"], "did you mean 'centralized'?"),
        (["compare", "--policies", "centralized:taux=3"], "unknown option 'taux'; did you mean"),
        (["compare", "--policies", "receding-horizon:horizn=3"], "did you mean 'horizon'?"),
    ],
)
def test_a_misspelling_gets_the_closest_name(capsys, tmp_path, monkeypatch, argv, said):
    monkeypatch.chdir(tmp_path)
    line = _fails_cleanly(capsys, argv)
    assert said in line
    assert "did you mean" in line


def test_a_misspelt_command_gets_the_closest_one(capsys):
    assert _fails_cleanly(capsys, ["compar"]).endswith("did you mean 'compare'?")


def test_no_suggestion_when_nothing_is_close(capsys):
    line = _fails_cleanly(capsys, ["compare", "--zzzzzz"])
    assert line == "mapopt: error: unrecognized arguments: --zzzzzz"


def test_a_far_set_field_keeps_the_configs_own_message(capsys):
    line = _fails_cleanly(capsys, ["simulate", "--set", "qqqqqq=1"])
    assert "unknown field(s) ['qqqqqq'] of ScenarioConfig" in line


# -- --version and the glossary ----------------------------------------------------------------


def test_version_prints_the_installed_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"mapopt {version('mapopt')}" == "mapopt 0.1.0"


def test_help_ends_with_the_glossary(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    glossary = out[out.index("glossary") :]
    for term in GLOSSARY:
        assert f"\n  {term}" in glossary or term in glossary, term
    assert "policies" in out[: out.index("glossary")]  # the new command is listed


def test_the_readme_has_the_same_glossary_and_the_test_time():
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Glossary") :]
    for term in GLOSSARY:
        assert term in section, term
    # the time is a measurement the README restates when the suite grows; what must hold is
    # that it is stated, and that its minutes are the measured seconds
    said = re.search(
        r"about (\d+(?:\.\d+)?) minutes on 2 idle cores \(a clean-clone `\.ci/run` measured "
        r"(\d+) s",
        " ".join(readme.split()),
    )
    assert said, "README: the suite's measured time"
    assert abs(float(said[1]) - int(said[2]) / 60) <= 0.5, said.group(0)
    assert 'python3 -m pytest -m "not slow"' in readme
    assert "## Your own planner" in readme and "mapopt policies" in readme


# -- LICENSE, CHANGELOG, py.typed ----------------------------------------------------------


def test_license_is_the_mit_license_of_the_project():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "the mapopt authors" in text
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == {"text": "MIT"}


def test_changelog_has_an_unreleased_section():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert "keepachangelog.com" in text and "\n## [Unreleased]\n" in text


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_ships_py_typed(package):
    assert (ROOT / package / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "py.typed" in data["package-data"][package]
