"""The layering of the packages, checked on every module's import statements and at runtime.

``mapopt`` (the model) imports no planner (``baselines``, ``learned``), not the harness
(``evaluation``) and never torch; ``baselines`` and ``learned`` never import each other;
neither planner package imports ``evaluation``. The static check reads every ``import``
with :mod:`ast`, those inside functions and ``TYPE_CHECKING`` blocks included, and string
literals given to ``importlib.import_module`` / ``__import__``; the runtime check imports
the packages in a fresh interpreter and lists what landed in ``sys.modules``. Both
checkers are exercised on forbidden imports of their own, so the test can fail.
"""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> top-level names it must never import.
FORBIDDEN: dict[str, frozenset[str]] = {
    "mapopt": frozenset({"baselines", "learned", "evaluation", "torch"}),
    "baselines": frozenset({"learned", "evaluation"}),
    "learned": frozenset({"baselines", "evaluation"}),
}


def module_name(path: Path, root: Path) -> str:
    """Dotted module name of ``path`` under ``root`` (``pkg/__init__.py`` -> ``pkg``)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module ``source`` (the text of ``module``) can import, relative imports resolved.

    ``from a.b import c`` yields both ``a.b`` and ``a.b.c`` (``c`` may be a submodule).
    """
    package = module.split(".") if is_package else module.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level > len(package):
                    raise ValueError(f"{module}: relative import beyond the top-level package")
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names if alias.name != "*")
        elif (
            isinstance(node, ast.Call)
            and _call_name(node.func) in {"import_module", "__import__"}
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.add(node.args[0].value)
    found.discard("")
    return found


def _call_name(func: ast.expr) -> str:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return ""


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """The imports of ``module`` that cross a forbidden edge, sorted."""
    banned = FORBIDDEN.get(module.split(".")[0], frozenset())
    return sorted(
        name
        for name in imported_modules(source, module, is_package)
        if name.split(".")[0] in banned
    )


def tree_violations(root: Path) -> dict[str, list[str]]:
    """``{module: forbidden imports}`` over every module of the layered packages under root."""
    bad: dict[str, list[str]] = {}
    for path in layered_files(root):
        name = module_name(path, root)
        found = violations(path.read_text(), name, path.name == "__init__.py")
        if found:
            bad[name] = found
    return bad


def layered_files(root: Path) -> list[Path]:
    return sorted(p for pkg in FORBIDDEN for p in (root / pkg).rglob("*.py"))


FILES = layered_files(ROOT)


def test_every_package_is_scanned():
    names = {module_name(p, ROOT) for p in FILES}
    # a wrong root or a renamed folder would otherwise make the parametrized test vacuous
    for expected in ("mapopt", "mapopt.network", "mapopt.env.core", "baselines", "learned"):
        assert expected in names
    assert {n.split(".")[0] for n in names} == set(FORBIDDEN)


@pytest.mark.parametrize("path", FILES, ids=[module_name(p, ROOT) for p in FILES])
def test_module_imports_respect_layering(path):
    name = module_name(path, ROOT)
    assert violations(path.read_text(), name, path.name == "__init__.py") == []


# -- the static checker can fail -----------------------------------------------------------


@pytest.mark.parametrize(
    ("module", "source", "expected"),
    [
        ("mapopt.network", "import torch", ["torch"]),
        ("mapopt.network", "import torch.nn as nn", ["torch.nn"]),
        ("mapopt.network", "from torch import nn", ["torch", "torch.nn"]),
        (
            "mapopt.planning",
            "def f():\n    from baselines.simple import HoverPlanner\n",
            [
                "baselines.simple",
                "baselines.simple.HoverPlanner",
            ],
        ),
        ("mapopt.env.core", "if TYPE_CHECKING:\n    import learned\n", ["learned"]),
        ("mapopt.snapshot", "import numpy, evaluation.harness", ["evaluation.harness"]),
        ("mapopt.units", "import importlib\nimportlib.import_module('torch')", ["torch"]),
        ("mapopt.units", "__import__('learned.policy')", ["learned.policy"]),
        (
            "baselines.simple",
            "class A:\n    def f(self):\n        import learned.policy\n",
            ["learned.policy"],
        ),
        (
            "baselines.centralized",
            "from evaluation import harness",
            [
                "evaluation",
                "evaluation.harness",
            ],
        ),
        (
            "learned.policy",
            "from baselines import HoverPlanner",
            [
                "baselines",
                "baselines.HoverPlanner",
            ],
        ),
        ("learned.train", "from evaluation.policies import *", ["evaluation.policies"]),
        # allowed edges
        ("baselines.simple", "import mapopt\nfrom mapopt.planning import PlannerState", []),
        ("learned.policy", "import torch\nfrom .model import ActorCritic", []),
        ("mapopt.network", "import torchvision_like_name, numpy as np", []),
        ("mapopt.env", "from .core import VectorEnv\nfrom .. import planning", []),
    ],
)
def test_static_checker_flags_forbidden_imports(module, source, expected):
    is_package = module == "mapopt.env"
    assert violations(source, module, is_package) == expected


def test_relative_imports_resolve_to_their_package():
    assert imported_modules("from .model import A", "learned.policy") >= {"learned.model"}
    assert imported_modules("from .. import planning", "mapopt.env.core") >= {"mapopt.planning"}
    assert imported_modules("from . import core", "mapopt.env", is_package=True) >= {
        "mapopt.env.core"
    }
    with pytest.raises(ValueError, match="beyond the top-level package"):
        imported_modules("from ... import x", "mapopt.env.core")


def test_tree_checker_finds_a_forbidden_import_in_a_scratch_copy(tmp_path):
    for pkg in FORBIDDEN:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("*.pt"))
    assert tree_violations(tmp_path) == {}
    target = tmp_path / "mapopt" / "network.py"
    target.write_text(target.read_text() + "\n\ndef _late():\n    import torch\n")
    other = tmp_path / "learned" / "policy.py"
    other.write_text(other.read_text() + "\nfrom baselines.simple import HoverPlanner\n")
    assert tree_violations(tmp_path) == {
        "mapopt.network": ["torch"],
        "learned.policy": ["baselines.simple", "baselines.simple.HoverPlanner"],
    }


# -- runtime: what importing a package loads -----------------------------------------------

_PROBE = """
import importlib, json, pkgutil, sys
roots, banned = sys.argv[1].split(","), set(sys.argv[2].split(","))
for root in roots:
    pkg = importlib.import_module(root)
    for info in pkgutil.walk_packages(getattr(pkg, "__path__", []), root + "."):
        importlib.import_module(info.name)
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in banned)))
"""


def loaded_in_fresh_interpreter(roots: list[str], banned: set[str]) -> list[str]:
    """Modules with a top-level name in ``banned`` that importing ``roots`` (and every
    submodule of each) leaves in ``sys.modules`` of a new interpreter."""
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, ",".join(roots), ",".join(sorted(banned))],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_importing_mapopt_loads_no_torch_and_no_planner():
    assert loaded_in_fresh_interpreter(["mapopt", "mapopt.env"], set(FORBIDDEN["mapopt"])) == []


@pytest.mark.parametrize("package", ["baselines", "learned"])
def test_importing_a_planner_package_loads_no_other_planner_nor_evaluation(package):
    assert loaded_in_fresh_interpreter([package], set(FORBIDDEN[package])) == []


def test_runtime_checker_can_fail():
    # json is imported by the probe itself, so it must be reported when banned
    assert "json" in loaded_in_fresh_interpreter(["mapopt"], {"json"})


# -- no private name crosses a file ---------------------------------------------------------

#: Top-level names of the project's own modules: the four packages, the studies' scripts and the
#: benchmarks.
PROJECT = ("mapopt", "baselines", "learned", "evaluation", "studies", "benchmarks")


def is_private(name: str) -> bool:
    """A leading underscore, and not a dunder (``__version__`` and ``__all__`` are public)."""
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    package = module.split(".") if is_package else module.split(".")[:-1]
    if not node.level:
        return node.module or ""
    base = package[: len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _dotted(node: ast.expr) -> list[str] | None:
    """``a.b.c`` as ["a", "b", "c"]; None when the chain does not start at a plain name."""
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    return [node.id, *reversed(parts)] if isinstance(node, ast.Name) else None


def private_uses(
    source: str, module: str, modules: set[str], is_package: bool = False
) -> list[str]:
    """The private names and modules of other project files that ``source`` (the text of
    ``module``) imports, or reaches as an attribute of an imported project module (``rep._x``
    after ``from evaluation import store as st``), sorted; ``modules``: the project's
    module names, which tell a module from another imported name."""
    found: set[str] = set()
    bound: dict[str, str] = {}  # local name -> the project module it is bound to

    def check_module(name: str) -> None:
        if name.split(".")[0] in PROJECT and name != module:
            parts = name.split(".")
            for i, part in enumerate(parts):
                if is_private(part):
                    found.add(".".join(parts[: i + 1]))
                    return

    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                check_module(alias.name)
                if alias.name.split(".")[0] in PROJECT:
                    if alias.asname:
                        bound[alias.asname] = alias.name
                    else:
                        top = alias.name.split(".")[0]
                        bound[top] = top
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, module, is_package)
            if target.split(".")[0] not in PROJECT or target == module:
                continue
            check_module(target)
            for alias in node.names:
                if alias.name == "*":
                    continue
                full = f"{target}.{alias.name}"
                if is_private(alias.name):
                    found.add(full)
                if full in modules:
                    bound[alias.asname or alias.name] = full
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not isinstance(node.ctx, ast.Load):
            continue
        parts = _dotted(node)
        if not parts or parts[0] not in bound:
            continue
        chain = bound[parts[0]].split(".") + parts[1:]
        # the longest prefix that is a module; the name after it is what is reached
        for cut in range(len(chain) - 1, 0, -1):
            if ".".join(chain[:cut]) in modules:
                if ".".join(chain[:cut]) != module and is_private(chain[cut]):
                    found.add(".".join(chain[: cut + 1]))
                break
    return sorted(found)


def scanned_files(root: Path) -> list[Path]:
    return sorted(p for top in PROJECT for p in (root / top).rglob("*.py"))


def project_modules(root: Path) -> set[str]:
    return {module_name(p, root) for p in scanned_files(root)}


SCANNED = scanned_files(ROOT)
MODULES = project_modules(ROOT)


def test_every_project_file_is_scanned_for_private_names():
    names = {module_name(p, ROOT) for p in SCANNED}
    for expected in ("mapopt.network", "evaluation.harness", "evaluation.store", "studies.settled"):
        assert expected in names
    assert {n.split(".")[0] for n in names} == set(PROJECT)


@pytest.mark.parametrize("path", SCANNED, ids=[module_name(p, ROOT) for p in SCANNED])
def test_no_private_name_is_imported_across_files(path):
    name = module_name(path, ROOT)
    assert private_uses(path.read_text(), name, MODULES, path.name == "__init__.py") == []


@pytest.mark.parametrize(
    ("module", "source", "expected"),
    [
        ("evaluation.cli", "from evaluation.harness import _cores", ["evaluation.harness._cores"]),
        ("evaluation.cli", "from evaluation import _io", ["evaluation._io"]),
        ("evaluation.cli", "from evaluation._io import dumps_json", ["evaluation._io"]),
        ("mapopt.network", "def f():\n    import mapopt._matching\n", ["mapopt._matching"]),
        ("mapopt.network", "import mapopt._matching as m", ["mapopt._matching"]),
        ("evaluation.study", "from .harness import _cores", ["evaluation.harness._cores"]),
        (
            "evaluation.study",
            "from evaluation import store as st\nst._write_csv(1)",
            ["evaluation.store._write_csv"],
        ),
        (
            "evaluation.cli",
            "import evaluation.study\nx = evaluation.study._rel",
            ["evaluation.study._rel"],
        ),
        (
            "studies.settled",
            "import evaluation.study as st\ndef f():\n    return st._versions()\n",
            ["evaluation.study._versions"],
        ),
        # allowed: public names, dunders, other libraries' private names, one's own names
        ("evaluation.cli", "from evaluation.harness import cores", []),
        ("evaluation.cli", "from mapopt import __version__\nimport mapopt\nmapopt.__doc__", []),
        ("evaluation.cli", "import numpy as np\nx = np._NoValue", []),
        ("evaluation.study", "from evaluation import store as st\nst.write_csv", []),
        ("evaluation.harness", "def _f():\n    pass\n\n_f()\nself._x = 1", []),
        ("evaluation.cli", "from evaluation.harness import Summary\nSummary._private", []),
    ],
)
def test_private_name_checker_flags_crossings(module, source, expected):
    assert private_uses(source, module, MODULES) == expected


# -- the notebooks call only public names ------------------------------------------------

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def notebook_names(source: str) -> list[tuple[str, str]]:
    """(module, name) of every ``from M import n`` of the project and every ``alias.n`` of an
    imported project module (``from mapopt import channel as ch`` then ``ch.law``)."""
    tree = ast.parse(source)
    aliases: dict[str, str] = {}
    used: list[tuple[str, str]] = []
    project = ("mapopt", "baselines", "learned", "evaluation")
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in project:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                try:
                    __import__(full)
                    aliases[a.asname or a.name] = full  # a module: its attributes are checked
                except ImportError:
                    used.append((node.module, a.name))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in project:
                    aliases[a.asname or a.name] = a.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if node.value.id in aliases:
                used.append((aliases[node.value.id], node.attr))
    return used


def non_public(used: list[tuple[str, str]]) -> list[str]:
    """The names of ``used`` that are private, or that their module's ``__all__`` (where it
    has one) does not list."""
    import importlib

    out = []
    for module, name in used:
        public = getattr(importlib.import_module(module), "__all__", None)
        if name.startswith("_") or (public is not None and name not in public):
            out.append(f"{module}.{name}")
    return out


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.name)
def test_notebooks_call_only_public_names(notebook):
    cells = json.loads(notebook.read_text())["cells"]
    source = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
    lines = [ln for ln in source.splitlines() if not ln.lstrip().startswith(("%", "!"))]
    used = notebook_names("\n".join(lines))
    assert used, "the scan found no project name: the checker would pass vacuously"
    assert not non_public(used)


def test_notebook_name_checker_flags_a_kernel_and_a_private_name():
    source = (
        "from mapopt import channel as ch\nfrom mapopt.config import _PRESETS\n"
        "ch.free_space_path_loss_db(1.0, 28e9)\nch.coverage_radius_m(1.0, 60.0)\n"
    )
    assert non_public(notebook_names(source)) == [
        "mapopt.config._PRESETS",
        "mapopt.channel.free_space_path_loss_db",
    ]
