"""Run the notebooks in ``notebooks/`` and store them with their outputs.

``python3 studies/notebooks.py`` executes every notebook at its full settings
(``MAPOPT_NOTEBOOK_QUICK=0``) and writes it back in place, figures embedded, so that they show
where the repository is browsed; ``--quick`` runs the quick settings, and names (``model_tour``)
pick notebooks. The kernel starts in a temporary directory: nothing but the notebook is written.
Needs the test extra (nbclient, nbformat, ipykernel): ``python3 -m pip install -e '.[test]'``.
"""

from __future__ import annotations

import argparse
import os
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[1])
    parser.add_argument("names", nargs="*", help="notebook stems (default: all)")
    parser.add_argument("--quick", action="store_true", help="the quick settings")
    args = parser.parse_args(argv)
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
    for path in paths:
        with tempfile.TemporaryDirectory() as cwd:
            nb = execute(path, args.quick, cwd)
        text = nbformat.writes(nb)
        text += "" if text.endswith("\n") else "\n"  # as nbformat.write(nb, path) does
        # through mapopt.storage: a link planted at the notebook's name is replaced, not followed
        atomic_write(path, lambda f, text=text: f.write(text.encode("utf-8")), root=ROOT)
        print(f"{path.relative_to(ROOT)}: {path.stat().st_size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
