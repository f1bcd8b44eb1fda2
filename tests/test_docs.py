"""The project's documents: every relative link resolves, and no machine's absolute path."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([ROOT / "README.md", *ROOT.glob("docs/*.md"), *ROOT.glob("*/README.md")])
LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc: Path):
    targets = [t for t in LINK.findall(doc.read_text()) if not re.match(r"[a-z]+:|#", t)]
    missing = [t for t in targets if not (doc.parent / t.split("#")[0]).exists()]
    assert not missing, f"{doc.name} links to missing files: {missing}"


def test_results_document_is_a_full_run():
    text = (ROOT / "docs" / "results.md").read_text()
    assert "Quick mode" not in text
    assert "Not produced yet" not in text
    for figure in ("fig3_learning", "fig4_sum_rate_static_moving", "fig5_sum_rate_long"):
        assert f"figures/{figure}.png" in text


def test_no_absolute_paths_in_tracked_text():
    try:
        files = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    pattern = re.compile(r"(?<![\w.])/(?:home|Users|work|tmp|root)/\w")
    hits = []
    for name in files:
        path = ROOT / name
        if path.suffix not in {".py", ".md", ".toml", ".ipynb", ".csv", ".json", ".txt", ""}:
            continue
        if not path.is_file():
            continue
        text = path.read_text(errors="ignore")
        hits += [f"{name}: {m.group(0)}" for m in pattern.finditer(text)]
    assert not hits, hits[:5]


FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def fenced_blocks(text: str, language: str) -> list[str]:
    """The bodies of the ```language blocks of a markdown text, in order."""
    return [body for lang, body in FENCE.findall(text) if lang == language]


def test_fenced_blocks_are_found():
    text = "a\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = 2\n```\n"
    assert fenced_blocks(text, "python") == ["x = 1\n", "y = 2\n"]
    assert fenced_blocks(text, "bash") == ["ls\n"]


README_SNIPPETS = fenced_blocks((ROOT / "README.md").read_text(), "python")


def test_the_readme_has_python_snippets():
    assert len(README_SNIPPETS) >= 3


@pytest.mark.parametrize("index", range(len(README_SNIPPETS)))
def test_readme_python_snippet_runs_alone(index, tmp_path):
    """Each snippet in a fresh interpreter (its own imports only), run outside the checkout."""
    import os
    import sys

    env = {**os.environ, "MPLBACKEND": "Agg"}
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if "PYTHONPATH" in env else "")
    proc = subprocess.run(
        [sys.executable, "-c", README_SNIPPETS[index]],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"README snippet {index + 1}:\n{proc.stderr[-2000:]}"


def test_readme_commands_have_no_placeholders():
    for block in fenced_blocks((ROOT / "README.md").read_text(), "bash"):
        for line in block.splitlines():
            command = line.split("#", 1)[0]
            assert "..." not in command and "<" not in command, line


# -- every documented command still parses ------------------------------------------------

INLINE_COMMAND = re.compile(r"`(mapopt [^`]+)`")
PLACEHOLDER = re.compile(r"^(?:[A-Z][A-Z0-9_]*|\.\.\.|<.*>)$")  # DIR, CKPT, M, K, ...


def documented_commands(text: str) -> list[str]:
    """Every ``mapopt ...`` command of a markdown text: in inline code and in ```bash blocks
    (one per command of a line joined by && or ;), whitespace and line breaks normalised."""
    found = [" ".join(m.split()) for m in INLINE_COMMAND.findall(text)]
    for body in fenced_blocks(text, "bash"):
        for line in body.replace("\\\n", "").splitlines():  # bash's line continuation
            for part in re.split(r"&&|;", line.split(" #", 1)[0]):
                if part.strip().startswith("mapopt "):
                    found.append(" ".join(part.split()))
    return list(dict.fromkeys(found))


def test_documented_commands_are_found():
    text = "run `mapopt compare --runs 2` or\n```bash\npip install . && mapopt simulate  # go\n"
    text += "```\n"
    assert documented_commands(text) == ["mapopt compare --runs 2", "mapopt simulate"]


DOCUMENTED = sorted({c for doc in DOCS for c in documented_commands(doc.read_text())})


def test_the_docs_name_commands():
    assert len(DOCUMENTED) >= 40


@pytest.mark.parametrize("command", DOCUMENTED)
def test_documented_command_parses(command):
    """Each command the docs name is accepted by today's parser (a command with a placeholder,
    e.g. ``--maps M``, is checked for its flags only); its policy list, when given, parses."""
    import shlex

    from evaluation.cli import build_parser
    from evaluation.policies import parse_policies

    argv = shlex.split(command)[1:]
    placeholders = [a for a in argv if PLACEHOLDER.match(a) or "[" in a]
    # prose names a command or one of its flags alone ("`mapopt snapshot`", "`--mobility`")
    fragment = len(argv) <= 2 and all(a.startswith("--") for a in argv[1:])
    parser = build_parser()
    if placeholders or fragment:
        flags = [a.split("=", 1)[0] for a in argv[1:] if a.startswith("--")]
        sub = parser._subparsers._group_actions[0].choices[argv[0]]  # noqa: SLF001
        known = {s for action in sub._actions for s in action.option_strings}  # noqa: SLF001
        assert set(flags) <= known, sorted(set(flags) - known)
        return
    args = parser.parse_args(argv)
    if getattr(args, "policies", None):
        parse_policies(args.policies)
