"""Mutation score per module from mutmut's saved results (`make mutation` prints it).

Score = killed / (killed + survived + no tests), over the mutants the run checked
(mutants outside `make mutation`'s selection are "not checked" and left out). A
timeout or a crash of the mutated code counts as killed; the survivors are listed.
"""

from __future__ import annotations

import fnmatch
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

KILLED = {"killed", "timeout", "segfault", "suspicious"}


def main(patterns: list[str]) -> int:
    """Print the scores of the mutants matching `patterns` (mutmut name globs; all if none)."""
    mutmut = Path(sys.executable).with_name("mutmut")
    out = subprocess.run([str(mutmut), "results", "--all", "true"], capture_output=True,
                         text=True, check=True).stdout
    by_module: dict[str, Counter] = defaultdict(Counter)
    survivors: dict[str, list[str]] = defaultdict(list)
    for line in out.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if not sep or "__mutmut_" not in name or status == "not checked":
            continue
        if patterns and not any(fnmatch.fnmatch(name, p) for p in patterns):
            continue
        module = name.split(".x_")[0].split(".xǁ")[0]
        state = "killed" if status in KILLED else status
        by_module[module][state] += 1
        if state != "killed":
            survivors[module].append(f"{name.rpartition('.')[2]} ({status})")
    print(f"{'module':40} {'killed':>7} {'survived':>8} {'no tests':>8} {'score':>6}")
    for module, c in sorted(by_module.items()):
        total = c["killed"] + c["survived"] + c["no tests"]
        print(f"{module:40} {c['killed']:7d} {c['survived']:8d} {c['no tests']:8d} "
              f"{100 * c['killed'] / max(total, 1):5.1f}%")
    for module, names in sorted(survivors.items()):
        print(f"\n{module}: {len(names)} not killed\n  " + "\n  ".join(names))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
