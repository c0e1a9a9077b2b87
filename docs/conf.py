"""Sphinx configuration of the mixreplay documentation (MyST Markdown pages, furo theme).

Build with `make docs` (warnings are errors); `tests/test_docs.py` runs the same build.
Everything builds offline: no intersphinx, no remote images or scripts.
"""

from __future__ import annotations

import re
from importlib.metadata import version as _version
from pathlib import Path

project = "mixreplay"
author = "mixreplay contributors"
copyright = "mixreplay contributors"
release = _version("mixreplay")
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
]

source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

# `x` in a docstring is code, as in the Markdown pages.
default_role = "code"

# MyST: ```{directive} fences, $math$, definition lists; heading anchors for `page.md#anchor`.
myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]
myst_heading_anchors = 3

# API pages: members in source order, signatures with their type hints.
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = True

html_theme = "furo"
html_title = f"mixreplay {release}"
html_static_path = []


# docs/results/ holds generated pages only; before any is generated its index says so
# instead of a toctree whose glob matches nothing (Sphinx warns on an empty glob).
_RESULTS = Path(__file__).parent / "results"
_RESULTS_TOCTREE = ("<!-- results:toctree -->", "<!-- /results:toctree -->")


def _results_index(app, docname, source):
    if docname != "results/index":
        return
    if any(p.name != "index.md" for p in _RESULTS.glob("*.md")):
        return
    start, end = (source[0].index(m) for m in _RESULTS_TOCTREE)
    source[0] = source[0][:start] + "No results page has been generated yet.\n" + source[0][end:]


# The docstrings are written in the Markdown the pages use: `code`, ```python fences,
# "## Heading" lines, an indented block after a line ending in ":" (a file layout, an
# example) and |x| for absolute values. Turned into their reStructuredText forms here
# (fence -> code-block, heading -> rubric, "text:" + indented block -> literal block,
# |x| escaped), so a docstring reads the same in the source, in help() and on the page.
_FENCE = re.compile(r"^(\s*)```(\w*)\s*$")
_HEADING = re.compile(r"^(\s*)#{1,6} (.+)$")
_BARS = re.compile(r"\|([^|`\s][^|`]*)\|")


def _indent(line):
    return len(line) - len(line.lstrip())


def _escape_bars(line):
    parts = line.split("`")
    parts[::2] = [_BARS.sub(r"\\|\1\\|", p) for p in parts[::2]]
    return "`".join(parts)


def _markdown_docstring(app, what, name, obj, options, lines):
    out, fence = [], None
    for i, line in enumerate(lines):
        m = _FENCE.match(line)
        if m and fence is None:
            fence = m.group(1)
            out += ["", f"{fence}.. code-block:: {m.group(2) or 'text'}", ""]
            continue
        if m and fence is not None and m.group(1) == fence:
            fence = None
            out.append("")
            continue
        if fence is not None:
            out.append(f"{fence}   {line[len(fence):]}" if line.strip() else "")
            continue
        m = _HEADING.match(line)
        if m:
            out += ["", f"{m.group(1)}.. rubric:: {m.group(2)}", ""]
            continue
        line = _escape_bars(line)
        text = line.rstrip()
        nxt = next((x for x in lines[i + 1:] if x.strip()), None)
        if (text.endswith(":") and not text.endswith("::") and nxt is not None
                and _indent(nxt) > _indent(line) and not line.lstrip().startswith(("*", "-", ":"))):
            out += [text + ":", ""]
            continue
        out.append(line)
    lines[:] = out


def setup(app):
    app.connect("source-read", _results_index)
    app.connect("autodoc-process-docstring", _markdown_docstring)
