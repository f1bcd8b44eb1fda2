"""The notebooks: committed with their outputs at their default (quick) settings, run top to
bottom with nbclient without writing into the checkout, and their stored text outputs equal to
those of that fresh run (wall times masked: studies/notebooks.py says how)."""

from __future__ import annotations

import hashlib
import re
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
def test_committed_with_outputs_at_the_checked_settings(path):
    """Executed top to bottom in one kernel (python3 studies/notebooks.py), figures embedded,
    at the settings test_stored_outputs_match_a_fresh_run executes."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.nbformat == 4
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert [cell.execution_count for cell in code] == list(range(1, len(code) + 1)), path.name
    assert not errors(nb)
    assert images(nb) >= 3, path.name
    first = code[0]
    assert "MAPOPT_NOTEBOOK_QUICK" in first.source and "QUICK" in first.source
    assert "QUICK = True" in "".join(o.get("text", "") for o in first.outputs), path.name
    assert path.stat().st_size < MAX_BYTES, f"{path.name}: {path.stat().st_size} bytes"
    assert all("execution" not in cell.metadata for cell in code), "timestamps stored"


def code_source(path) -> str:
    nb = nbformat.read(path, as_version=4)
    return "\n".join(cell.source for cell in nb.cells if cell.cell_type == "code")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_drive_planners_without_the_harness(path):
    """The sweep's machinery (evaluation.harness, evaluation.policies) is not what a user
    calls to run a planner: the notebooks use the constructors and mapopt.planning.rollout."""
    source = code_source(path)
    assert "evaluation" not in source, path.name


def test_every_agent_label_names_its_policy():
    """A bare "DA-PPO" hid which of the agents was shown: each label says which."""
    source = code_source(ROOT / "notebooks" / "learned_vs_optimal.ipynb")
    labels = re.findall(r"DA-PPO[^\"]*", source)
    assert labels and all(re.match(r"DA-PPO, (shipped|paper) recipe", x) for x in labels)
    assert 'load_policy("da-ppo")' in source and '"da-ppo":' in source
    assert 'load_policy("da-ppo-paper", greedy=False)' in source
    assert '"da-ppo-paper:greedy=false":' in source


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


def test_the_runner_refuses_full_settings_in_place(capsys):
    assert runner.main(["--full"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err
    assert runner.main(["--check", "--out", "somewhere"]) == 2
    assert "writes nothing" in capsys.readouterr().err


# -- the comparison of stored and fresh outputs, on hand-made notebooks -----------------------


def notebook(*outputs_per_cell):
    cells = [nbformat.v4.new_markdown_cell("# title")]
    for i, outputs in enumerate(outputs_per_cell):
        cell = nbformat.v4.new_code_cell(f"cell_{i}()", execution_count=i + 1)
        cell.outputs = [nbformat.from_dict(o) for o in outputs]
        cells.append(cell)
    return nbformat.v4.new_notebook(cells=cells)


def stream(text, name="stdout"):
    return {"output_type": "stream", "name": name, "text": text}


def figure(png, plain="<Figure size 800x400 with 1 Axes>"):
    data = {"image/png": png, "text/plain": plain}
    return {"output_type": "display_data", "data": data, "metadata": {}}


def test_mask_replaces_wall_brackets_only():
    text = "R = 22.83 Gbps [wall 105.68 ms per decision, 11.4 s]; nlp [wall 2.6 s] in 2.6 s\n"
    assert runner.mask_wall_times(text) == "R = 22.83 Gbps [wall ...]; nlp [wall ...] in 2.6 s\n"
    # a bracket ends at its line: an unclosed one does not swallow the next line's numbers
    assert runner.mask_wall_times("[wall 1 s\nR = 2.0") == "[wall 1 s\nR = 2.0"
    assert runner.mask_wall_times("[walls 1 s]") == "[walls 1 s]"


def test_stale_cells_flags_a_changed_number_and_nothing_else():
    stored = notebook([stream("R = 23.43 Gbps [wall 46.21 ms]\n")], [figure("AAAA")])
    same = notebook([stream("R = 23.43 Gbps [wall 3.00 ms]\n")], [figure("BBBB")])
    assert runner.stale_cells(stored, same) == []  # wall time and PNG bytes are not compared
    changed = notebook([stream("R = 23.26 Gbps [wall 46.21 ms]\n")], [figure("AAAA")])
    (report,) = runner.stale_cells(stored, changed)
    assert report.startswith("code cell 1 ('cell_0()')")
    assert "-R = 23.43 Gbps [wall ...]" in report and "+R = 23.26 Gbps [wall ...]" in report


def test_stale_cells_joins_split_streams_but_sees_everything_else():
    stored = notebook([stream("a\nb\n")], [figure("AAAA")])
    split = notebook([stream("a\n"), stream("b\n")], [figure("AAAA")])
    assert runner.stale_cells(stored, split) == []  # how the kernel flushed is not output
    for fresh in (
        notebook([stream("a\n"), stream("b\n", "stderr")], [figure("AAAA")]),  # a warning
        notebook([stream("a\nb\n")], []),  # a figure gone
        notebook([stream("a\nb\n")], [figure("AAAA", "<Figure size 800x400 with 2 Axes>")]),
        notebook([stream("a\nb\n")]),  # a cell gone
    ):
        assert runner.stale_cells(stored, fresh), fresh
    error = {"output_type": "error", "ename": "ValueError", "evalue": "x=1", "traceback": []}
    (report,) = runner.stale_cells(stored, notebook([stream("a\nb\n")], [error]))
    assert "code cell 2" in report and "error ValueError: x=1" in report


# -- the notebooks executed: once each, shared by the tests below ----------------------------


def digest(paths) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


@pytest.fixture(scope="module", params=NOTEBOOKS, ids=lambda p: p.stem)
def executed(request, tmp_path_factory):
    """(path, the notebook executed at its default settings, the checkout's notebooks and
    their folder's listing before and after): one execution per notebook for every test."""
    path = request.param
    before = digest(NOTEBOOKS), sorted(p.name for p in path.parent.iterdir())
    try:
        nb = runner.execute(path, quick=True, cwd=tmp_path_factory.mktemp(path.stem), timeout_s=600)
    except nbclient.exceptions.CellExecutionError as err:
        pytest.fail(f"{path.name}: {str(err)[-3000:]}")
    after = digest(NOTEBOOKS), sorted(p.name for p in path.parent.iterdir())
    return path, nb, before, after


@pytest.mark.slow
def test_notebook_runs(executed):
    path, nb, before, after = executed
    assert images(nb) >= 3, f"{path.name} drew {images(nb)} figures"
    assert not errors(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert "QUICK = True" in "".join(o.get("text", "") for o in code[0].outputs)
    # nothing written into the checkout: the notebooks unchanged, nothing beside them
    assert after == before


@pytest.mark.slow
def test_stored_outputs_match_a_fresh_run(executed):
    """Every stored text output (wall times masked) is what executing the notebook prints now:
    a change to the code, the checkpoints or the notebook that moves a number fails here."""
    path, nb, _, _ = executed
    stale = runner.stale_cells(nbformat.read(path, as_version=4), nb)
    assert not stale, (
        f"{path.name}: stored outputs are stale; store them again with "
        f"python3 studies/notebooks.py {path.stem}\n" + "\n".join(stale)
    )
