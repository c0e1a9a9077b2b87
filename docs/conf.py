"""Sphinx configuration of the mixreplay documentation (MyST Markdown pages, furo theme).

Build with `make docs` (warnings are errors); `tests/test_docs.py` runs the same build.
Everything builds offline: no intersphinx, no remote images or scripts.
"""

from __future__ import annotations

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


def setup(app):
    app.connect("source-read", _results_index)
