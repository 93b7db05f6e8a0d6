"""prinet.storage: an atomic write leaves the old file or the new one, never a partial one; versioned reads."""

import json
import math

import pytest

from prinet.storage import (
    FormatError,
    atomic_path,
    atomic_write,
    check_format,
    read_json,
    read_versioned_json,
    temporary_path,
    write_json,
)


class Killed(RuntimeError):
    pass


def test_a_write_that_fails_half_way_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "data.json"
    write_json(path, {"n": 1})
    with pytest.raises(Killed), atomic_path(path) as tmp:
        tmp.write_text('{"n": 2, "trunc')  # half of the new content is on disk
        raise Killed()
    assert read_json(path) == {"n": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.json"]


def test_a_new_file_appears_whole_or_not_at_all(tmp_path):
    path = tmp_path / "new.bin"
    with pytest.raises(Killed), atomic_path(path) as tmp:
        tmp.write_bytes(b"abc")
        raise Killed()
    assert list(tmp_path.iterdir()) == []
    atomic_write(path, b"abc" * 1000)
    assert path.read_bytes() == b"abc" * 1000 and not temporary_path(path).exists()
    atomic_write(path, "text")
    assert path.read_text() == "text"


def test_write_json_refuses_nan_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "m.json"
    write_json(path, {"rmse": 1.5})
    with pytest.raises(ValueError):
        write_json(path, {"rmse": math.nan})
    assert json.loads(path.read_text()) == {"rmse": 1.5} and not temporary_path(path).exists()


def test_versioned_reads_name_the_file_and_both_versions(tmp_path):
    path = tmp_path / "thing.json"
    write_json(path, {"format": "prinet-thing", "version": 2, "x": 1})
    assert read_versioned_json(path, "prinet-thing", 2)["x"] == 1
    with pytest.raises(
        FormatError,
        match=r"thing.json: expected format 'prinet-thing' version 3, found format 'prinet-thing' version 2",
    ):
        read_versioned_json(path, "prinet-thing", 3)
    with pytest.raises(FormatError, match=r"where: expected format 'a', found format None"):
        check_format([1, 2], "a", None, "where")
    with pytest.raises(FormatError, match="missing"):
        read_json(tmp_path / "absent.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(FormatError, match="bad.json: unreadable JSON"):
        read_json(tmp_path / "bad.json")
