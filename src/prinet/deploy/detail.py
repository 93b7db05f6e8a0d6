"""The results CSV's side file (``test.csv`` -> ``test.detail.csv``): every answer of
:func:`prinet.deploy.instants.answer_instants` with its sigma, source and class, and the frame's own estimate
and class at that instant, one row per answer in the order of the results CSV."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from prinet.data.files import write_text
from prinet.deploy.instants import SOURCES, Answers

DETAIL_COLUMNS = (
    "Sequence",
    "Timestamp",
    "x",
    "y",
    "z",
    "sigma_x",
    "sigma_y",
    "sigma_z",
    "source",
    "track",
    "gap_s",
    "frame_x",
    "frame_y",
    "frame_z",
    "frame_sigma_x",
    "frame_sigma_y",
    "frame_sigma_z",
    "empty",
    "gated",
    "class",
    "class_prob",
    "frame_class",
    "frame_class_prob",
)
#: The side file's columns before classification (read as answers without a class).
DETAIL_COLUMNS_V1 = DETAIL_COLUMNS[:-4]


def write_detail_csv(path: str | Path, answers: Answers) -> None:
    """The results CSV's side file: every answer with its sigma, source and class, and the frame's own estimate and
    class (atomic)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(DETAIL_COLUMNS)
    for i in range(len(answers)):
        writer.writerow(
            [answers.sequence[i], repr(float(answers.t[i]))]
            + [_num(v) for v in answers.position[i]]
            + [_num(v) for v in answers.sigma[i]]
            + [answers.source[i], int(answers.track[i]), _num(answers.gap_s[i])]
            + [_num(v) for v in answers.frame_position[i]]
            + [_num(v) for v in answers.frame_sigma[i]]
            + [int(answers.empty[i]), int(answers.gated[i])]
            + [_class(answers.class_id[i]), _num(answers.class_prob[i])]
            + [_class(answers.frame_class[i]), _num(answers.frame_class_prob[i])]
        )
    write_text(path, buf.getvalue())


def read_detail_csv(path: str | Path) -> Answers:
    """Read a side file written by :func:`write_detail_csv` (or one written before classification, with the
    columns :data:`DETAIL_COLUMNS_V1`: no class); a malformed row is an error naming file and row."""
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    columns = tuple(rows[0]) if rows else ()
    if columns not in (DETAIL_COLUMNS, DETAIL_COLUMNS_V1):
        raise ValueError(
            f"{path}: not a prinet detail file (expected the header {', '.join(DETAIL_COLUMNS)})"
        )
    cols: dict[str, list] = {c: [] for c in DETAIL_COLUMNS}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            raise ValueError(f"{path}:{line}: {len(row)} fields, expected {len(columns)}")
        try:
            for c, v in zip(columns, row):
                cols[c].append(v if c in ("Sequence", "source") else float(v) if v else np.nan)
        except ValueError:
            raise ValueError(f"{path}:{line}: a number field does not parse ({row})") from None
        if cols["source"][-1] not in SOURCES:
            raise ValueError(f"{path}:{line}: source {cols['source'][-1]!r} is not one of {list(SOURCES)}")

    def xyz(prefix: str) -> np.ndarray:
        return np.asarray([cols[f"{prefix}{a}"] for a in "xyz"], np.float64).T.reshape(-1, 3)

    def values(name: str) -> np.ndarray:  # NaN for a blank, and for the columns a V1 file lacks
        return np.asarray(cols[name] if name in columns else [np.nan] * (len(rows) - 1), np.float64)

    def ids(name: str) -> np.ndarray:
        found = values(name)
        return np.where(np.isfinite(found), found, -1).astype(np.int64)

    return Answers(
        cols["Sequence"],
        np.asarray(cols["Timestamp"], np.float64),
        xyz(""),
        xyz("sigma_"),
        np.asarray(cols["source"], object),
        np.asarray(cols["track"], np.int64),
        np.asarray(cols["gap_s"], np.float64),
        xyz("frame_"),
        xyz("frame_sigma_"),
        np.asarray(cols["empty"], float).astype(bool),
        np.asarray(cols["gated"], float).astype(bool),
        ids("class"),
        values("class_prob"),
        ids("frame_class"),
        values("frame_class_prob"),
    )


def _num(v: float) -> str:
    return "" if not np.isfinite(v) else repr(float(v))


def _class(c: int) -> str:
    return "" if c < 0 else str(int(c))


def detail_path(out: str | Path) -> Path:
    """The side file of results CSV ``out``: ``test.csv`` -> ``test.detail.csv``."""
    out = Path(out)
    return out.with_name(out.stem + ".detail.csv")


__all__ = ["DETAIL_COLUMNS", "DETAIL_COLUMNS_V1", "detail_path", "read_detail_csv", "write_detail_csv"]
