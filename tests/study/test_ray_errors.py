"""How the Ray backend's driver reports a cell's failed task: Ray's own RayTaskError,
carrying the worker's exception, becomes one line as on the local backend."""

from __future__ import annotations

import errno

from mixreplay.study.backends.ray_cluster import task_failure
from mixreplay.study.run_folder import StudyError


def _task_error(cause: BaseException):
    from ray.exceptions import RayTaskError

    trace = f"Traceback (most recent call last):\n  ...\n{type(cause).__name__}: {cause}"
    return RayTaskError("_run_cell_task", trace, cause)


def test_a_full_disk_on_the_worker_is_the_same_oserror_naming_its_file():
    path = "/scratch/cells/p1.0000_s0/train_state.msgpack"
    err = task_failure(_task_error(OSError(errno.ENOSPC, "No space left on device", path)),
                       "p1.0000_s0")
    assert type(err) is OSError and err.errno == errno.ENOSPC and err.filename == path
    assert "Traceback" not in str(err) and "CellJob" not in str(err)


def test_a_refusal_is_its_message_and_anything_else_keeps_the_traceback():
    err = task_failure(_task_error(StudyError("--demos x: no such dataset")), "p0.0000_s0")
    assert isinstance(err, StudyError) and str(err) == "--demos x: no such dataset"
    err = task_failure(_task_error(ZeroDivisionError("boom")), "p0.0000_s0")
    assert isinstance(err, StudyError)
    assert str(err).startswith("cell p0.0000_s0 failed on Ray: ") and "boom" in str(err)
