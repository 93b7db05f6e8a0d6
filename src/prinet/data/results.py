"""The MMAUD challenge results CSV (``Sequence, Timestamp, Position, Classification``): read and write.

The val template and a submission (``mmaud_results.csv``) share the format; the simulator writes its labels
in it too, and ``prinet predict`` / ``prinet edge`` write their results with :func:`write_results_csv`.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prinet.data.files import write_text

RESULTS_FILE = "mmaud_results.csv"
RESULTS_COLUMNS = ("Sequence", "Timestamp", "Position", "Classification")


@dataclass(frozen=True)
class ResultRow:
    """One row of the challenge CSV: a sequence name (``"seq1"``), a time (s), a position (m) and a class.

    In the val template the position and class may be blank or a placeholder; they read as None.
    """

    sequence: str
    timestamp: float
    position: tuple[float, float, float] | None
    classification: int | None


def _parse_position(text: str, where: str) -> tuple[float, float, float] | None:
    body = text.strip().strip("[]()").replace(",", " ").split()
    if not body or all(tok.lower() in ("x", "y", "z") for tok in body):
        return None
    try:
        values = tuple(float(tok) for tok in body)
    except ValueError:
        raise ValueError(f"{where}: Position {text!r} is not three numbers like [x, y, z]") from None
    if len(values) != 3:
        raise ValueError(f"{where}: Position {text!r} has {len(values)} numbers, expected 3")
    return values  # type: ignore[return-value]


def read_results_csv(path: str | Path) -> list[ResultRow]:
    """Read the challenge CSV (``Sequence, Timestamp, Position, Classification``): val template or results.

    Header names are matched without case or surrounding spaces; positions may be written ``[x, y, z]`` or
    ``(x,y,z)``; sequence names stay text (``seq0001`` keeps its zeros).
    """
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh, skipinitialspace=True)
            header = next(reader, None)
            rows = list(reader)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    if header is None:
        raise ValueError(f"{path}: empty file, expected a header {', '.join(RESULTS_COLUMNS)}")
    names = [h.strip().lower() for h in header]
    cols = {}
    for want in RESULTS_COLUMNS:
        if want.lower() not in names:
            if want in ("Position", "Classification"):
                continue
            raise ValueError(f"{path}: no {want!r} column (found: {', '.join(h.strip() for h in header)})")
        cols[want] = names.index(want.lower())
    out = []
    for i, row in enumerate(rows, start=2):
        if not any(cell.strip() for cell in row):
            continue
        where = f"{path}:{i}"
        if len(row) < len(header):
            raise ValueError(f"{where}: {len(row)} fields, expected {len(header)}")
        try:
            t = float(row[cols["Timestamp"]])
        except ValueError:
            raise ValueError(f"{where}: Timestamp {row[cols['Timestamp']]!r} is not a number") from None
        pos = _parse_position(row[cols["Position"]], where) if "Position" in cols else None
        cls_text = row[cols["Classification"]].strip() if "Classification" in cols else ""
        try:
            cls = int(float(cls_text)) if cls_text else None
        except ValueError:
            raise ValueError(f"{where}: Classification {cls_text!r} is not an integer") from None
        out.append(ResultRow(row[cols["Sequence"]].strip(), t, pos, cls))
    return out


def write_results_csv(path: str | Path, rows: list[ResultRow]) -> None:
    """Write results in the official format (file name for submission: ``mmaud_results.csv``), atomically.

    Timestamps are written with ``repr`` so they read back to the same float; positions as ``[x, y, z]``.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(RESULTS_COLUMNS)
    for r in rows:
        if r.position is None or len(r.position) != 3 or not np.all(np.isfinite(r.position)):
            raise ValueError(
                f"write_results_csv: row {r.sequence} @ {r.timestamp!r} needs a finite (3,) position"
            )
        pos = "[" + ", ".join(repr(float(v)) for v in r.position) + "]"
        writer.writerow(
            [
                r.sequence,
                repr(float(r.timestamp)),
                pos,
                "" if r.classification is None else int(r.classification),
            ]
        )
    write_text(path, buf.getvalue())


__all__ = ["RESULTS_COLUMNS", "RESULTS_FILE", "ResultRow", "read_results_csv", "write_results_csv"]
