"""Atomic writes (kin_common.files): the target is either the old file or the whole new one."""

import json
import os

import pytest

from kin_common.files import write_atomic, write_json_atomic


def test_write_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "summary.json"
    p.write_text("old")
    write_atomic(p, "new text")
    assert p.read_text() == "new text"
    write_atomic(p, b"\x00bytes")
    assert p.read_bytes() == b"\x00bytes"
    assert sorted(os.listdir(tmp_path)) == ["summary.json"]
    assert oct(p.stat().st_mode & 0o777) == oct(0o644)


def test_a_failed_write_keeps_the_old_file_whole(tmp_path, monkeypatch):
    p = tmp_path / "curves.csv"
    p.write_text("complete old contents\n")

    def boom(src, dst):
        raise OSError("disk full")
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_atomic(p, "half")
    assert p.read_text() == "complete old contents\n"
    assert sorted(os.listdir(tmp_path)) == ["curves.csv"]  # the temporary is removed


def test_write_json_atomic(tmp_path):
    p = write_json_atomic(tmp_path / "t.json", {"a": [1, 2]}, allow_nan=False)
    assert json.loads(p.read_text()) == {"a": [1, 2]}
    assert p.read_text().endswith("\n")
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "t.json", {"a": float("nan")}, allow_nan=False)
    assert json.loads(p.read_text()) == {"a": [1, 2]}
