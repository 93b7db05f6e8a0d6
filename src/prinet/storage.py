"""Files that are whole or absent: one atomic write and one reader of versioned files for the whole package.

Every file prinet writes for another step to read (run records, checkpoints, cache manifests and shard
metadata, calibration, figures, the simulator's frames) goes through :func:`atomic_path`: it is written to a
temporary file in the same folder and renamed over the target, so a process killed mid-write leaves the old
file (or none), never a partial one. Every versioned file is checked by :func:`check_format`, so a file of
another kind or version is refused with one line naming the file, the expected and the found format.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any


class FormatError(ValueError):
    """A file that is missing, unreadable, or of another format or version; the message names the file."""


def temporary_path(path: str | Path) -> Path:
    """The hidden temporary sibling of ``path`` that is written first (``.NAME.tmp``, same folder)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp")


def commit(tmp: str | Path, path: str | Path, *, fsync: bool = False) -> None:
    """Rename the finished temporary file ``tmp`` over ``path`` (``fsync``: flush it to disk first)."""
    if fsync:
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_path(path: str | Path, *, fsync: bool = False) -> Iterator[Path]:
    """A temporary path to write ``path``'s content to; on a clean exit it is renamed over ``path``.

    On an exception the temporary file is removed and ``path`` is untouched. A writer that cannot use a
    ``with`` block (Lightning writes checkpoints itself) uses :func:`temporary_path` and :func:`commit`.
    """
    tmp = temporary_path(path)
    try:
        yield tmp
        commit(tmp, path, fsync=fsync)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, data: bytes | str, *, fsync: bool = False) -> None:
    """Write ``data`` (text is UTF-8 encoded) to ``path`` atomically."""
    blob = data.encode() if isinstance(data, str) else data
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(blob)


def write_json(path: str | Path, data: object) -> None:
    """Write JSON atomically (indented, a trailing newline; NaN and infinity are refused, JSON has neither)."""
    atomic_write(path, json.dumps(data, indent=1, allow_nan=False) + "\n")


def read_json(path: str | Path) -> Any:
    """The content of a JSON file; a missing or unreadable file is a :class:`FormatError` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FormatError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: unreadable JSON ({exc})") from None


def check_format(data: object, fmt: str, version: int | None, where: str | Path) -> None:
    """Refuse ``data`` unless it is a mapping with ``format == fmt`` (and ``version == version`` if given)."""
    found = data if isinstance(data, Mapping) else {}
    if found.get("format") == fmt and (version is None or found.get("version") == version):
        return
    want = f"format {fmt!r}" + ("" if version is None else f" version {version}")
    got = f"format {found.get('format')!r}" + (
        "" if version is None else f" version {found.get('version')!r}"
    )
    raise FormatError(f"{where}: expected {want}, found {got}")


def read_versioned_json(path: str | Path, fmt: str, version: int) -> dict:
    """A JSON file of format ``fmt`` at ``version`` (see :func:`check_format`)."""
    data = read_json(path)
    check_format(data, fmt, version, path)
    return data


__all__ = [
    "FormatError",
    "atomic_path",
    "atomic_write",
    "check_format",
    "commit",
    "read_json",
    "read_versioned_json",
    "temporary_path",
    "write_json",
]
