"""Test-wide settings: one XLA thread, a persistent compile cache, headless SDL; the
`require` fixture (skip on a user's machine, fail in CI: see `_require.py`)."""

import os
from pathlib import Path

import pytest

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".jax_cache")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def require():
    """`_require.require` as a fixture: skip on a user's machine, fail in CI (see _require)."""
    from _require import require as _require

    return _require


# `make test` runs the suite on every core (pytest-xdist: `-n auto --dist loadgroup`, see
# the Makefile). Each test file is one work unit, so a module-scoped fixture is built once,
# unless the file names a group of its own (`pytestmark = pytest.mark.xdist_group(...)`:
# the Ray tests share one, as they start and stop Ray on this machine). Units are handed out
# in collection order, so the slowest (measured in CI) come first: a long one started last
# would keep one core busy after the other has finished.
SLOWEST_FIRST = (  # each unit's seconds in a run of the suite on 2 workers
    "study/test_clean_env.py",  # with test_ray_backend.py: one unit, ~235 s
    "study/test_ray_backend.py",
    "test_examples.py",  # ~75 s: studies and training runs in fresh processes
    "study/test_train_mixing.py",  # ~70 s
    "study/test_study.py",  # ~65 s
    "study/test_task_study.py",
    "study/test_mixing_axis.py",
    "study/test_workers.py",
    "test_wheel.py",  # the installed wheel: a study in a fresh process
    "study/test_study_variants.py",
    "demos/web/test_web_serve.py",
    "demos/web/test_web_two_servers.py",
    "test_docs.py",
    "study/test_cell.py",
    "demos/test_expert.py",
    "study/test_explore_cli.py",
    "study/test_host_training_loop.py",
    "study/test_interrupt.py",
    "tasks/test_gymnax_tasks.py",
    "demos/test_humanlike.py",
    "demos/web/test_web_browser.py",
    "study/test_train.py",
    "demos/test_recorder_window.py",
    "agent/test_ddpg_update.py",
    "env/test_physics_planner.py",
)


def pytest_collection_modifyitems(config, items):
    if "PYTEST_XDIST_WORKER" not in os.environ:  # not distributed: file order, no groups
        return
    tests = Path(__file__).resolve().parent

    def unit(item) -> str:
        return Path(item.path).resolve().relative_to(tests).as_posix()

    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(unit(item)))
    items.sort(key=lambda item: rank.get(unit(item), len(rank)))  # stable: file order kept
