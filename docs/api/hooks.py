"""MkDocs hook of the API reference (mkdocs.yml): the pages of ``docs/`` as they are.

The site's home page is ``docs/api/home.md``, served as the site's ``index.md`` (a page
generated at build time: ``docs/`` holds no ``index.md`` of its own).

``docs/model.md`` cites sources as ``[AH14] [MN 2]`` and ``[38.901] [MN 5]``; Markdown reads
two bracketed labels separated by a space as a reference link, which mkdocs-autorefs then
reports as a missing cross-reference (an error under ``--strict``). The second label is
escaped so that it stays the text it is.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

# a label such as AH14, 38.901 or MN 5, then a space and a label of the MN n kind
_LABEL = r"[A-Z0-9][A-Za-z0-9.]*(?: \d+[a-z]?)?"
_CITATION_PAIR = re.compile(rf"(\[{_LABEL}\]) \[(?={_LABEL}\](?!\())")


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """``markdown`` with the second of two adjacent citation labels escaped."""
    return _CITATION_PAIR.sub(r"\1 \\[", markdown)


def on_files(files: Files, config: Any, **kwargs: Any) -> Files:
    """``files`` with the home page added as ``index.md``."""
    home = Path(__file__).with_name("home.md")
    files.append(File.generated(config, "index.md", abs_src_path=str(home)))
    return files
