"""The documentation site builds with every warning an error.

A broken link or cross-reference, a page missing from the toctree, an image that is not
there or an API page naming a module or function that does not exist makes Sphinx warn,
and `-W` turns the warning into a failed build, so `make test` catches them. The build
runs as `make docs` does, into a temporary folder, in a subprocess (autodoc imports the
package, and a fresh process keeps this one's imports out of it).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_docs_build_without_warnings(tmp_path: Path) -> None:
    missing = [m for m in ("sphinx", "myst_parser", "furo") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.fail(f"the documentation build needs {', '.join(missing)}: "
                    "pip install -e '.[docs]' (make installs it)", pytrace=False)
    out = tmp_path / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(DOCS), str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, (
        f"sphinx-build failed (exit {proc.returncode}); its warnings:\n{proc.stderr}{proc.stdout}"
    )
    for page in ("index", "specification", "environment", "api/index", "results/index"):
        assert (out / f"{page}.html").is_file(), f"{page}.html was not built"
    spec = (out / "specification.html").read_text(encoding="utf-8")
    assert 'id="spec-2"' in spec, "docs/specification.md §2 lost its anchor"
