"""The `mixreplay` command as a subprocess that a real SIGINT interrupts.

A process started in the background by a non-interactive shell (as a CI runner may
start the test suite) inherits SIGINT as *ignored*, and Python then keeps it ignored:
Ctrl-C tests would hang. `interruptible_cli` restores Python's own SIGINT handler in
the child before the CLI runs, so the test exercises exactly what a user's Ctrl-C does.
"""

from __future__ import annotations

import sys

_BOOT = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
         "sys.argv[0] = 'mixreplay'; runpy.run_module('mixreplay.cli', run_name='__main__')")


def interruptible_cli(*args: str) -> list[str]:
    """argv running `python -m mixreplay.cli ARGS` with SIGINT delivered as Ctrl-C."""
    return [sys.executable, "-c", _BOOT, *args]
