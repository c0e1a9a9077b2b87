"""pyproject.toml: the licence in the SPDX form setuptools will keep building."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def test_license_is_an_spdx_expression_with_a_setuptools_that_reads_it():
    """The `license = { text = ... }` table stops building after 2027-02-18; the SPDX
    string needs setuptools >= 77 (PEP 639)."""
    data = tomllib.loads(PYPROJECT.read_text())
    assert data["project"]["license"] == "MIT"
    (req,) = [r for r in data["build-system"]["requires"] if r.startswith("setuptools")]
    match = re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", req.replace(" ", ""))
    assert match and int(match.group(1)) >= 77, req
    assert not any(c.startswith("License ::") for c in data["project"].get("classifiers", []))
