"""The report of a study (split into one module per job in the next commit)."""

from mixreplay.study.report.writing import *  # noqa: F403
from mixreplay.study.report.writing import add_arguments, run  # noqa: F401
