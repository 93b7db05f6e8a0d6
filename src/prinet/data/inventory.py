"""What is in a dataset folder: frames per modality, time spans and rates, pairing yield, empty clouds, bad files.

:func:`inventory` builds the report that ``prinet inspect`` prints (and emits as JSON). With ``skip_bad``
every unusable file or folder is named and counted and the rest is still reported; without it the first one
raises :class:`~prinet.data.files.DataFileError` naming it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from prinet.data import files
from prinet.data.files import DataFileError
from prinet.data.frames import BBOX, CLASS, CLOUD_MODALITIES, IMAGE, LABEL, MODALITIES, Frame
from prinet.data.mmaud import BadFile, Dataset, Sequence
from prinet.data.pairing import PairingConfig

log = logging.getLogger(__name__)

#: Sensor folders every MMAUD sequence has (labels may be withheld, boxes exist only in simulator output).
MMAUD_SENSORS = (IMAGE, "livox_avia", "lidar_360", "radar_enhance_pcl")


@dataclass(frozen=True)
class InventoryConfig:
    """``pairing``: how samples are formed (the gate); ``content``: open every file (clouds, labels, classes, boxes fully; PNGs by header unless
    ``decode_images``); ``skip_bad``: name and count bad files instead of stopping at the first."""

    pairing: PairingConfig = PairingConfig()
    content: bool = True
    decode_images: bool = False
    skip_bad: bool = False


def _expected_sensors(ds: Dataset) -> tuple[str, ...]:
    calib = ds.calib
    if calib is None:
        return MMAUD_SENSORS
    return (IMAGE, *calib.lidar_names, *([calib.radar] if calib.radar else []))


def _rates(t: np.ndarray) -> dict:
    if t.size < 2:
        return {"rate_hz": None, "median_gap_ms": None}
    span = float(t[-1] - t[0])
    return {
        "rate_hz": (t.size - 1) / span if span > 0 else None,
        "median_gap_ms": float(np.median(np.diff(t)) * 1e3),
    }


def _check_frame(frame: Frame, decode_images: bool, image_hw: tuple[int, int] | None):
    """Read one file; returns the number of points for clouds (None otherwise)."""
    if frame.modality == IMAGE:
        if decode_images:
            left, _ = files.read_image_pair(frame.path)
            hw = left.shape[:2]
        else:
            h, w2 = files.check_png(frame.path)
            if w2 % 2:
                raise DataFileError(
                    frame.path, f"expected an even width (two views side by side), found {h} x {w2}"
                )
            hw = (h, w2 // 2)
        if image_hw is not None and tuple(hw) != tuple(image_hw):
            raise DataFileError(
                frame.path, f"view size {hw[1]}x{hw[0]} differs from calib.yaml's {image_hw[1]}x{image_hw[0]}"
            )
        return None
    if frame.modality in CLOUD_MODALITIES:
        return len(files.read_cloud(frame.path))
    frame.load()
    return None


def inspect_sequence(
    seq: Sequence,
    config: InventoryConfig,
    expected: tuple[str, ...],
    image_hw: tuple[int, int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """The report of one sequence (see ``prinet inspect --help`` for the keys)."""
    bad: list[BadFile] = []

    def fail(exc: DataFileError) -> None:
        if not config.skip_bad:
            raise exc
        bad.append(BadFile(exc.path, exc.reason))

    present = seq.modalities
    # a sensor folder preprocessing does not need (lidar_360, radar) may be absent: reported, not a bad file
    missing = [m for m in expected if m not in present and m not in config.pairing.required]
    for m in expected:
        if m not in present and m not in missing:
            fail(
                DataFileError(
                    seq.path / m, f"missing modality folder {m!r} (found: {', '.join(present) or 'none'})"
                )
            )
    frames: dict[str, tuple[Frame, ...]] = {}
    for m in present:
        try:
            frames[m] = seq.frames(m)
        except DataFileError as exc:  # only without skip_bad: seq records bad names itself otherwise
            fail(exc)
    bad.extend(seq.bad_files)
    report: dict = {"split": seq.split, "name": seq.name, "key": seq.key, "path": str(seq.path)}
    report["frames"] = {m: len(f) for m, f in frames.items()}
    report["missing_modalities"] = missing
    all_t = [f.t for fs in frames.values() for f in fs]
    report["t_start"] = min(all_t) if all_t else None
    report["t_end"] = max(all_t) if all_t else None
    report["span_s"] = (report["t_end"] - report["t_start"]) if all_t else 0.0
    report["rates"] = {m: _rates(np.array([f.t for f in fs])) for m, fs in frames.items()}
    empty = {m: 0 for m in frames if m in CLOUD_MODALITIES}
    points = {m: 0 for m in empty}
    unreadable: set = set()  # paths
    if config.content:
        for m, fs in frames.items():
            for frame in fs:
                try:
                    n = _check_frame(frame, config.decode_images, image_hw)
                except DataFileError as exc:
                    fail(exc)
                    unreadable.add(frame.path)
                    continue
                finally:
                    if progress is not None:
                        progress(1)
                if n is not None:
                    points[m] += n
                    empty[m] += n == 0
    report["empty_clouds"] = empty
    read_ok = {m: sum(f.path not in unreadable for f in frames[m]) for m in points}
    report["mean_points"] = {
        m: (points[m] / read_ok[m] if read_ok[m] and config.content else None) for m in points
    }
    pairing = None
    cfg = config.pairing
    if all(m in frames for m in cfg.required) and (LABEL in frames or "livox_avia" in frames):
        p = seq.pair(cfg)
        pairing = p.summary()
        usable = p.keep.copy()
        for m, idx in p.index.items():  # a sample whose paired file is unreadable would fail at load time
            broken = np.array([f.path in unreadable for f in frames[m]], bool)
            if broken.any() and (m in cfg.required or m in (LABEL, CLASS)):
                usable &= ~((idx >= 0) & broken[np.maximum(idx, 0)])
        pairing["n_usable"] = int(usable.sum())
    report["pairing"] = pairing
    report["has_labels"] = LABEL in frames
    report["bbox_frames"] = len(frames.get(BBOX, ()))
    report["bad_files"] = [{"path": str(b.path), "reason": b.reason} for b in bad]
    return report


def inventory(ds: Dataset, config: InventoryConfig, progress_factory=None) -> dict:
    """The report of a whole dataset: per-sequence reports plus totals.

    ``progress_factory(total) -> callable(n)`` lets the CLI attach a progress bar to the file checks.
    """
    expected = _expected_sensors(ds)
    calib = ds.calib
    image_hw = calib.image_size if calib is not None else None
    seqs = ds.sequences()
    tick = None
    if progress_factory is not None and config.content:
        total = 0
        for s in seqs:
            for m in s.modalities:
                try:
                    total += len(s.frames(m))
                except DataFileError:
                    pass  # reported (or raised) by inspect_sequence below
        tick = progress_factory(total)
    reports = [inspect_sequence(s, config, expected, image_hw, tick) for s in seqs]
    totals_frames = {m: sum(r["frames"].get(m, 0) for r in reports) for m in MODALITIES}
    totals = {
        "sequences": len(reports),
        "sequences_with_labels": sum(r["has_labels"] for r in reports),
        "frames": {m: n for m, n in totals_frames.items() if n or any(m in r["frames"] for r in reports)},
        "span_s": sum(r["span_s"] for r in reports),
        "n_reference": sum(r["pairing"]["n_reference"] for r in reports if r["pairing"]),
        "n_paired": sum(r["pairing"]["n_paired"] for r in reports if r["pairing"]),
        "n_usable": sum(r["pairing"]["n_usable"] for r in reports if r["pairing"]),
        "empty_clouds": {m: sum(r["empty_clouds"].get(m, 0) for r in reports) for m in CLOUD_MODALITIES},
        "bad_files": sum(len(r["bad_files"]) for r in reports),
    }
    totals["yield"] = totals["n_paired"] / totals["n_reference"] if totals["n_reference"] else 0.0
    return {
        "root": str(ds.root),
        "calib": str(ds.calib_path) if ds.calib_path else None,
        "gate_ms": config.pairing.gate_ms,
        "splits": list(ds.splits),
        "expected_modalities": list(expected),
        "totals": totals,
        "sequences": reports,
        "bad_files": [b for r in reports for b in r["bad_files"]],
    }
