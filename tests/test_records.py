"""Every byte of a run record is covered by its checksum (issue 22).

An edited or deleted field of a stored record is caught on read (``record_sha256``),
named on stderr and the run recomputed to the numbers of an untouched sweep; another
policy's valid run copied in is recomputed too; a run of another sweep still stops it.
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from evaluation import harness, store
from evaluation.harness import run_sweep
from evaluation.store import load_record, run_paths
from mapopt import ScenarioConfig

CFG = ScenarioConfig(area_size_m=100.0, max_altitude_m=60.0, n_ues=12).replace(
    **{"mobility.model": "group_random_waypoint"}
)
POLICIES = ["hover", "random"]


def _sweep(out, seed=7):
    return run_sweep(
        CFG, POLICIES, runs=2, steps=4, seed=seed, out_dir=out, progress=False, plots=False
    )


def _scores(summary):
    return {
        p: {k: v for k, v in s.to_dict().items() if not k.startswith("decision_ms")}
        for p, s in summary.policies.items()
    }


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    out = tmp_path_factory.mktemp("pristine")
    return out, _scores(_sweep(out))


@pytest.fixture
def copy(pristine, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(pristine[0], out)
    return out


def _edit(js, key, value, delete=False):
    record = json.loads(js.read_text())
    if delete:
        record.pop(key)
    else:
        record[key] = value
    js.write_text(json.dumps(record, indent=2))


def _other(value):
    """A changed value of the same kind."""
    if isinstance(value, bool) or value is None:
        return 1
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5 + 1.0
    if isinstance(value, str):
        return value[:-1] + ("0" if value[-1:] != "0" else "1")
    return {"edited": True}


def _fields(pristine):
    return sorted(json.loads(run_paths(pristine[0], "random", 1)[1].read_text()))


FIELDS = sorted(
    {
        "schema",
        "schema_version",
        "policy",
        "run",
        "seed",
        "steps",
        "scenario_seed",
        "planner_seed",
        "fingerprint",
        "sum_rate_mbps",
        "served_fraction",
        "violations",
        "failures",
        "deadline_hits",
        "decision_ms_mean",
        "wall_s",
        "planner",
        "planner_identity",
        "n_maps",
        "k_max",
        "arrays_sha256",
        "record_sha256",
    }
)


def test_the_field_list_is_every_field_of_a_record(pristine):
    assert _fields(pristine) == FIELDS  # a new field must join the cases below


def _recomputed(out, pristine, capsys, js, reason):
    capsys.readouterr()
    again = _sweep(out)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"{js}: ") and err[0].endswith("; recomputing"), err
    assert re.search(reason, err[0]), err
    assert _scores(again) == pristine[1]
    capsys.readouterr()
    _sweep(out)
    assert capsys.readouterr().err == ""  # stored afresh, valid


EXPECTED = {  # the layout is checked before the checksum (older layouts have none)
    ("schema_version", False): r"schema 'mapopt.run' version 3",
    ("schema_version", True): r"no schema version \(written by an older mapopt\)",
    ("schema", False): r"schema 'mapopt.ru0' version 2",
    ("schema", True): r"schema None version 2",
    ("record_sha256", True): r"record_sha256=None is invalid: must be a sha256 hex digest",
}


@pytest.mark.parametrize("delete", [False, True], ids=["edited", "deleted"])
@pytest.mark.parametrize("key", FIELDS)
def test_an_edited_or_deleted_field_is_caught_and_recomputed(key, delete, copy, pristine, capsys):
    js = run_paths(copy, "random", 1)[1]
    value = json.loads(js.read_text())[key]
    _edit(js, key, _other(value), delete)
    reason = EXPECTED.get((key, delete), "record checksum mismatch")
    _recomputed(copy, pristine, capsys, js, reason)


def test_edited_failures_no_longer_change_the_summary(copy, pristine, capsys):
    js = run_paths(copy, "random", 0)[1]
    _edit(js, "failures", 40)
    with pytest.raises(store.StoredRunError, match="record checksum mismatch"):
        harness.summarise(copy, CFG, POLICIES, runs=2, steps=4, seed=7)
    _recomputed(copy, pristine, capsys, js, "record checksum mismatch")


def test_another_policys_run_copied_in_is_recomputed(copy, pristine, capsys):
    for src, dst in zip(run_paths(copy, "hover", 1), run_paths(copy, "random", 1), strict=True):
        shutil.copyfile(src, dst)
    js = run_paths(copy, "random", 1)[1]
    _recomputed(copy, pristine, capsys, js, r"a run of policy 'hover', not 'random'")


def test_another_runs_files_copied_in_are_recomputed(copy, pristine, capsys):
    for src, dst in zip(run_paths(copy, "random", 0), run_paths(copy, "random", 1), strict=True):
        shutil.copyfile(src, dst)
    js = run_paths(copy, "random", 1)[1]
    _recomputed(copy, pristine, capsys, js, r"run=0 is invalid: must be 1")


def _other_sweep(tmp_path):
    other = tmp_path / "other"
    _sweep(other, seed=8)
    return other


def test_a_run_of_another_sweep_still_stops_the_sweep(copy, tmp_path):
    other = _other_sweep(tmp_path)
    for src, dst in zip(run_paths(other, "hover", 0), run_paths(copy, "hover", 0), strict=True):
        shutil.copyfile(src, dst)
    js = run_paths(copy, "hover", 0)[1]
    with pytest.raises(ValueError, match=re.escape(f"{js} belongs to another sweep")) as err:
        _sweep(copy)
    assert not isinstance(err.value, store.StoredRunError)  # refused, not recomputed


def test_a_run_of_another_sweep_without_its_fingerprint_is_recomputed(
    copy, pristine, tmp_path, capsys
):
    other = _other_sweep(tmp_path)
    for src, dst in zip(run_paths(other, "hover", 0), run_paths(copy, "hover", 0), strict=True):
        shutil.copyfile(src, dst)
    js = run_paths(copy, "hover", 0)[1]
    _edit(js, "fingerprint", None, delete=True)
    _recomputed(copy, pristine, capsys, js, "record checksum mismatch")


def test_a_run_of_another_sweep_resigned_without_fingerprint_is_recomputed(
    copy, pristine, tmp_path, capsys
):
    """Even with a checksum made to match, a record must name its sweep."""
    other = _other_sweep(tmp_path)
    for src, dst in zip(run_paths(other, "hover", 0), run_paths(copy, "hover", 0), strict=True):
        shutil.copyfile(src, dst)
    js = run_paths(copy, "hover", 0)[1]
    record = json.loads(js.read_text())
    record.pop("fingerprint")
    record["record_sha256"] = store.record_digest(record)
    js.write_text(json.dumps(record))
    _recomputed(copy, pristine, capsys, js, r"fingerprint=None is invalid")


def test_a_record_of_the_previous_layout_is_named_and_recomputed(copy, pristine, capsys):
    js = run_paths(copy, "hover", 1)[1]
    record = json.loads(js.read_text())
    for key in ("record_sha256", "planner_identity"):
        record.pop(key)
    record["schema_version"] = 1
    js.write_text(json.dumps(record))
    reason = r"schema 'mapopt.run' version 1; this code reads 'mapopt.run' version 2"
    _recomputed(copy, pristine, capsys, js, reason)


def test_a_number_beyond_float_range_is_a_named_damage(copy, pristine, capsys):
    js = run_paths(copy, "hover", 1)[1]
    js.write_text(js.read_text().replace('"wall_s": ', '"wall_s": 1e400, "x": ', 1))
    _recomputed(copy, pristine, capsys, js, r"unreadable record|record checksum mismatch")


def test_the_record_checksum_covers_every_field(copy):
    js = run_paths(copy, "hover", 0)[1]
    record = load_record(copy, "hover", 0)
    assert record["record_sha256"] == store.record_digest(record)
    for key in record:
        if key != "record_sha256":
            changed = dict(record, **{key: _other(record[key])})
            assert store.record_digest(changed) != record["record_sha256"], key
    assert store.run_is_stored(copy, "hover", 0, None)
    _edit(js, "wall_s", 99.0)
    assert not store.run_is_stored(copy, "hover", 0, None)  # the cheap look checks it too


def test_valid_runs_keep_their_numbers(copy, pristine):
    """The checksum adds a field; the arrays and scores are those of the pristine sweep."""
    for p in POLICIES:
        for r in range(2):
            a = store.load_run(copy, p, r, config=CFG)
            b = store.load_run(pristine[0], p, r, config=CFG)
            for key in a:
                np.testing.assert_array_equal(a[key], b[key])
