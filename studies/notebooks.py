"""Run the notebooks in ``notebooks/`` and store them with their outputs, or check the stored ones.

``python3 studies/notebooks.py`` executes every notebook at its default settings (quick:
``MAPOPT_NOTEBOOK_QUICK=1``, what the test suite executes) and writes it back in place, figures
embedded, so that it shows where the repository is browsed and a fresh run can be checked
against it. ``--check`` executes them the same way and writes nothing: it lists every cell whose
text output differs from the stored one (exit 1). ``--full --out DIR`` runs the full settings
(``MAPOPT_NOTEBOOK_QUICK=0``: longer episodes, finer grids) and writes them under DIR, never in
place. Names (``model_tour``) pick notebooks. The kernel starts in a temporary directory:
nothing but the notebook is written. Needs the test extra (nbclient, nbformat, ipykernel):
``python3 -m pip install -e '.[test]'``.

What is compared (:func:`text_outputs`): per code cell, every stream (stdout, stderr) and every
``text/plain`` of a result or display, and how many figures (``image/png``) it drew, not their
bytes. Wall-clock times are the one thing a notebook may print that differs between two runs;
a notebook prints each inside a bracket that begins with ``wall``, e.g. ``[wall 1.2 s]`` or
``[wall 3.96 ms per decision, 0.6 s]``, and :func:`mask_wall_times` replaces every such bracket
by ``[wall ...]`` before the comparison. Every other printed number must come from the seeds
alone.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from mapopt.storage import atomic_write
from mapopt.validation import InstanceOf, invalid_type, validate

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
FIGURE_DPI = 80  # resolution of the embedded figures (keeps a notebook well under 1 MB)
PROG = "python3 studies/notebooks.py"
WALL_TIME = re.compile(r"\[wall\b[^\]\n]*\]")
"""A wall-time bracket: ``[wall`` up to the next ``]`` on the same line."""
WALL_MASK = "[wall ...]"


def notebook_paths(names: list[str] | None = None) -> list[Path]:
    """The notebooks of ``notebooks/`` (all, or those whose stem is in ``names``)."""
    if names is not None:
        if isinstance(names, str) or not isinstance(names, list | tuple):
            raise invalid_type("names", names, "None or a list of notebook names")
        for i, name in enumerate(names):
            validate(f"names[{i}]", name, InstanceOf(str, "a notebook name"))
    paths = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
    if names:
        unknown = sorted(set(names) - {p.stem for p in paths})
        if unknown:
            known = ", ".join(p.stem for p in paths)
            raise ValueError(f"names={unknown!r}: no such notebook; known: {known}")
        paths = [p for p in paths if p.stem in names]
    return paths


def execute(path: Path, quick: bool, cwd: str | os.PathLike, timeout_s: int = 1200) -> Any:
    """The notebook at ``path`` executed in a fresh kernel started in ``cwd`` (not written)."""
    import nbclient
    import nbformat

    nb = nbformat.read(path, as_version=4)
    env = {**os.environ, "MAPOPT_NOTEBOOK_QUICK": "1" if quick else "0", "MPLBACKEND": "Agg"}
    # the kernel starts in cwd: make it import this checkout, not another installed copy
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if "PYTHONPATH" in env else "")
    client = nbclient.NotebookClient(
        nb,
        timeout=timeout_s,
        kernel_name="python3",
        # embedded PNGs at a modest resolution, whatever the local matplotlibrc says
        extra_arguments=[f"--InlineBackend.rc={{'figure.dpi': {FIGURE_DPI}}}"],
        record_timing=False,  # no timestamps in the stored notebook
        resources={"metadata": {"path": str(cwd)}},
    )
    client.execute(env=env)
    return nb


def mask_wall_times(text: str) -> str:
    """``text`` with every wall-time bracket replaced by :data:`WALL_MASK`.

    >>> mask_wall_times("R = 22.83 Gbps   [wall 105.68 ms per decision, 11.4 s]")
    'R = 22.83 Gbps   [wall ...]'
    >>> mask_wall_times("nlp solved in 2.6 s")  # a time outside a bracket stays: it is compared
    'nlp solved in 2.6 s'
    """
    return WALL_TIME.sub(WALL_MASK, text)


def text_outputs(nb: Any) -> list[list[str]]:
    """Per code cell of ``nb``, what :func:`stale_cells` compares, wall times masked: each
    stream (consecutive pieces of one stream joined: how the kernel split a print is not
    output), each ``text/plain`` of a result or display, one ``image/png`` marker per figure
    (not its bytes), and each error's name and message."""
    cells = []
    for cell in nb["cells"]:
        if cell["cell_type"] != "code":
            continue
        items: list[str] = []
        last_stream = None
        for out in cell.get("outputs", []):
            kind = out["output_type"]
            if kind == "stream":
                text = "".join(out["text"])
                if last_stream == out["name"]:
                    items[-1] += text
                else:
                    items.append(f"stream {out['name']}:\n" + text)
                last_stream = out["name"]
                continue
            last_stream = None
            if kind == "error":
                items.append(f"error {out['ename']}: {out['evalue']}")
                continue
            data = out.get("data", {})
            if "text/plain" in data:
                items.append(f"{kind} text/plain:\n" + "".join(data["text/plain"]))
            if "image/png" in data:
                items.append(f"{kind} image/png")
        cells.append([mask_wall_times(item) for item in items])
    return cells


def stale_cells(stored: Any, fresh: Any) -> list[str]:
    """One report per code cell whose :func:`text_outputs` differ between the ``stored``
    notebook and a ``fresh`` execution of it (a unified diff, stored first); [] when none."""
    old, new = text_outputs(stored), text_outputs(fresh)
    sources = [c["source"] for c in fresh["cells"] if c["cell_type"] == "code"]
    if len(old) != len(new):
        return [f"{len(old)} code cells stored, {len(new)} executed"]
    reports = []
    for i, (a, b) in enumerate(zip(old, new, strict=True)):
        if a == b:
            continue
        first = "".join(sources[i]).strip().splitlines()[:1] or [""]
        diff = difflib.unified_diff(
            "\n".join(a).splitlines(),
            "\n".join(b).splitlines(),
            "stored",
            "fresh",
            lineterm="",
        )
        reports.append(f"code cell {i + 1} ({first[0][:60]!r}):\n" + "\n".join(diff))
    return reports


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[1])
    parser.add_argument("names", nargs="*", help="notebook stems (default: all)")
    parser.add_argument(
        "--check",
        action="store_true",
        help="execute at the default settings, write nothing, list the cells whose text "
        "output differs from the stored one (exit 1)",
    )
    parser.add_argument(
        "--full", action="store_true", help="the full settings (needs --out: never in place)"
    )
    parser.add_argument("--out", type=Path, help="write the executed notebooks under this folder")
    args = parser.parse_args(argv)
    if args.full and args.out is None:
        print(
            f"{PROG}: --full needs --out DIR: the stored notebooks hold the default settings, "
            "the ones the test suite checks",
            file=sys.stderr,
        )
        return 2
    if args.check and (args.full or args.out is not None):
        print(
            f"{PROG}: --check compares at the default settings and writes nothing",
            file=sys.stderr,
        )
        return 2
    try:
        import nbclient  # noqa: F401
        import nbformat
    except ImportError as err:
        print(
            f"{PROG}: {err.name} is missing; it comes with the test extra: "
            "python3 -m pip install -e '.[test]'",
            file=sys.stderr,
        )
        return 2
    try:
        paths = notebook_paths(args.names)
    except ValueError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 2
    stale = 0
    for path in paths:
        with tempfile.TemporaryDirectory() as cwd:
            nb = execute(path, not args.full, cwd)
        name = path.relative_to(ROOT)
        if args.check:
            reports = stale_cells(nbformat.read(path, as_version=4), nb)
            stale += bool(reports)
            print(f"{name}: " + ("stale\n" + "\n".join(reports) if reports else "up to date"))
            continue
        text = nbformat.writes(nb)
        text += "" if text.endswith("\n") else "\n"  # as nbformat.write(nb, path) does
        root = ROOT if args.out is None else args.out
        root.mkdir(parents=True, exist_ok=True)
        target = path if args.out is None else args.out / path.name
        # through mapopt.storage: a link planted at the notebook's name is replaced, not followed
        atomic_write(target, lambda f, text=text: f.write(text.encode("utf-8")), root=root)
        shown = name if args.out is None else target
        print(f"{shown}: {target.stat().st_size / 1024:.0f} KiB")
    if stale:
        print(f"{stale} stale; store them again: {PROG}", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
