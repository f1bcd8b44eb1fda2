"""One display unit per quantity (issue 25): network sum-rates and demands in Gbps wherever a
person reads them (compare's table and figures, the CLI's lines, the study pages), stored
values in the unit their names end in (``*_mbps`` holds Mbps)."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from evaluation import cli, harness, plots
from mapopt import ScenarioConfig
from mapopt.units import BPS_PER_GBPS, BPS_PER_MBPS

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "evaluation" / "studies"
GBPS_PER_MBPS = BPS_PER_MBPS / BPS_PER_GBPS
SMALL = ["--area-m", "100", "--ues", "10", "--steps", "3"]


def _strings(node, where=""):
    """Every string value of a parsed TOML document, with its dotted place (comments are not
    values: they may describe stored fields in Mbps)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _strings(v, f"{where}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _strings(v, f"{where}[{i}]")
    elif isinstance(node, str):
        yield where, node


@pytest.mark.parametrize("name", sorted(p.name for p in STUDIES.glob("*.toml")))
def test_no_template_shows_a_rate_in_mbps(name):
    # what the commands print and the pages show; CSV column names (sum_rate_mbps) are stored
    # data and lower case, so "Mbps" as a word is a display unit
    doc = tomllib.loads((STUDIES / name).read_text())
    shown = [(w, s) for w, s in _strings(doc) if re.search(r"\bMbps\b", s)]
    assert not shown, shown


@pytest.mark.parametrize("name", sorted(p.name for p in STUDIES.glob("*.md")))
def test_no_page_template_shows_a_rate_in_mbps(name):
    assert not re.search(r"\bMbps\b", (STUDIES / name).read_text())


def test_the_table_columns_convert_from_the_unit_their_field_is_stored_in():
    table = tomllib.loads((STUDIES / "scores.toml").read_text())["table"]
    units = {c["header"]: c.get("unit") for c in table["column"]}
    for c in table["column"]:
        if "[Gbps]" in c["header"] or c.get("ranking"):  # R and its intervals
            assert c.get("unit") == "Gbps", c["header"]
        if "unit" in c:
            stored, per = harness.TABLE_UNITS[c["unit"]]
            field = c.get("score", "difference_mbps")  # Summary.ranking's are all *_mbps
            assert field.endswith(stored), (c["header"], field)
            assert per > 1  # a stored unit smaller than the shown one
    assert units["Mbit/J"] == "Mbit/J" and "R [Gbps]" in units


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("units")
    cfg = ScenarioConfig(area_size_m=100.0, n_ues=10, episode_length_slots=3)
    summary = harness.run_sweep(cfg, ["hover", "random"], runs=2, steps=3, seed=0,
                                out_dir=out, jobs=1, progress=False, plots=False)  # fmt: skip
    return summary


def test_compare_table_and_its_figure_show_the_sum_rate_in_gbps(sweep):
    table = sweep.table()
    head = next(line for line in table.splitlines() if line.startswith("policy"))
    assert "R [Gbps]" in head and "Mbps" not in table
    for p, s in sweep.policies.items():
        row = next(line for line in table.splitlines() if line.startswith(p + " "))
        assert row.split()[1] == f"{s.sum_rate_mbps * GBPS_PER_MBPS:.3f}", row  # R, in Gbps
        d = sweep.ranking()["policies"][p]["difference_mbps"] * GBPS_PER_MBPS
        assert (row.split()[3] == "ref") if d == 0 else row.split()[3] == f"{d:+.3f}", row
    fig = plots.sum_rate_figure(sweep.per_slot, sweep.runs, sweep.config)
    for ax in (ax for ax in fig.axes if ax.get_visible()):
        assert "[Gbps]" in ax.get_ylabel() and "Mbps" not in ax.get_ylabel()
        ys = [np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()]
        for p in sweep.policies:  # the data drawn are in the unit the axis says
            mean = sweep.per_slot[p]["sum_rate_mbps_mean"] * GBPS_PER_MBPS
            assert any(y.shape == mean.shape and np.allclose(y, mean) for y in ys), p


def test_cli_lines_show_gbps_and_the_json_keeps_mbps(capsys, tmp_path):
    assert cli.main(["simulate", *SMALL]) == 0
    text = capsys.readouterr().out
    assert cli.main(["simulate", *SMALL, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    rate = data["sum_rate_mbps"] * GBPS_PER_MBPS
    assert f"sum-rate {rate:.3f} Gbps" in text and "Mbps" not in text
    assert f"demand {data['total_demand_mbps'] * GBPS_PER_MBPS:.3f} Gbps" in text
    ues = tmp_path / "ues.csv"
    ues.write_text("x,y\n40,40\n45,50\n150,160\n160,150\n")
    assert cli.main(["snapshot", str(ues), "--maps", "2", "--method", "kmeans", "--bound"]) == 0
    text = capsys.readouterr().out
    assert "Gbps" in text and "Mbps" not in text


def test_every_claim_has_a_readable_label_for_the_figure():
    claims = tomllib.loads((STUDIES / "robustness.toml").read_text())["claims"]
    labels = [c["label"] for c in claims]
    assert len(set(labels)) == len(labels)
    for c in claims:  # words, not the code name, and short enough for a tick label
        assert c["label"] != c["key"] and "_" not in c["label"] and len(c["label"]) <= 50, c


def test_trajectory_titles_sit_on_their_panels():
    cfg = ScenarioConfig(area_size_m=100.0, n_ues=4, episode_length_slots=3)
    rng = np.random.default_rng(0)
    arr = {"map_positions_m": rng.uniform(10, 90, (4, cfg.n_maps, 3)),
           "ue_xy_m": rng.uniform(0, 100, (4, 4, 2)), "ue_mask": np.ones((4, 4), bool)}  # fmt: skip
    fig = plots.trajectories_figure({"hover": arr, "random": arr}, cfg)
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    for p in ("hover", "random"):  # each panel names its policy; no title over a pair
        assert f"{p}: top view" in titles and f"{p}: altitude over time" in titles
    assert all(sub._suptitle is None for sub in fig.subfigs)  # noqa: SLF001
