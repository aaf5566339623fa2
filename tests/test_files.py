"""Atomic writes: the umask is honoured, the file and its folder reach the disk before and
after the rename, a failed write leaves the old file; user text files are read as UTF-8."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from toolkit import files
from toolkit.errors import ConfigError
from toolkit.files import atomic_path, read_text, umask, write_bytes_atomic, write_text_atomic


@pytest.fixture
def set_umask():
    """Set the process umask for one test, and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda mask: os.umask(mask)
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, want", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_get_the_mode_a_plain_open_would_give(tmp_path, set_umask, mask, want):
    set_umask(mask)
    assert umask() == mask
    write_text_atomic(tmp_path / "a.txt", "x")
    write_bytes_atomic(tmp_path / "b.bin", b"x")
    with open(tmp_path / "plain.txt", "w") as f:
        f.write("x")
    assert _mode(tmp_path / "a.txt") == _mode(tmp_path / "b.bin") == want
    assert _mode(tmp_path / "plain.txt") == want


@pytest.mark.parametrize("mask, want", [(0o022, 0o644), (0o077, 0o600)])
def test_a_database_and_a_video_honour_the_umask(tmp_path, set_umask, random_db, mask, want):
    set_umask(mask)
    random_db.save(tmp_path / "db.h5")
    assert _mode(tmp_path / "db.h5") == want
    pytest.importorskip("av")
    from toolkit.video import write_mp4

    write_mp4(tmp_path / "v.mp4", np.zeros((2, 16, 16, 3), np.uint8), 25)
    assert _mode(tmp_path / "v.mp4") == want


def test_replacing_a_file_keeps_its_mode_as_open_would(tmp_path, set_umask):
    set_umask(0o022)
    p = tmp_path / "shared.txt"
    p.write_text("old")
    os.chmod(p, 0o640)
    write_text_atomic(p, "new")
    assert p.read_text() == "new" and _mode(p) == 0o640


def test_the_file_is_flushed_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", "dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"))
        return real_fsync(fd)

    def replace(a, b):
        events.append(("replace", os.path.basename(b)))
        return real_replace(a, b)

    monkeypatch.setattr(files.os, "fsync", fsync)
    monkeypatch.setattr(files.os, "replace", replace)
    write_text_atomic(tmp_path / "out.txt", "data")
    assert events == [("fsync", "file"), ("replace", "out.txt"), ("fsync", "dir")]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "keep.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert p.read_text() == "old"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["keep.txt"]


def test_read_text_names_the_file_and_the_problem(tmp_path):
    with pytest.raises(ConfigError, match=r"none\.toml: no such config file; make one$"):
        read_text(tmp_path / "none.toml", "config file", ConfigError, hint="make one")
    with pytest.raises(ConfigError, match=r"cannot read the config file"):
        read_text(tmp_path, "config file", ConfigError)  # a folder
    bad = tmp_path / "bad.txt"
    bad.write_bytes(b"ok\n\xff\xfe")
    with pytest.raises(ConfigError, match=r"bad\.txt: the config file is not UTF-8 text "
                       r"\(byte 0xff at offset 3\)"):
        read_text(bad, "config file", ConfigError)
    bom = tmp_path / "bom.txt"
    bom.write_bytes(b"\xef\xbb\xbfhi \xc3\xa9")
    assert read_text(bom, "file") == "hi \u00e9"
    bom.write_bytes(b"\xef\xbb\xbfab\xe9")
    with pytest.raises(Exception, match=r"byte 0xe9 at offset 5"):
        read_text(bom, "file")
