"""The dataclass -> argparse builder: readable errors for wrong option values."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from mixreplay.options import add_arguments, cli_overrides


@dataclass(frozen=True)
class Opts:
    """Options for the test."""

    hidden: tuple[float, ...] = (64.0, 64.0)
    """Layer widths."""
    steps: int = 3
    """Steps."""
    lr: float = 0.01
    """Learning rate."""


def _parse(argv):
    parser = argparse.ArgumentParser(prog="t")
    add_arguments(parser, Opts)
    return parser.parse_args(argv)


@pytest.mark.parametrize("argv, expected", [
    (["--hidden", "64,x"], "argument --hidden: expected comma-separated numbers such as 64,64, "
                           "got '64,x'"),
    (["--steps", "1.5"], "argument --steps: expected an integer, got '1.5'"),
    (["--lr", "fast"], "argument --lr: expected a number, got 'fast'"),
])
def test_bad_values_name_the_option_and_the_allowed_form(capsys, argv, expected):
    with pytest.raises(SystemExit) as exc:
        _parse(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert expected in err and "_parse" not in err and "invalid" not in err


def test_good_values_still_parse():
    ns = _parse(["--hidden", "32,16", "--steps", "7", "--lr", "1e-3"])
    assert cli_overrides(ns, Opts) == {"hidden": (32.0, 16.0), "steps": 7, "lr": 1e-3}
