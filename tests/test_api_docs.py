"""The API reference (mkdocs.yml, docs/api/): built strictly from the docstrings, offline.

The build needs mkdocs, mkdocstrings-python and mkdocs-material (the test extra): without them
the build test fails ("No module named mkdocs"), it does not skip. The site goes to a temporary
directory, never into the checkout.
"""

import importlib
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def _module(name: str):  # the extension and the hook are files of docs/api/, not a package
    spec = importlib.util.spec_from_file_location(f"_api_docs_{name}", API / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}  # material's banner about its successor
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def _page(site: Path, name: str) -> str:
    return (site / "api" / name / "index.html").read_text()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("page", "names"),
    [
        ("mapopt", ["mapopt.ScenarioConfig", "mapopt.evaluate_snapshot", "mapopt.PRESETS"]),
        ("mapopt", ["mapopt.planning.Planner", "mapopt.planning.PlannerState"]),
        ("mapopt", ["mapopt.planning.rollout", "mapopt.planning.Rollout"]),
        ("mapopt.env", ["mapopt.env.VectorEnv", "mapopt.env.parallel_env"]),
        ("baselines", ["baselines.bound_snapshot", "baselines.RecedingHorizonPlanner"]),
        ("learned", ["learned.load_policy", "learned.LearnedPlanner", "learned.TrainConfig"]),
        ("evaluation", ["evaluation.load_runs", "evaluation.harness.run_sweep"]),
        ("evaluation", ["evaluation.stats.paired", "evaluation.policies.parse_policy"]),
    ],
)
def test_page_has_an_entry_per_public_name(site, page, names):
    html = _page(site, page)
    missing = [n for n in names if f'id="{n}"' not in html]
    assert not missing, f"api/{page}: no entry for {missing}"


@pytest.mark.slow
@pytest.mark.parametrize("package", ["mapopt", "mapopt.env", "baselines", "learned"])
def test_page_lists_exactly_the_package_all(site, package):
    # every name of __all__ has an entry, and no other top-level name of the package does (a
    # submodule with a section of its own, such as mapopt.planning, aside)
    module = importlib.import_module(package)
    html = _page(site, package)
    entries = set(re.findall(rf'id="{re.escape(package)}\.([A-Za-z_]\w*)"', html))
    entries = {e for e in entries if importlib.util.find_spec(f"{package}.{e}") is None}
    assert entries == set(module.__all__)


@pytest.mark.slow
def test_the_other_pages_are_built(site):
    for page in ("model", "results", "robustness", "optimality", "performance", "architecture"):
        assert (site / page / "index.html").is_file(), page
    assert (site / "index.html").is_file()


@pytest.mark.slow
def test_docstrings_render_as_markdown(site):
    html = _page(site, "evaluation")
    # doctests are highlighted code, not a paragraph of ">>>" lines; no raw Sphinx role is left
    assert '<div class="highlight"><pre>' in html
    assert not re.search(r"<p>&gt;&gt;&gt;", html)
    for page in ("mapopt", "mapopt.env", "baselines", "learned", "evaluation"):
        assert not re.search(r":(class|func|meth|mod|attr|data):", _page(site, page)), page


@pytest.mark.slow
def test_pages_load_nothing_from_the_network(site):
    # no web fonts, scripts or style sheets from a CDN: the site works offline
    remote = re.compile(
        r"""(?:src|href)=["']https?://[^"']+\.(?:js|css|woff2?)|fonts\.googleapis"""
    )
    for page in site.rglob("*.html"):
        assert not remote.search(page.read_text()), page


def test_roles_become_code():
    ext = _module("griffe_rst")

    class _Obj:  # no collection: nothing resolves, a role becomes plain code
        modules_collection = None
        package = None
        parent = None
        path = "x"

    text = ext.markdown(_Obj(), "See :class:`~mapopt.config.ScenarioConfig` and :func:`rollout`.")
    assert ":class:" not in text and ":func:" not in text
    assert "<code>ScenarioConfig</code>" in text and "<code>rollout</code>" in text
    assert 'identifier="mapopt.config.ScenarioConfig" optional' in text  # another package's name


def test_doctests_become_fenced_code():
    ext = _module("griffe_rst")
    text = ext.markdown(None, "Text.\n\n>>> 1 + 1\n2\n\nMore.")
    assert text == "Text.\n\n```pycon\n>>> 1 + 1\n2\n```\n\nMore."


def test_literal_block_marker_and_lists():
    ext = _module("griffe_rst")
    assert ext.markdown(None, "alike::\n\n    code") == "alike:\n\n    code"
    assert ext.markdown(None, "Items:\n- a\n- b") == "Items:\n\n- a\n- b"
    assert ext.markdown(None, "- a\n  b\n- c") == "- a\n  b\n- c"  # a list stays one list


def test_hook_escapes_adjacent_citations_only():
    hook = _module("hooks")
    assert hook.on_page_markdown("| [AH14] [MN 2] |") == "| [AH14] \\[MN 2] |"
    assert hook.on_page_markdown("[38.901] [MN 5]") == "[38.901] \\[MN 5]"
    link = "see [MN 3](#point-3), [AH14] [MN 3](#point-3) and [a] [b]"
    assert hook.on_page_markdown(link) == link
