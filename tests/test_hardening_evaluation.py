"""Issue 22, wave 2: the evaluation layer's entry points refuse hostile values by name.

Each case was a crash (numpy's, pathlib's or a bare TypeError), a silent NaN/inf or a
message naming something else before; now it is a ValueError/TypeError naming the
argument (or a finite, correct result). The numbers of valid inputs are unchanged: the
statistics are checked against their direct formulas.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import stats

from evaluation import harness, plots, store, study
from evaluation import stats as ev_stats
from mapopt import ScenarioConfig
from mapopt.storage import as_path

CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    harness.run_sweep(CFG, ["hover"], runs=2, steps=2, seed=3, out_dir=out, progress=False)
    return out


def _named(err: pytest.ExceptionInfo, name: str) -> None:
    """The message names ``name`` as the thing at fault (``name=``, ``name[i]``, ``name must``)."""
    pattern = rf"(?<![\w.]){re.escape(name)}(?:[=\[]|\s+(?:is|must|contains)\b)"
    assert re.search(pattern, str(err.value)), str(err.value)


# -- CostModel and format_duration ---------------------------------------------------------


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -1.0, 1e300, "1", None])
@pytest.mark.parametrize("field", ["env_ms_per_slot", "rh_maps_exponent", "sweep_s"])
def test_cost_model_refuses_a_bad_coefficient(field, value):
    with pytest.raises((ValueError, TypeError)) as err:
        harness.CostModel(**{field: value})
    _named(err, field)


@pytest.mark.parametrize("field", ["rh_reference_maps", "centralized_far_tau_c"])
def test_cost_model_refuses_a_bad_size(field):
    for value in (0, 2.5, 10**30, True):
        with pytest.raises(ValueError) as err:
            harness.CostModel(**{field: value})
        _named(err, field)


def test_cost_model_defaults_are_unchanged():
    model = harness.CostModel()
    assert model == harness.COST_MODEL and model.env_ms_per_slot == 0.5
    assert model.run_cpu_s("hover", 3, 25, 100) == pytest.approx(0.05 + 100 * 1.025 / 1000)


@pytest.mark.parametrize("value", [None, "abc", 1 + 1j, float("nan"), -1.0])
def test_format_duration_refuses_what_is_not_a_duration(value):
    with pytest.raises(ValueError) as err:
        harness.format_duration(value)
    _named(err, "seconds")


# -- seeds, paths and digests --------------------------------------------------------------


@pytest.mark.parametrize("func", [harness.scenario_seed, harness.planner_seed])
@pytest.mark.parametrize("arg", ["seed", "run"])
@pytest.mark.parametrize("value", [None, "abc", -1, float("nan"), float("inf"), 2.5])
def test_seeds_refuse_what_is_not_a_count(func, arg, value):
    kwargs = {"seed": 0, "run": 0, arg: value}
    with pytest.raises(ValueError) as err:
        func(**kwargs)
    _named(err, arg)


def test_seeds_are_unchanged_for_numpy_integers():
    assert harness.scenario_seed(np.int64(5), np.int32(2)) == harness.scenario_seed(5, 2)
    ss = np.random.SeedSequence(5, spawn_key=(2, 1))
    assert harness.planner_seed(5, 2) == int(ss.generate_state(1, np.uint64)[0])


@pytest.mark.parametrize("arg", ["scenario_seed", "planner_seed"])
def test_run_episode_refuses_a_bad_seed(arg):
    from evaluation.policies import parse_policy

    kwargs = {"scenario_seed": 0, "planner_seed": 1, arg: float("nan")}
    with pytest.raises(ValueError) as err:
        harness.run_episode(parse_policy("hover").make(), CFG, steps=2, **kwargs)
    _named(err, arg)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"out_dir": None}, "out_dir"),
        ({"out_dir": 1.5}, "out_dir"),
        ({"out_dir": ""}, "out_dir"),
        ({"policy": None}, "policy"),
        ({"policy": 1.5}, "policy"),
        ({"run": -1}, "run"),
        ({"run": 2.5}, "run"),
        ({"run": "0"}, "run"),
    ],
)
def test_run_paths_refuses_bad_arguments(kwargs, name):
    args = {"out_dir": "out", "policy": "hover", "run": 0, **kwargs}
    with pytest.raises((ValueError, TypeError)) as err:
        store.run_paths(**args)
    _named(err, name)


def test_as_path_refuses_empty_and_bytes():
    with pytest.raises(ValueError, match="out_dir='' is invalid"):
        as_path("out_dir", "")
    with pytest.raises(TypeError, match="out_dir=b'x' is invalid"):
        as_path("out_dir", b"x")


@pytest.mark.parametrize(
    "func, arg",
    [
        (store.config_to_json, "config"),
        (harness.energy_model_to_json, "energy"),
        (store.arrays_digest, "arrays"),
        (store.record_digest, "record"),
    ],
)
@pytest.mark.parametrize("value", [None, "abc", object()])
def test_serialisers_refuse_the_wrong_object(func, arg, value):
    with pytest.raises((ValueError, TypeError)) as err:
        func(value)
    _named(err, arg)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"config": "abc"}, "config"),
        ({"seed": -1}, "seed"),
        ({"seed": float("nan")}, "seed"),
        ({"steps": 0}, "steps"),
        ({"steps": "2"}, "steps"),
    ],
)
def test_sweep_fingerprint_refuses_bad_arguments(kwargs, name):
    args = {"config": CFG, "seed": 0, "steps": 2, **kwargs}
    with pytest.raises(ValueError) as err:
        store.sweep_fingerprint(**args)
    _named(err, name)


def test_sweep_fingerprint_is_unchanged_for_numpy_integers():
    assert store.sweep_fingerprint(CFG, np.int64(3), np.int64(2)) == store.sweep_fingerprint(
        CFG, 3, 2
    )


# -- the readers of stored runs ------------------------------------------------------------


@pytest.mark.parametrize("reader", [store.load_run, store.load_record])
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"out_dir": None}, "out_dir"),
        ({"out_dir": ""}, "out_dir"),
        ({"out_dir": "no-such-dir"}, "out_dir"),
        ({"policy": "no-such-policy"}, "policy"),
        ({"policy": 1.5}, "policy"),
        ({"run": 7}, "run"),
        ({"run": -1}, "run"),
        ({"run": float("inf")}, "run"),
    ],
)
def test_readers_name_what_is_not_stored(reader, kwargs, name, sweep):
    args = {"out_dir": sweep, "policy": "hover", "run": 0, **kwargs}
    with pytest.raises((ValueError, TypeError)) as err:
        reader(**args)
    assert re.search(rf"(?<![\w.]){name}\b", str(err.value)), str(err.value)


def test_load_run_refuses_a_config_that_is_not_one(sweep):
    with pytest.raises(ValueError) as err:
        store.load_run(sweep, "hover", 0, config="abc")
    _named(err, "config")


@pytest.mark.parametrize("kwargs", [{"out_dir": 1.5}, {"policy": None}, {"run": "x"}])
def test_run_is_stored_refuses_bad_arguments(kwargs, sweep):
    args = {"out_dir": sweep, "policy": "hover", "run": 0, "identity": None, **kwargs}
    with pytest.raises((ValueError, TypeError)) as err:
        store.run_is_stored(**args)
    _named(err, next(iter(kwargs)))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"arrays": None}, "arrays"),
        ({"arrays": {}}, "arrays"),
        ({"config": "abc"}, "config"),
        ({"energy": "abc"}, "energy"),
    ],
)
def test_run_energy_j_refuses_bad_arguments(kwargs, name, sweep):
    args = {"arrays": store.load_run(sweep, "hover", 0), "config": CFG, **kwargs}
    with pytest.raises((ValueError, TypeError)) as err:
        harness.run_energy_j(**args)
    _named(err, name)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"out_dir": None}, "out_dir"),
        ({"out_dir": "no-such-dir"}, "out_dir"),
        ({"config": None}, "config"),
        ({"policies": "hover"}, "policies"),
        ({"policies": [1.5]}, "policies"),
        ({"runs": 0}, "runs"),
        ({"runs": 3}, "runs"),  # only 2 stored
        ({"runs": 10**12}, "runs"),
        ({"steps": 3}, "steps"),  # another sweep's slot count
        ({"steps": 10**30}, "steps"),
        ({"seed": 4}, "seed"),
        ({"seed": True}, "seed"),
        ({"energy_model": "abc"}, "energy_model"),
        ({"config": CFG.replace(cluster_radius_m=1e-300)}, "cluster_radius_m"),
    ],
)
def test_summarise_names_the_bad_argument(kwargs, name, sweep):
    args = {"out_dir": sweep, "config": CFG, "policies": ["hover"], "runs": 2, "steps": 2}
    args = {**args, "seed": 3, **kwargs}
    with pytest.raises((ValueError, TypeError)) as err:
        harness.summarise(**args)
    assert re.search(rf"(?<![\w.]){name}[=\[]", str(err.value)), str(err.value)


def test_summarise_of_valid_arguments_is_unchanged(sweep):
    summary = harness.summarise(sweep, CFG, ["hover"], 2, 2, 3)
    per_run = np.array(summary.policies["hover"].per_run_sum_rate_mbps)
    t = stats.t.ppf(0.975, 1) * per_run.std(ddof=1) / math.sqrt(2)
    assert summary.policies["hover"].ci95_mbps == t


@pytest.mark.parametrize("value", [None, "abc", object()])
def test_write_outputs_refuses_what_is_not_a_summary(value):
    with pytest.raises(ValueError) as err:
        harness.write_outputs(value)
    _named(err, "summary")


# -- statistics ----------------------------------------------------------------------------


def test_ci95_halfwidth_is_the_t_interval():
    x = np.array([1.0, 2.0, 4.0])
    assert ev_stats.ci95_halfwidth(x) == stats.t.ppf(0.975, 2) * x.std(ddof=1) / math.sqrt(3)
    assert math.isnan(ev_stats.ci95_halfwidth([5.0]))  # fewer than 2: no interval (by design)


@pytest.mark.parametrize(
    "samples",
    [
        None,
        "abc",
        [],
        [1.0, float("nan")],
        [1.0, float("inf")],
        [1 + 1j, 2.0],
        [[1, 2], [3]],
        np.ones((1, 1, 3)),
    ],
)
def test_ci95_halfwidth_refuses_what_is_not_samples(samples):
    with pytest.raises((ValueError, TypeError)) as err:
        ev_stats.ci95_halfwidth(samples)
    _named(err, "samples")


@pytest.mark.parametrize("axis", [None, 1.5, float("nan"), True, 1, -2, 10**30, "0"])
def test_ci95_halfwidth_refuses_a_bad_axis(axis):
    with pytest.raises(ValueError) as err:
        ev_stats.ci95_halfwidth([1.0, 2.0, 4.0], axis=axis)
    _named(err, "axis")


def test_ci95_halfwidth_of_huge_samples_is_finite_and_scaled():
    x = np.array([1.0, 2.0, 1e300])
    half = ev_stats.ci95_halfwidth(x)
    direct = stats.t.ppf(0.975, 2) * (x / 1e300).std(ddof=1) * 1e300 / math.sqrt(3)
    assert math.isfinite(half) and half == pytest.approx(direct, rel=1e-12)


def test_interval_of_huge_samples_is_finite():
    iv = ev_stats.interval([1e308, 1e308, 1e308])
    assert iv.mean == 1e308 and iv.ci95 == 0.0


@pytest.mark.parametrize("x", [None, "abc", [], [float("nan")], np.ones((2, 2)), [[1], [2, 3]]])
def test_interval_refuses_what_is_not_runs(x):
    with pytest.raises((ValueError, TypeError)) as err:
        ev_stats.interval(x)
    _named(err, "x")


@pytest.mark.parametrize("arg", ["a", "b"])
@pytest.mark.parametrize(
    "value", [None, "abc", [], [1.0, float("nan"), 3.0], [1.0, 2.0], np.ones((1, 1, 3))]
)
def test_paired_refuses_what_is_not_paired_runs(arg, value):
    args = {"a": [1.0, 2.0, 3.0], "b": [1.5, 2.5, 2.0], arg: value}
    with pytest.raises((ValueError, TypeError)) as err:
        ev_stats.paired(**args)
    _named(err, arg)


def test_paired_refuses_differences_beyond_the_float_range():
    with pytest.raises(ValueError) as err:
        ev_stats.paired([1e308, 1.0], [-1e308, 0.0])
    _named(err, "a")


def test_paired_is_the_interval_of_the_differences():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([1.5, 2.5, 2.0])
    assert ev_stats.paired(a, b) == ev_stats.interval(a - b)


# -- figures and notebooks -----------------------------------------------------------------


@pytest.mark.parametrize("arg", ["width_in", "height_in"])
@pytest.mark.parametrize("value", [None, "4", 1 + 1j, float("nan"), float("inf"), 0.0, -1.0, 1e6])
def test_new_figure_refuses_a_bad_size(arg, value):
    args = {"width_in": 4.0, "height_in": 3.0, arg: value}
    with pytest.raises(ValueError) as err:
        plots.new_figure(**args)
    _named(err, arg)


@pytest.mark.parametrize("value", [None, "hover", object(), [1.5]])
def test_policy_colours_refuses_what_is_not_a_policy_list(value):
    with pytest.raises((ValueError, TypeError)) as err:
        plots.policy_colours(value)
    _named(err, "policies")


@pytest.mark.parametrize("value", ["model_tour", object(), [1]])
def test_notebook_paths_refuses_what_is_not_a_name_list(value):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "studies" / "notebooks.py"  # a script
    spec = importlib.util.spec_from_file_location("studies_notebooks", path)
    notebooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(notebooks)
    with pytest.raises((ValueError, TypeError)) as err:
        notebooks.notebook_paths(value)
    _named(err, "names")


# -- reproduce and robustness --------------------------------------------------------------


@pytest.mark.parametrize("func", ["estimate", "run"])
@pytest.mark.parametrize("name", ["reproduce", "robustness"])
@pytest.mark.parametrize("value", [None, "abc", object()])
def test_settings_readers_refuse_what_is_not_settings(func, name, value, tmp_path):
    with pytest.raises(ValueError) as err:
        getattr(study, func)(name, value, tmp_path / "out")
    _named(err, "s")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", [None, 1.5, object(), "7", ["3", "3"]])
def test_figure_selections_are_refused_by_name(value):
    with pytest.raises((ValueError, TypeError)) as err:
        study.StudySettings(figures=value)
    _named(err, "figures")
    with pytest.raises((ValueError, TypeError)) as err:
        study.study_settings("reproduce", quick=True, figures=value)
    _named(err, "figures")


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"steps": 0}, "steps"),
        ({"steps": 10**30}, "steps"),
        ({"steps": 2.5}, "steps"),
        ({"speed_mps": float("nan")}, "speed_mps"),
        ({"speed_mps": 1e308}, "speed_mps"),
        ({"speed_mps": -1.0}, "speed_mps"),
        ({"speed_mps": None}, "speed_mps"),
        ({"scenario": "flying"}, "scenario"),
    ],
)
def test_scenario_config_names_the_bad_argument(kwargs, name):
    args = {"scenario": "moving", "steps": 10, **kwargs}
    with pytest.raises(ValueError) as err:
        study.scenario_config(**args)
    _named(err, name)


def test_scenario_config_of_valid_arguments_is_unchanged():
    cfg = study.scenario_config("moving", 10, 3, 25, np.float64(0.8))
    assert cfg.mobility.ue_speed_mps == 0.8 and cfg.episode_length_slots == 10


@pytest.mark.parametrize("name", ["reproduce", "robustness"])
@pytest.mark.parametrize(
    "kwargs, bad",
    [
        ({"study": None}, "study"),
        ({"study": "bogus"}, "study"),
        ({"s": None}, "s"),
        ({"s": "abc"}, "s"),
        ({"out_dir": None}, "out_dir"),
        ({"out_dir": 1.5}, "out_dir"),
    ],
)
def test_estimate_names_the_bad_argument(name, kwargs, bad, tmp_path):
    s = study.study_settings(name, quick=True)
    args = {"study": name, "s": s, "out_dir": tmp_path}
    with pytest.raises((ValueError, TypeError)) as err:
        study.estimate(**{**args, **kwargs})
    _named(err, bad)


@pytest.mark.parametrize("kwargs, name", [({"jobs": float("nan")}, "jobs"), ({"jobs": 0}, "jobs")])
def test_study_settings_name_the_bad_argument(kwargs, name):
    for which in study.STUDIES:
        with pytest.raises((ValueError, TypeError)) as err:
            study.study_settings(which, **kwargs)
        _named(err, name)


@pytest.mark.parametrize("value", [object(), "holds", ["holds", "maybe"], None])
def test_combine_refuses_what_is_not_a_verdict_list(value):
    with pytest.raises(ValueError) as err:
        study.combine(value)
    _named(err, "verdicts")


def test_combine_of_verdicts_is_unchanged():
    from evaluation.stats import FAILS, HOLDS, UNSEPARATED

    assert study.combine([]) == study.NOT_APPLICABLE
    assert study.combine([HOLDS, FAILS]) == FAILS
    assert study.combine((HOLDS, HOLDS)) == HOLDS
    assert study.combine([HOLDS, UNSEPARATED]) == UNSEPARATED
