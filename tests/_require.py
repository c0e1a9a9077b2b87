"""`require`: skip a test on a user's machine, fail it in CI, when a dependency is missing.

A test that needs something outside the Python venv (Xvfb, a Ray install, a browser, a
database server) calls `require(condition, reason)`. On a user's machine a missing
dependency skips the test (pytest runs with `-rs`, so the reason is printed); when the
`CI` environment variable is set (CI sets CI=true) it fails instead, so a green CI
cannot hide a missing install step. Usable at module level, in a test or in a fixture:

    from _require import require, require_import
    require(shutil.which("Xvfb") is not None, "needs the Xvfb binary")
    ray = require_import("ray", "needs Ray (pip install -e '.[ray]')")

(`tests/` is on sys.path because `tests/conftest.py` lives there.)
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

import pytest

_FALSE = ("", "0", "false", "no", "off")


def in_ci() -> bool:
    """True if the `CI` environment variable is set to anything but a false value."""
    return os.environ.get("CI", "").strip().lower() not in _FALSE


def require(condition: object, reason: str) -> None:
    """Return if `condition` is true; otherwise skip (user's machine) or fail (CI)."""
    if condition:
        return
    if in_ci():
        pytest.fail(f"{reason} [CI is set: a missing dependency fails instead of skipping]",
                    pytrace=False)
    pytest.skip(reason, allow_module_level=True)


def require_import(name: str, reason: str) -> ModuleType:
    """The imported module `name`, or `require`'s skip / fail if it cannot be imported."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        require(False, f"{reason} ({e})")
        raise  # unreachable: require raised
