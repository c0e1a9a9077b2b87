"""fileio: checks of an output folder before the work, and failed writes naming the file."""

from __future__ import annotations

import errno
import os
import resource

import pytest

from mixreplay.fileio import atomic_write_bytes, check_dir_writable, os_error_line


def test_check_dir_writable_names_the_path_at_fault_and_creates_nothing(tmp_path):
    assert check_dir_writable(tmp_path) == tmp_path
    assert check_dir_writable(tmp_path / "a" / "b") == tmp_path  # would be created there
    assert list(tmp_path.iterdir()) == []
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for target in (blocker, blocker / "sub" / "deeper"):
        with pytest.raises(NotADirectoryError) as info:
            check_dir_writable(target)
        assert os_error_line(info.value) == f"{blocker}: exists and is not a directory"
    assert blocker.read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_check_dir_writable_refuses_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(PermissionError) as info:
            check_dir_writable(ro / "out")
    finally:
        ro.chmod(0o755)
    assert os_error_line(info.value).startswith(f"{ro}: Permission denied")


def test_a_write_past_the_file_size_limit_names_the_target(tmp_path):
    """`ulimit -f`: the write fails with EFBIG and no file name; the error names it."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    target = tmp_path / "result.json"
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))
    try:
        with pytest.raises(OSError) as info:
            atomic_write_bytes(target, b"x" * 100_000)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert info.value.errno == errno.EFBIG
    assert os_error_line(info.value) == f"{target}: File too large"
    assert list(tmp_path.iterdir()) == []  # no temporary file left
