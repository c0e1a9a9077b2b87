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


ROOT = PYPROJECT.parent


def test_license_file_is_the_mit_licence():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 mixreplay contributors" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND' in text


def test_citation_names_the_software_and_the_paper_it_reproduces():
    """CITATION.cff (CFF 1.2.0): the keys a citation needs and the paper under references."""
    text = (ROOT / "CITATION.cff").read_text()
    top = dict(re.findall(r"^([a-z-]+):[ ]?(.*)$", text, re.M))
    assert top["cff-version"] == "1.2.0" and top["type"] == "software"
    assert {"message", "title", "authors", "license", "references"} <= set(top)
    assert top["license"] == tomllib.loads(PYPROJECT.read_text())["project"]["license"]
    refs = text.split("\nreferences:\n", 1)[1]
    assert "Mixing Human Demonstrations with Self-Exploration in Experience Replay" in refs
    assert "family-names: Klein" in refs and "family-names: Cosgun" in refs
    assert "year: 2021" in refs and "arXiv:2107.06840" in refs
