"""The notebooks: committed with their outputs (full settings), and still run top to bottom
(quick settings) with nbclient, without writing into the checkout."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import nbclient  # the test extra installs both: a missing one is a failure, not a skip
import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
if str(STUDIES) not in sys.path:  # the studies are scripts beside each other, not a package
    sys.path.insert(0, str(STUDIES))

import notebooks as runner  # noqa: E402  (studies/notebooks.py, run as a script)

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
MAX_BYTES = 1_000_000


def test_the_notebooks_are_there():
    names = {p.name for p in NOTEBOOKS}
    assert {"learned_vs_optimal.ipynb", "model_tour.ipynb"} <= names
    assert runner.notebook_paths() == NOTEBOOKS


def images(nb) -> int:
    return sum(
        "image/png" in out.get("data", {})
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
    )


def errors(nb) -> list:
    return [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.get("output_type") == "error"
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_with_outputs_at_full_settings(path):
    """Executed top to bottom in one kernel (python3 studies/notebooks.py), figures embedded."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert [cell.execution_count for cell in code] == list(range(1, len(code) + 1)), path.name
    assert not errors(nb)
    assert images(nb) >= 3, path.name
    first = code[0]
    assert "MAPOPT_NOTEBOOK_QUICK" in first.source and "QUICK" in first.source
    assert "QUICK = False" in "".join(o.get("text", "") for o in first.outputs), path.name
    assert path.stat().st_size < MAX_BYTES, f"{path.name}: {path.stat().st_size} bytes"
    assert all("execution" not in cell.metadata for cell in code), "timestamps stored"


def test_the_runner_refuses_an_unknown_name(capsys):
    with pytest.raises(ValueError, match="names=.*no_such_notebook"):
        runner.notebook_paths(["no_such_notebook"])
    assert runner.main(["no_such_notebook"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_notebook" in err


def test_the_runner_says_what_to_install_without_nbclient(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "nbclient", None)  # import nbclient now fails
    assert runner.main([]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nbclient" in err and "[test]" in err


def digest(paths) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path):
    before = digest(NOTEBOOKS)
    tracked = sorted(p.name for p in path.parent.iterdir())
    try:
        nb = runner.execute(path, quick=True, cwd=tmp_path, timeout_s=600)
    except nbclient.exceptions.CellExecutionError as err:
        pytest.fail(f"{path.name}: {str(err)[-3000:]}")
    assert images(nb) >= 3, f"{path.name} drew {images(nb)} figures"
    assert not errors(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert "QUICK = True" in "".join(o.get("text", "") for o in code[0].outputs)
    # nothing written into the checkout: the notebooks unchanged, nothing beside them
    assert digest(NOTEBOOKS) == before
    assert sorted(p.name for p in path.parent.iterdir()) == tracked
