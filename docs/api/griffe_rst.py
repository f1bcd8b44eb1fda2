"""Griffe extension of the API reference (mkdocs.yml): the packages' reST-flavoured docstrings
rendered as Markdown, without editing them.

The source docstrings are plain text with reST touches that Markdown does not know:

* Sphinx roles (``:class:`~mapopt.config.ScenarioConfig```) become code spans, linked to the
  object's entry when it has one (an optional cross-reference: a target with no page of its own,
  such as a kernel outside ``__all__``, stays plain code instead of failing the strict build);
* doctest blocks (``>>>`` lines and their output) become fenced ``pycon`` code;
* a paragraph ending in ``::`` ends in ``:`` (the indented block after it is Markdown code
  already);
* a bullet list right after a paragraph line gets the blank line Markdown needs to see a list.
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|obj|exc):`(~?)([^`<>]+?)`")
_BULLET = re.compile(r"^\s*(?:[-*+]|\d+[.)])\s+\S")


# canonical path -> the path a package exports it under (its page's entry): a class defined in
# mapopt.config is rendered as mapopt.ScenarioConfig on the mapopt page
_EXPORTED: dict[str, str] = {}


def _exports(pkg: griffe.Module) -> None:
    for name in pkg.exports or ():
        member = pkg.members.get(name) if isinstance(name, str) else None
        if member is not None and member.is_alias:
            _EXPORTED.setdefault(member.target_path, f"{pkg.path}.{name}")


def _resolve(obj: griffe.Object, target: str) -> str | None:
    """The canonical path of ``target`` as seen from ``obj`` (absolute, relative to its package
    with a leading dot, or a name in one of its enclosing scopes), None if it is not found."""
    collection = obj.modules_collection
    candidates = []
    if target.startswith("."):
        package = obj.package.path
        candidates.append(package + target)
    else:
        candidates.append(target)
        scope: griffe.Object | None = obj
        while scope is not None:
            candidates.append(f"{scope.path}.{target}")
            scope = scope.parent
    for path in candidates:
        try:
            found = collection.get_member(path)
            path = found.target_path if found.is_alias else found.path
            return _EXPORTED.get(path, path)
        except Exception:  # noqa: BLE001 (any lookup failure: not resolvable, stays plain code)
            continue
    return None


def _role(obj: griffe.Object, match: re.Match[str]) -> str:
    tilde, target = match.groups()
    target = target.strip()
    shown = target.lstrip(".").rsplit(".", 1)[-1] if tilde else target.lstrip(".")
    path = _resolve(obj, target.rstrip("()"))
    if path is None and "." in target.strip("."):
        path = target.strip(".").rstrip("()")  # another package's name, not loaded yet
    code = f"<code>{html.escape(shown)}</code>"
    if path is None:
        return code
    # autorefs' optional reference: linked when the target has an entry, plain code otherwise
    return f'<autoref identifier="{html.escape(path)}" optional>{code}</autoref>'


def markdown(obj: griffe.Object, text: str) -> str:
    """``text`` (a docstring of ``obj``) with the reST constructs above made Markdown."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith(">>>"):
            indent = line[: len(line) - len(line.lstrip())]
            out.append(f"{indent}```pycon")
            while i < len(lines) and lines[i].strip():
                out.append(lines[i])
                i += 1
            out.append(f"{indent}```")
            continue
        if _BULLET.match(line) and out and out[-1].strip() and not _BULLET.match(out[-1]):
            if not out[-1].startswith((" ", "\t")):  # a paragraph line, not a list continuation
                out.append("")
        if line.rstrip().endswith("::"):
            line = line.rstrip()[:-1]
            line = line.rstrip(":") if line.strip() == ":" else line
        out.append(_ROLE.sub(lambda m: _role(obj, m), line))
        i += 1
    return "\n".join(out)


def _walk(obj: griffe.Object, seen: set[str]) -> None:
    if obj.path in seen:
        return
    seen.add(obj.path)
    if obj.docstring is not None:
        obj.docstring.value = markdown(obj, obj.docstring.value)
    for member in obj.members.values():
        if not member.is_alias:
            _walk(member, seen)  # type: ignore[arg-type]


class ReSTDocstrings(griffe.Extension):
    """Rewrites every docstring of a loaded package once, when all of it is loaded (so that
    roles resolve across its modules)."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        _exports(pkg)
        _walk(pkg, set())
