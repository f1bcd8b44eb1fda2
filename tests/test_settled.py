"""``studies/settled.py``: paired ratios and settled flight read back from stored runs."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.harness import run_sweep
from evaluation.store import load_record, load_run
from mapopt import ScenarioConfig

STUDIES = Path(__file__).resolve().parents[1] / "studies"
if str(STUDIES) not in sys.path:  # the studies are scripts beside each other, not a package
    sys.path.insert(0, str(STUDIES))
import settled as st  # noqa: E402

CFG = ScenarioConfig(n_ues=10).replace(**{"mobility.model": "group_random_waypoint"})


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("settled")
    run_sweep(
        CFG, ["hover", "random"], runs=3, steps=30, seed=4, out_dir=out, progress=False, plots=False
    )
    return out


def test_measures_equal_the_stored_runs(sweep):
    s = st.settled(sweep, "random", "hover", runs=3)
    rate = np.array([load_record(sweep, "random", r)["sum_rate_mbps"] for r in range(3)])
    ref = np.array([load_record(sweep, "hover", r)["sum_rate_mbps"] for r in range(3)])
    assert s.ratio[0] == pytest.approx(rate.mean() / ref.mean())
    assert s.ratio[1] < s.ratio[0] < s.ratio[2]
    assert s.lowest_ratio == pytest.approx((rate / ref).min())
    runs = [load_run(sweep, "random", r) for r in range(3)]
    # 30 slots: the settled phase starts at slot 10; positions row t + 1 follow slot t
    alt = np.mean([a["map_positions_m"][11:, :, 2].mean() for a in runs])
    assert s.altitude_m == pytest.approx(alt)
    flown = np.mean(
        [np.linalg.norm(np.diff(a["map_positions_m"][10:], axis=0), axis=-1).mean() for a in runs]
    )
    assert s.speed_m_per_slot == pytest.approx(flown) and flown > 0
    # hovering MAPs never move, and the reference against itself is 1 exactly
    still = st.settled(sweep, "hover", "hover", runs=3)
    assert still.speed_m_per_slot == 0.0 and still.ratio == (1.0, 1.0, 1.0)


def test_cli_prints_a_table_and_refuses_missing_runs(sweep, capsys):
    assert st.main([str(sweep), "--runs", "3", "--reference", "hover", "--policies", "random"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 4 and out[2].startswith("| `hover` | 3 |") and "`random`" in out[3]
    assert st.main([str(sweep), "--runs", "5", "--reference", "hover", "--policies", "random"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("settled.py: error:")
    with pytest.raises(ValueError, match="runs=1"):
        st.settled(sweep, "random", "hover", runs=1)


def test_runs_as_a_script_from_the_repository_root(sweep):
    args = [str(sweep), "--runs", "3", "--reference", "hover", "--policies", "random"]
    proc = subprocess.run(
        [sys.executable, "studies/settled.py", *args],
        cwd=STUDIES.parent,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[3].startswith("| `random` | 3 |")
