"""The one base class of every error the project raises on purpose.

Each error names the file, field or option at fault and what to do; the CLI prints
the message and exits non-zero for any `MixreplayError`, and lets anything else (a
bug) raise with its traceback.
"""

from __future__ import annotations


class MixreplayError(Exception):
    """Bad input or a state the project refuses; the message says why and what to do."""
