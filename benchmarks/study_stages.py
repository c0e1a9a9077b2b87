"""Wall clock and CPU time of a whole study, stage by stage (a preset into a fresh folder).

Runs `mixreplay study --preset P` in-process (`study.runner.run_study`) into a new
run folder and times every stage: self-exploration, the scripted demonstrations,
the evaluation layouts (hard-disk oracle and physics planner), the mixing, the
cells (in the backend's worker processes: their CPU time is the children's), the
report. With two or more cores the demonstrations and layouts run in the study's
second process during the self-exploration (`study.setup_process`): "side-wait" is
how long the study then waited for it (wall) and all that process's CPU time.
CPU time is user + system of this process and of its finished children
(`resource.getrusage`), so on a machine shared with other jobs it says what the
study cost where the wall clock says what it got. The load average before and
after is printed with it.

Also counts, in every process of the study, how long XLA compiled (wall seconds,
loading from the cache included) and how many compilations hit the persistent
compilation cache or wrote to it (jax's monitoring events; a `sitecustomize` on
PYTHONPATH makes the spawned processes report them through `MIXREPLAY_COMPILE_LOG`).

    python benchmarks/study_stages.py --preset quick [--out DIR] [--cache DIR|none]

Last line: one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

_SITECUSTOMIZE = """
import atexit, json, os, time
_dir = os.environ.get("MIXREPLAY_COMPILE_LOG")
if _dir:
    from jax import monitoring
    _stats = {"compile_seconds": 0.0, "trace_seconds": 0.0, "lower_seconds": 0.0,
              "compiles": 0, "cache_hits": 0, "cache_misses": 0, "cache_requests": 0}
    _dur = {"/jax/core/compile/backend_compile_duration": ("compile_seconds", "compiles"),
            "/jax/core/compile/jaxpr_trace_duration": ("trace_seconds", None),
            "/jax/core/compile/jaxpr_to_mlir_module_duration": ("lower_seconds", None)}
    _ev = {"/jax/compilation_cache/cache_hits": "cache_hits",
           "/jax/compilation_cache/cache_misses": "cache_misses",
           "/jax/compilation_cache/compile_requests_use_cache": "cache_requests"}

    def _on_duration(event, seconds, **kw):
        if event in _dur:
            total, count = _dur[event]
            _stats[total] += seconds
            if count:
                _stats[count] += 1

    def _on_event(event, **kw):
        if event in _ev:
            _stats[_ev[event]] += 1

    monitoring.register_event_duration_secs_listener(_on_duration)
    monitoring.register_event_listener(_on_event)

    def _dump():
        path = os.path.join(_dir, f"{os.getpid()}-{time.time_ns()}.json")
        with open(path, "w") as f:
            json.dump(_stats, f)

    atexit.register(_dump)
"""
"""Imported first by every Python process of the run (PYTHONPATH): counts compilations."""


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--out", default=None, help="run folder (default: a new temporary one)")
    ap.add_argument("--cache", default=None,
                    help="JAX_COMPILATION_CACHE_DIR for the run ('none': no persistent "
                         "cache; default: the environment's, else a new empty folder)")
    ap.add_argument("--reuse-changed", action="store_true",
                    help="resume a run folder made by other code (e.g. its set-up)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="StudyConfig override (repeatable), e.g. --set seeds=1")
    args = ap.parse_args(argv)

    if args.cache == "none":
        os.environ["JAX_COMPILATION_CACHE_DIR"] = ""  # empty: no cache (pinned_workers)
    elif args.cache:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = args.cache
    elif "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jax-cache-")
    log_dir = Path(tempfile.mkdtemp(prefix="compile-log-"))
    os.environ["MIXREPLAY_COMPILE_LOG"] = str(log_dir)
    site = Path(tempfile.mkdtemp(prefix="compile-hook-"))
    (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(site), *filter(None, [os.environ.get("PYTHONPATH")])])
    hook: dict = {}
    exec(compile(_SITECUSTOMIZE, "sitecustomize", "exec"), hook)  # this process too

    from rich.console import Console

    from mixreplay.study import runner
    from mixreplay.study.config import load_study_config

    overrides = {}
    for item in args.set:
        k, _, v = item.partition("=")
        overrides[k] = json.loads(v) if v[:1] in "[{0123456789-tf" else v
    cfg = load_study_config(args.preset, None, overrides)
    out = Path(args.out or tempfile.mkdtemp(prefix=f"study-{args.preset}-"))
    stages: dict[str, dict[str, float]] = {}

    def timed(name, fn):
        def wrapper(*a, **kw):
            t, c, comp = time.perf_counter(), _cpu(), dict(hook["_stats"])
            try:
                return fn(*a, **kw)
            finally:
                s = stages.setdefault(name, {"wall": 0.0, "cpu": 0.0})
                s["wall"] += time.perf_counter() - t
                s["cpu"] += _cpu() - c
                for k in ("compile_seconds", "trace_seconds", "lower_seconds", "compiles"):
                    # this process only (the cells' workers are counted under "compile")
                    s[f"main_{k}"] = s.get(f"main_{k}", 0) + hook["_stats"][k] - comp[k]
        return wrapper

    for name in ("stage_exploration", "stage_demos", "stage_eval_layouts", "stage_mixing",
                 "run_cells"):
        setattr(runner, name, timed(name.removeprefix("stage_"), getattr(runner, name)))
    import mixreplay.study.report as report
    import mixreplay.study.report.writing as report_writing
    try:
        import mixreplay.study.setup_process as side_stages
    except ImportError:  # code before the side stages
        pass
    else:
        side_stages.SideStages.wait = timed("side-wait", side_stages.SideStages.wait)

    # the runner's import (the package) and write_variants_report's calls (writing)
    report.write_report = report_writing.write_report = timed("report",
                                                              report_writing.write_report)
    load0 = _load()
    t0, c0 = time.perf_counter(), _cpu()
    runner.run_study(cfg, out, console=Console(stderr=True), show_progress=False,
                     reuse_changed=args.reuse_changed)
    total = {"wall": time.perf_counter() - t0, "cpu": _cpu() - c0}
    import atexit

    atexit.unregister(hook["_dump"])
    hook["_dump"]()  # this process's counts (the workers' were written at their exit)
    compile_stats: dict[str, float] = {"processes": 0}
    for f in sorted(log_dir.glob("*.json")):
        compile_stats["processes"] += 1
        for k, v in json.loads(f.read_text()).items():
            compile_stats[k] = compile_stats.get(k, 0) + v
    res = {"preset": args.preset, "out": str(out), "cache": os.environ.get(
        "JAX_COMPILATION_CACHE_DIR"), "load_before": load0, "load_after": _load(),
        "total": total, "stages": stages, "compile": compile_stats}
    for name, s in {**stages, "total": total}.items():
        print(f"{name:14s} wall {s['wall']:7.1f} s   CPU {s['cpu']:7.1f} s   compiling in "
              f"this process {s.get('main_compile_seconds', 0):6.1f} s "
              f"({s.get('main_compiles', 0)} compilations)", file=sys.stderr)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
