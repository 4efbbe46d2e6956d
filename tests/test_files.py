"""Atomic output (cvxavoid.files): a failed write loses nothing and leaves no temporary file."""

import os

import pytest

from cvxavoid.files import atomic_write


def test_write_replaces_and_keeps_the_usual_mode(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    atomic_write(path, lambda fh: fh.write("new"))
    assert path.read_text() == "new"
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_failed_write_keeps_the_old_file_and_cleans_up(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")

    def fail(fh):
        fh.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, fail, binary=True)
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_missing_directory_is_an_os_error(tmp_path):
    with pytest.raises(OSError):
        atomic_write(tmp_path / "nope" / "out.txt", lambda fh: fh.write("x"))
