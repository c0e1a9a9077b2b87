"""`_require.require`: a missing dependency skips on a user's machine and fails in CI."""

import pytest
from _require import in_ci, require, require_import


@pytest.mark.parametrize("ci", ["true", "1", "yes"])
def test_missing_dependency_fails_in_ci(ci, monkeypatch):
    monkeypatch.setenv("CI", ci)
    assert in_ci()
    with pytest.raises(pytest.fail.Exception, match="needs Xvfb.*CI is set"):
        require(False, "needs Xvfb")
    with pytest.raises(pytest.fail.Exception, match="no_such_module_xyz"):
        require_import("no_such_module_xyz", "needs it")


@pytest.mark.parametrize("ci", [None, "", "0", "false"])
def test_missing_dependency_skips_elsewhere(ci, monkeypatch):
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    assert not in_ci()
    with pytest.raises(pytest.skip.Exception, match="needs Xvfb"):
        require(False, "needs Xvfb")


def test_present_dependency_passes_through(monkeypatch, require):
    monkeypatch.setenv("CI", "true")
    assert require(True, "never shown") is None
    assert require_import("json", "stdlib").dumps([1]) == "[1]"
