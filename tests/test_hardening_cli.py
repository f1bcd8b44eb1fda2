"""Issue 22, the command line and the policy-string parser: every number read as plain
decimal, every policy option by its declared type, a checkpoint only under its own
algorithm, and bad input as exit status 2 with one line on stderr."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from evaluation import cli
from evaluation.policies import (
    REGISTRY,
    LazyFactory,
    PolicyError,
    _keywords,
    _option_constraints,
    parse_policy,
    parse_value,
)

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINTS = ROOT / "learned" / "checkpoints"
TINY = ["--runs", "1", "--steps", "2", "--no-progress", "--no-plots", "--jobs", "1"]
# sizes that keep a command cheap should a refusal below ever regress into a run
TRAIN = ["train", "--algo", "da-ppo", "--runs", "1", "--num-envs", "1", "--episode-slots", "2"]
COMPARE = ["compare", "--policies", "hover", "--steps", "2", "--no-progress", "--no-plots"]


def _fails_cleanly(capsys, argv: list[str]) -> str:
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert lines[0].startswith("mapopt: error: ")
    assert "Traceback" not in err + out
    return lines[0]


# -- 1. no demand: no served fraction, in simulate as in compare ------------------------------


def test_simulate_without_demand_gives_a_null_served_fraction(capsys, tmp_path):
    assert cli.main(["simulate", "--ues", "0", "--steps", "2", "--json"]) == 0
    simulated = json.loads(capsys.readouterr().out)
    assert simulated["served_fraction"] is None and simulated["total_demand_mbps"] == 0.0
    argv = ["compare", "--ues", "0", "--policies", "hover", *TINY, "--json"]
    assert cli.main([*argv, "--out", str(tmp_path / "o")]) == 0
    compared = json.loads(capsys.readouterr().out)
    assert compared["policies"]["hover"]["served_fraction"] is None


def test_simulate_without_demand_prints_n_a(capsys):
    assert cli.main(["simulate", "--ues", "0", "--steps", "2"]) == 0
    assert "served fraction n/a" in capsys.readouterr().out


def test_simulate_served_fraction_with_demand_is_unchanged():
    from baselines.simple import HoverPlanner
    from mapopt import ScenarioConfig
    from mapopt.planning import rollout

    cfg = ScenarioConfig().replace(episode_length_slots=3)
    run = rollout(HoverPlanner(), cfg, 4, 3)
    before = float(np.sum(run.sum_rate_bps) / max(np.sum(run.total_demand_bps), 1e-300))
    assert cli.simulate(cfg, 3, 4)["served_fraction"] == before  # bit for bit


def test_simulate_refuses_a_run_that_does_not_fit_in_memory(capsys, monkeypatch):
    from evaluation import harness

    monkeypatch.setattr(harness, "available_memory_bytes", lambda: 2**20)
    line = _fails_cleanly(capsys, ["simulate", "--steps", "2"])
    assert "does not fit in memory" in line and "GiB" in line


# -- 2. numbers in files and flags: plain decimal only ----------------------------------------


@pytest.mark.parametrize(
    "field",
    [
        "1_000",
        "٤0",
        "0x10",
        "4 0",
        "40\u00a0",
        "1e999",
        "nan",
        "inf",
        "1e",
        ".",
        "",
        "--1",
        "1e3.5",
    ],
)
def test_csv_field_that_is_not_plain_decimal_names_file_line_and_column(capsys, tmp_path, field):
    path = tmp_path / "ues.csv"
    path.write_text(f"x,y\n40,40\n{field},40\n", encoding="utf-8")
    line = _fails_cleanly(capsys, ["snapshot", str(path), "--method", "kmeans"])
    assert f"{path} line 3, column x:" in line and repr(field.strip(" ")) in line


@pytest.mark.parametrize(
    ("field", "value"),
    [("+40", 40.0), (".5e1", 5.0), ("4e1", 40.0), ("40.", 40.0), (" 40 ", 40.0), ("\t4.5", 4.5)],
)
def test_csv_plain_decimal_fields_read_as_float_does(tmp_path, field, value):
    path = tmp_path / "ues.csv"
    path.write_text(f"x,y\n{field},40\n", encoding="utf-8")
    positions, demand = cli.read_ue_file(str(path))
    assert positions.tolist() == [[value, 40.0]] and demand is None


@pytest.mark.parametrize(
    ("content", "shown"),
    [
        ('[["40", 40]]', "'40' is a string, not a JSON number"),
        ('[{"x": 40, "y": 40, "demand_bps": "1_0"}]', "'1_0' is a string, not a JSON number"),
        ("[[true, 40]]", "True is not a JSON number"),
        ("[[null, 40]]", "None is not a JSON number"),
        pytest.param("[[" + "1" * 400 + ", 40]]", "is not a finite number", id="400-digits"),
        ("[[1e999, 40]]", "inf is not a finite number"),
        ("[[NaN, 40]]", "nan is not a finite number"),
    ],
)
def test_json_values_must_be_finite_json_numbers(capsys, tmp_path, content, shown):
    path = tmp_path / "ues.json"
    path.write_text(content)
    line = _fails_cleanly(capsys, ["snapshot", str(path), "--method", "kmeans"])
    assert f"{path} item 0: " in line and shown in line


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--steps", "2", "--maps", "1_0"],
        ["simulate", "--steps", "2", "--maps", " 3"],
        ["simulate", "--steps", "2", "--maps", "3 "],
        ["simulate", "--steps", "2", "--maps", "٣"],
        ["simulate", "--steps", "2", "--maps", "0x3"],
        ["simulate", "--steps", "2", "--ues", "2_5"],
        ["simulate", "--steps", "1e1"],
        ["simulate", "--steps", "2", "--seed", "1_0"],
        ["simulate", "--steps", "2", "--area-m", "1_000"],
        ["simulate", "--steps", "2", "--area-m", "0x10"],
        ["simulate", "--steps", "2", "--area-m", "١٠٠"],
        ["simulate", "--steps", "2", "--ue-speed-mps", " 0.5"],
        ["simulate", "--steps", "2", "--ue-speed-mps", "1e999"],
        [*COMPARE, "--runs", "1_0"],
        [*COMPARE, "--runs", "1", "--jobs", "1_0"],
        [*TRAIN, "--no-progress", "--lr", "1_0e-4"],
        [*TRAIN, "--no-progress", "--team-reward", " 0.5"],
        [*TRAIN, "--no-progress", "--num-envs", "1_6"],
        ["reproduce", "--estimate", "--quick", "--runs", "٢"],
        ["reproduce", "--estimate", "--quick", "--grid-maps", "1_0"],
        ["reproduce", "--estimate", "--quick", "--grid-ues", "١٠"],
        ["reproduce", "--estimate", "--quick", "--grid-speeds", "1_0"],
        ["robustness", "--estimate", "--quick", "--grid-ues", "1_0"],
    ],
)
def test_flag_numbers_must_be_plain_decimal(capsys, tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    line = _fails_cleanly(capsys, argv)
    assert f"argument {argv[-2]}: " in line and repr(argv[-1]) in line


def test_flag_numbers_in_plain_decimal_read_as_before():
    from mapopt.validation import Integer, Real, Vector

    positive_int, real = cli._reader(1, Integer(1), "n"), cli._reader(1.0, Real(0), "x")
    assert [positive_int(t) for t in ("3", "+3", "007")] == [3, 3, 7]
    assert [real(t) for t in ("0.5", ".5", "5.", "1e2", "+2E-1")] == [0.5, 0.5, 5.0, 100.0, 0.2]
    assert type(real("3")) is float  # a float field given "3" stores 3.0, as before
    int_list = cli._reader((2,), Vector(None, Integer(1)), "grid_maps")
    float_list = cli._reader((0.8,), Vector(None, Real(0)), "grid_speeds")
    assert int_list("2, 4,6") == (2, 4, 6) and float_list("0.8, 3") == (0.8, 3.0)
    assert int_list("none") == () and cli._reader(("a",), None, "p")("a:k=1,k2=2,b") == (
        "a:k=1,k2=2",
        "b",
    )
    for bad in ("0", "1.5", "x"):  # the field's own check, in the message argparse prints
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad) + "|n=0 is invalid"):
            positive_int(bad)


def test_a_huge_integer_flag_is_refused_by_the_config_not_as_a_parse_error(capsys):
    line = _fails_cleanly(capsys, ["simulate", "--maps", "1" + "0" * 30, "--steps", "2"])
    assert "n_maps=1000000000000000000000000000000 is invalid" in line


def test_an_integer_beyond_the_digit_limit_is_refused(capsys):
    line = _fails_cleanly(capsys, ["simulate", "--seed", "9" * 5000])
    assert "argument --seed: " in line and "too many digits" in line


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("5", 5),
        ("-2", -2),
        ("0.5", 0.5),
        ("1e3", 1000.0),
        ("1_000", "1_000"),
        ("٣", "٣"),
        ("0x10", "0x10"),
        ("1e999", "1e999"),
        ("1e-999", "1e-999"),
        ("0e-999", 0.0),
        pytest.param("9" * 5000, "9" * 5000, id="5000-digits"),
    ],
)
def test_parse_value_reads_plain_decimal_numbers_only(text, value):
    got = parse_value(text)
    assert got == value and type(got) is type(value)


# -- 3. every policy option by its declared type ---------------------------------------------


def test_every_option_of_every_policy_declares_its_type():
    for name, factory in REGISTRY.items():
        keywords = set(_keywords(factory) or ())
        declared = set(_option_constraints(factory))
        # receding-horizon's `settings` is a whole RecedingHorizonSettings, checked by it
        assert keywords - {"settings"} <= declared, (name, keywords - declared)


@pytest.mark.parametrize(
    ("policy", "shown", "allowed"),
    [
        ("centralized:tau=abc", "tau_c=abc", "an integer in [1, inf]"),
        ("centralized:tau=1_0", "tau_c=1_0", "an integer in [1, inf]"),
        ("centralized:tau=1e999", "tau_c=1e999", "an integer in [1, inf]"),
        ("centralized:tau=inf", "tau_c=inf", "an integer in [1, inf]"),
        ("centralized:tau=nan", "tau_c=nan", "an integer in [1, inf]"),
        ("centralized:tau=٣", "tau_c=٣", "an integer in [1, inf]"),
        ("centralized:tau=0x10", "tau_c=0x10", "an integer in [1, inf]"),
        ("centralized:tau=1.5", "tau_c=1.5", "an integer in [1, inf]"),
        ("centralized:tau=true", "tau_c=true", "an integer in [1, inf]"),
        ("centralized:tau_c=x", "tau_c=x", "an integer in [1, inf]"),
        ("centralized:n_init=x", "n_init=x", "an integer"),
        ("centralized:kmeans_backend=5", "kmeans_backend=5", "one of sklearn, batched"),
        ("centralized:search=bfs", "search=bfs", "one of dijkstra, astar"),
        ("receding-horizon:horizon=abc", "horizon=abc", "an integer"),
        ("receding-horizon:replan_every=x", "replan_every=x", "an integer in [1, inf]"),
        ("receding-horizon:max_ue_groups=x", "max_ue_groups=x", "None or an integer"),
        ("receding-horizon:n_random_starts=x", "n_random_starts=x", "an integer"),
        ("receding-horizon:tol=1e-999", "tol=1e-999", "a finite number in (0, inf)"),
        ("receding-horizon:max_cpu_time_s=1e999", "max_cpu_time_s=1e999", "a finite number"),
        ("receding-horizon:fading_aware=maybe", "fading_aware=maybe", "True or False"),
        ("receding-horizon:hessian=bogus", "hessian=bogus", "one of auto"),
        ("da-ppo:greedy=maybe", "greedy=maybe", "True or False"),
        ("da-ppo:greedy=1", "greedy=1", "True or False"),
        ("da-ppo:separate_stacked=2", "separate_stacked=2", "True or False"),
        ("da-ppo:neighbour_ues=abc", "neighbour_ues=abc", "None or an integer in [1, inf]"),
        ("da-ppo:neighbour_ues=1e30", "neighbour_ues=1e30", "None or an integer in [1, inf]"),
        ("da-ppo:checkpoint=5", "checkpoint=5", "None or a checkpoint path"),
        ("da-ppo:checkpoint=true", "checkpoint=true", "None or a checkpoint path"),
        ("sa-ppo:neighbour_ues=0", "neighbour_ues=0", "None or an integer in [1, inf]"),
        ("da-ppo-paper:greedy=maybe", "greedy=maybe", "True or False"),
        ("sa-ppo-paper:separate_stacked=yes", "separate_stacked=yes", "True or False"),
        ("da-ppo-realistic:neighbour_ues=-1", "neighbour_ues=-1", "None or an integer"),
    ],
)
def test_a_bad_option_value_is_refused_by_its_declared_type(
    capsys, tmp_path, policy, shown, allowed
):
    out = tmp_path / "o"
    line = _fails_cleanly(capsys, ["compare", "--policies", policy, *TINY, "--out", str(out)])
    assert f"policy {policy!r}: {shown} is invalid: must be {allowed}" in line
    assert not out.exists()  # refused before anything ran or was written


@pytest.mark.parametrize(
    ("policy", "options", "canonical"),
    [
        ("centralized:tau=200", {"tau_c": 200}, "centralized:tau_c=200"),
        ("receding-horizon:separation_m=10", {"separation_m": 10}, None),
        (
            "receding-horizon:tol=1e-06,max_ue_groups=none",
            {"tol": 1e-06, "max_ue_groups": None},
            None,
        ),
        (
            "da-ppo:greedy=false,checkpoint=runs/x.pt",
            {"greedy": False, "checkpoint": "runs/x.pt"},
            None,
        ),
    ],
)
def test_valid_policy_strings_parse_and_render_as_before(policy, options, canonical):
    spec = parse_policy(policy)
    spec.check_options()
    assert spec.options == options
    assert [type(v) for v in spec.options.values()] == [type(v) for v in options.values()]
    assert spec.canonical == (canonical or policy)


def test_a_spec_built_by_hand_is_checked_too():
    from evaluation.policies import PolicySpec

    with pytest.raises(PolicyError, match=r"tau_c='x' is invalid: must be an integer"):
        PolicySpec(text="mine", name="centralized", options={"tau_c": "x"}).check_options()


@pytest.mark.parametrize(
    ("flag", "policy", "shown"),
    [
        ("--rh-policy", "receding-horizon:horizon=abc", "horizon=abc"),
        ("--extra-policies", "centralized:tau=1e999", "tau_c=1e999"),
    ],
)
def test_reproduce_refuses_a_bad_option_value_before_its_estimate(capsys, flag, policy, shown):
    line = _fails_cleanly(capsys, ["reproduce", "--estimate", "--quick", flag, policy])
    assert f"{shown} is invalid: must be " in line


def test_robustness_refuses_a_bad_option_of_the_retrained_policy(capsys):
    argv = ["robustness", "--estimate", "--quick", "--retrained", "da-ppo:greedy=maybe"]
    assert "greedy=maybe is invalid: must be True or False" in _fails_cleanly(capsys, argv)


# -- 4. a checkpoint plays only under its own algorithm ---------------------------------------


@pytest.mark.parametrize(
    ("policy", "file", "actual", "wanted"),
    [
        ("da-ppo", "sa-ppo.pt", "an sa-ppo", "a da-ppo"),
        ("sa-ppo", "da-ppo.pt", "a da-ppo", "an sa-ppo"),
    ],
)
def test_a_checkpoint_of_another_algorithm_is_refused(
    capsys, tmp_path, policy, file, actual, wanted
):
    path = CHECKPOINTS / file
    argv = ["compare", "--policies", f"{policy}:checkpoint={path}", *TINY]
    line = _fails_cleanly(capsys, [*argv, "--out", str(tmp_path / "o")])
    assert f"{path} is {actual} checkpoint; policy {policy!r} needs {wanted} checkpoint" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("name", "algo"),
    [
        ("da-ppo", "da-ppo"),
        ("sa-ppo", "sa-ppo"),
        ("da-ppo-paper", "da-ppo"),
        ("sa-ppo-paper", "sa-ppo"),
        ("da-ppo-realistic", "da-ppo"),
    ],
)
def test_learned_factories_name_the_algorithm_they_play(monkeypatch, name, algo):
    import learned.policy

    seen = {}

    def fake_load(name_or_path, **kwargs):
        seen.update(kwargs, name=name_or_path)
        raise ValueError("stop here")

    monkeypatch.setattr(learned.policy, "load_policy", fake_load)
    with pytest.raises(PolicyError, match="stop here"):
        parse_policy(name).make()
    assert seen["algo"] == algo and seen["name"] == name


# -- 5. paths and sizes ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "--policies", "hover", *TINY, "--out", ""],
        ["reproduce", "--estimate", "--quick", "--out", ""],
        ["reproduce", "--estimate", "--quick", "--da-metrics", ""],
        ["robustness", "--estimate", "--quick", "--out", ""],
        ["robustness", "--estimate", "--quick", "--paper-dir", ""],
        [*TRAIN, "--no-progress", "--out", ""],
        ["train", "--resume", ""],
        [*TRAIN, "--no-progress", "--init-from", ""],
        ["snapshot", ""],
    ],
)
def test_an_empty_path_is_refused_and_nothing_is_written(capsys, tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)  # an empty --out used to write into the current directory
    line = _fails_cleanly(capsys, argv)
    assert "an empty path names no file or directory" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--steps", "10000000000000"],
        ["simulate", "--maps", "100000", "--steps", "2"],
        ["simulate", "--ues", "1000000000", "--steps", "2"],
        [*COMPARE, "--runs", "10000000000000"],
        ["compare", *TINY, "--policies", "hover,hover"],
        ["compare", *TINY, "--policies", "hover:"],
        ["compare", *TINY, "--policies", "receding-horizon:horizon=1000000000"],
        ["compare", *TINY, "--policies", "centralized:n_init=100000000000"],
        [*COMPARE, "--jobs", "-2"],
        ["snapshot", "missing.csv"],
        [*TRAIN, "--episode-slots", "10000000000000"],
        [*TRAIN, "--runs", "1" + "0" * 26],
        [*TRAIN, "--lr", "nan"],
        ["reproduce", "--estimate", "--quick", "--figures", "7"],
        ["reproduce", "--estimate", "--quick", "--grid-speeds", "nan"],
        ["robustness", "--estimate", "--quick", "--paper-dir", "missing"],
    ],
)
def test_hostile_values_end_in_one_line(capsys, tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    _fails_cleanly(capsys, argv)


def test_lazy_factories_name_a_settings_class_that_exists():
    for name, factory in REGISTRY.items():
        if isinstance(factory, LazyFactory) and factory.settings is not None:
            assert factory.option_constraints(), name


# -- the public functions of the two modules: a ValueError/TypeError naming the argument ----


def test_read_ue_file_raises_a_value_error_naming_the_path(tmp_path):
    path = tmp_path / "ues.csv"
    path.write_text("x,y\n1_000,40\n")
    with pytest.raises(ValueError, match=r"^path='.*ues\.csv' is invalid: .* line 2, column x"):
        cli.read_ue_file(str(path))
    with pytest.raises(TypeError, match=r"^path=None is invalid"):
        cli.read_ue_file(None)


def test_available_refuses_a_string_rather_than_reading_its_letters():
    from evaluation.policies import available

    with pytest.raises(TypeError, match=r"^policies='hover' is invalid"):
        available("hover")


def test_parse_policies_names_the_argument_at_fault():
    from evaluation.policies import parse_policies

    with pytest.raises(PolicyError, match=r"^policies: unknown policy 'greedy'"):
        parse_policies(["hover", "greedy"])
    with pytest.raises(PolicyError, match=r"^policies: policy 'hover' given twice"):
        parse_policies("hover,hover")


# -- --set: any ScenarioConfig field, checked by the config's own constraints ------------------


def _simulated(capsys, *extra: str) -> dict:
    assert cli.main(["simulate", "--steps", "3", "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_set_changes_the_field_it_names(capsys):
    paper = _simulated(capsys)
    assert _simulated(capsys, "--set", "map_radio.carrier_hz=28e9") == paper  # its default
    weaker = _simulated(capsys, "--set", "map_radio.tx_power_dbm=10")
    assert weaker["sum_rate_mbps"] < paper["sum_rate_mbps"]
    # a comma makes a tuple (vector fields); --set comes after the named options
    moved = _simulated(capsys, "--set", "mbs.position_xy_m=10,10")
    assert moved["sum_rate_mbps"] != paper["sum_rate_mbps"]
    assert _simulated(capsys, "--maps", "2", "--set", "n_maps=3") == paper


@pytest.mark.parametrize(
    ("setting", "named"),
    [
        ("map_radio.carrier_hz=1e-150", "map_radio.carrier_hz=1e-150 is invalid"),
        ("map_radio.carrier_hz=abc", "map_radio.carrier_hz='abc' is invalid"),
        ("map_radio.carrier_hz=1_000", "map_radio.carrier_hz='1_000' is invalid"),
        ("mbs.position_xy_m=10", "mbs.position_xy_m=10 is invalid"),
        ("nope=1", "unknown field(s) ['nope']"),
        ("map_radio.nope=1", "unknown field(s) ['nope'] in section 'map_radio'"),
        ("n_maps", "'n_maps' is not KEY=VALUE"),
        ("=3", "'=3' is not KEY=VALUE"),
    ],
)
def test_set_refuses_a_bad_field_or_value_in_one_line(capsys, setting, named):
    line = _fails_cleanly(capsys, ["simulate", "--steps", "3", "--set", setting])
    assert named in line, line
