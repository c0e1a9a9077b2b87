"""Pinned worker processes: order, pinning, one XLA thread, messages, errors."""

import os

import pytest

from mixreplay.study.backends.pinned_workers import WorkerError, available_cores, map_pinned


def probe(item, report):
    """A job: report progress, return where and how it ran."""
    report({"item": item, "stage": "start"})
    if item == "boom":
        raise RuntimeError("job failed on purpose")
    return {
        "item": item,
        "pid": os.getpid(),
        "affinity": sorted(os.sched_getaffinity(0)),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def test_results_in_order_pinned_one_thread_with_messages():
    items = [3, 1, 4, 1, 5]
    messages = []
    out = map_pinned(probe, items, on_message=lambda i, m: messages.append((i, m)))
    assert [r["item"] for r in out] == items
    cores = available_cores()
    for r in out:
        assert len(r["affinity"]) == 1 and r["affinity"][0] in cores
        assert "intra_op_parallelism_threads=1" in r["xla_flags"]
        assert "--xla_cpu_multi_thread_eigen=false" in r["xla_flags"]
        assert r["pid"] != os.getpid()
    # each worker process sits on its own core
    core_of = {r["pid"]: r["affinity"][0] for r in out}
    assert len(set(core_of.values())) == len(core_of) <= len(cores)
    assert sorted(i for i, _ in messages) == list(range(len(items)))
    assert all(m["stage"] == "start" and m["item"] == items[i] for i, m in messages)


def test_error_names_the_item_and_lambdas_are_refused():
    with pytest.raises(WorkerError, match=r"(?s)item .boom.*job failed on purpose"):
        map_pinned(probe, ["ok", "boom"], workers=1)
    with pytest.raises(ValueError, match="module-level"):
        map_pinned(lambda item, report: item, [1])
    assert map_pinned(probe, []) == []


def wait_for_file(path, report):
    """A job: say it runs, then hold on until `path` exists."""
    import time

    report({"running": True})
    while not os.path.exists(path):
        time.sleep(0.01)
    return path


def test_workers_hold_the_locks_of_their_parent_until_they_end(tmp_path):
    import fcntl
    import threading

    from mixreplay.fileio import hold_lock

    def free() -> bool:
        with open(tmp_path / ".lock", "a") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            return True

    lock = hold_lock(tmp_path / ".lock", "held", error=RuntimeError)
    go = tmp_path / "go"
    running = threading.Event()
    done = threading.Thread(target=map_pinned, args=(wait_for_file, [str(go)]),
                            kwargs={"on_message": lambda i, m: running.set()})
    done.start()
    assert running.wait(timeout=120)
    lock.close()  # the worker, started while it was held, still holds it
    assert not free()
    go.touch()
    done.join(timeout=120)
    assert free()
