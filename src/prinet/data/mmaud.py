"""Reader of the MMAUD challenge layout (real releases and ``prinet simulate`` output alike).

```
<root>/{train,val,test}/seqNNNN/{Image,livox_avia,lidar_360,radar_enhance_pcl,ground_truth,class}/<ts>.{png,npy}
<root>/calib.yaml            (prinet's calibration file; the simulator writes it, real data needs one made)
<root>/<split>/seqNNNN/bbox/<ts>.npy   (simulator only: drone boxes of each image)
```
``open_dataset(root)`` also accepts a split folder (``<root>/train``) or one sequence folder. Sequence folders
are named ``seq0001`` or ``seq1``; file names are float timestamps. Listing reads only directory entries;
files are read by the loaders of :class:`~prinet.data.frames.Frame` / :class:`~prinet.data.frames.Sample`.

Usage::

    ds = open_dataset("/data/mmaud")
    for seq in ds.sequences("train"):
        for sample in seq.samples(gate_ms=50):
            left, right = sample.load_images()
            pts_lidar = sample.load_cloud("livox_avia")
            label = sample.load_label()
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prinet.data.files import DataFileError, parse_timestamp
from prinet.data.frames import (
    AVIA,
    BBOX,
    CLASS,
    CLOUD_MODALITIES,
    IMAGE,
    LABEL,
    MODALITIES,
    SUFFIX,
    Frame,
    Sample,
)
from prinet.data.pairing import Pairing, PairingConfig, nearest_within, pair_timestamps

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
CALIB_FILE = "calib.yaml"
#: Gate (s) pairing a simulator box to its image: they share a timestamp, written by the same code.
BBOX_GATE_MS = 1.0
_SEQ = re.compile(r"^seq(\d+)$")


@dataclass(frozen=True)
class BadFile:
    """A file (or folder) the reader could not use, and why."""

    path: Path
    reason: str


class Sequence:
    """One flight: its folder, the modality folders present, and lazily listed frames.

    ``key`` (``"train/seq0001"``) identifies it across splits; ``number`` is the integer of its name.
    """

    def __init__(self, path: Path, split: str, skip_bad: bool = False):
        self.path = Path(path)
        self.split = split
        self.name = self.path.name
        match = _SEQ.match(self.name)
        self.number = int(match.group(1)) if match else -1
        self.key = f"{split}/{self.name}" if split else self.name
        self.skip_bad = skip_bad
        self.bad_files: list[BadFile] = []
        self._frames: dict[str, tuple[Frame, ...]] = {}

    def __repr__(self) -> str:
        return f"Sequence({self.key!r}, modalities={self.modalities})"

    @property
    def modalities(self) -> tuple[str, ...]:
        """Known modality folders present in this sequence, in MMAUD's order."""
        return tuple(m for m in MODALITIES if (self.path / m).is_dir())

    @property
    def has_labels(self) -> bool:
        return (self.path / LABEL).is_dir()

    def frames(self, modality: str) -> tuple[Frame, ...]:
        """Frames of ``modality`` sorted by time. A missing folder is an error naming it.

        A name that is not a timestamp, or a duplicate timestamp, raises :class:`DataFileError`, or with
        ``skip_bad`` is recorded in :attr:`bad_files` and skipped. Hidden files (``.*``) are ignored.
        """
        if modality not in MODALITIES:
            raise ValueError(f"unknown modality {modality!r} (known: {', '.join(MODALITIES)})")
        if modality not in self._frames:
            self._frames[modality] = self._list(modality)
        return self._frames[modality]

    def timestamps(self, modality: str) -> np.ndarray:
        """Frame times (s) of ``modality``, sorted. Shapes: (N,) float64."""
        return np.array([f.t for f in self.frames(modality)], np.float64)

    def _list(self, modality: str) -> tuple[Frame, ...]:
        folder = self.path / modality
        if not folder.is_dir():
            raise DataFileError(
                folder, f"missing modality folder {modality!r} (found: {', '.join(self.modalities)})"
            )
        suffix = SUFFIX[modality]
        found: dict[float, Frame] = {}
        with os.scandir(folder) as it:
            entries = sorted(e.name for e in it if not e.name.startswith("."))
        for name in entries:
            path = folder / name
            stem, ext = os.path.splitext(name)
            try:
                if ext.lower() != suffix:
                    raise DataFileError(
                        path, f"unexpected file in {modality}/ (expected <timestamp>{suffix})"
                    )
                try:
                    t = parse_timestamp(stem)
                except ValueError as exc:
                    raise DataFileError(path, str(exc)) from None
                if t in found:
                    raise DataFileError(path, f"duplicate timestamp (same time as {found[t].path.name})")
            except DataFileError as exc:
                if not self.skip_bad:
                    raise
                self.bad_files.append(BadFile(exc.path, exc.reason))
                continue
            found[t] = Frame(modality, t, path)
        return tuple(found[t] for t in sorted(found))

    def pair(self, config: PairingConfig | None = None, ref_t: np.ndarray | None = None) -> Pairing:
        """Pair this sequence's modalities (see :mod:`prinet.data.pairing`).

        The reference is ``config.reference``, else ground truth when present, else the first required LiDAR
        (or ``ref_t``, e.g. the timestamps of a submission template). Every present modality takes part;
        ``bbox`` is paired to the image, not to the reference.
        """
        config = config or PairingConfig()
        present = self.modalities
        reference = config.reference or _default_reference(present, config.required)
        needed = set(config.required) | ({reference} if ref_t is None else set())
        times = {m: self.timestamps(m) for m in sorted(needed, key=MODALITIES.index)}  # raises if missing
        for m in present:
            if m not in times and m != BBOX:
                times[m] = self.timestamps(m)
        return pair_timestamps(times, reference, config.required, config.gate_ms, ref_t=ref_t)

    def samples(
        self, gate_ms: float = 50.0, config: PairingConfig | None = None, ref_t: np.ndarray | None = None
    ) -> list[Sample]:
        """Paired samples (lazy loaders) in time order; see :meth:`pair`. ``gate_ms`` is used without ``config``."""
        config = config or PairingConfig(gate_ms=gate_ms)
        pairing = self.pair(config, ref_t=ref_t)
        frames = {m: self.frames(m) for m in pairing.index}
        bbox_of_image: np.ndarray | None = None
        if BBOX in self.modalities and IMAGE in frames:
            bbox_of_image, _ = nearest_within(
                self.timestamps(IMAGE), self.timestamps(BBOX), BBOX_GATE_MS * 1e-3
            )
        out = []
        for i in np.flatnonzero(pairing.keep):
            paired = {m: frames[m][j] for m, idx in pairing.index.items() if (j := int(idx[i])) >= 0}
            if bbox_of_image is not None and IMAGE in paired:
                b = int(bbox_of_image[int(pairing.index[IMAGE][i])])
                if b >= 0:
                    paired[BBOX] = self.frames(BBOX)[b]
            out.append(Sample(self.key, float(pairing.ref_t[i]), pairing.reference, paired))
        return out


def _default_reference(present: tuple[str, ...], required: tuple[str, ...]) -> str:
    if LABEL in present:
        return LABEL
    for m in (*required, *CLOUD_MODALITIES):
        if m in CLOUD_MODALITIES and m in present:
            return m
    return AVIA  # absent: pairing then names the missing folder


class Dataset:
    """A dataset root: its splits, sequences and (optional) ``calib.yaml``."""

    def __init__(self, root: Path, sequences: dict[str, list[Sequence]], calib_path: Path | None):
        self.root = root
        self._sequences = sequences
        self.calib_path = calib_path
        self._calib = None

    def __repr__(self) -> str:
        counts = ", ".join(f"{s}: {len(v)}" for s, v in self._sequences.items())
        return f"Dataset({str(self.root)!r}, {counts})"

    @property
    def splits(self) -> tuple[str, ...]:
        """Split names present (``train``, ``val``, ``test`` first, others after; ``""`` for a bare folder)."""
        return tuple(self._sequences)

    def sequences(self, split: str | None = None) -> list[Sequence]:
        """Sequences of one split (or of all splits, in split order), sorted by number then name."""
        if split is None:
            return [s for seqs in self._sequences.values() for s in seqs]
        if split not in self._sequences:
            raise ValueError(f"{self.root}: no split {split!r} (found: {', '.join(self.splits) or 'none'})")
        return list(self._sequences[split])

    def sequence(self, key: str) -> Sequence:
        """The sequence with ``key`` (``"train/seq0001"``) or, when unambiguous, with that name."""
        matches = [s for s in self.sequences() if s.key == key] or [
            s for s in self.sequences() if s.name == key
        ]
        if len(matches) != 1:
            raise ValueError(f"{self.root}: {len(matches)} sequences match {key!r}")
        return matches[0]

    @property
    def calib(self):
        """The :class:`~prinet.data.calib.Calib` of ``calib.yaml`` (read once), or None when the root has none."""
        if self.calib_path is None:
            return None
        if self._calib is None:
            from prinet.data.calib import read_calib

            self._calib = read_calib(self.calib_path)
        return self._calib


def _sequence_dirs(folder: Path) -> list[Path]:
    with os.scandir(folder) as it:
        dirs = [Path(e.path) for e in it if e.is_dir() and _SEQ.match(e.name)]
    return sorted(dirs, key=lambda p: (int(_SEQ.match(p.name).group(1)), p.name))


def open_dataset(root: str | Path, skip_bad: bool = False) -> Dataset:
    """Open a dataset root, a split folder or a single sequence folder.

    ``skip_bad`` makes frame listing record unusable names in ``Sequence.bad_files`` instead of raising.
    ``calib.yaml`` is looked for in the folder given and its two parents.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"--data {root}: not a folder")
    sequences: dict[str, list[Sequence]] = {}
    if any((root / m).is_dir() for m in MODALITIES):  # a sequence folder itself
        split = root.parent.name if root.parent.name in SPLITS else ""
        sequences[split] = [Sequence(root, split, skip_bad)]
    elif _sequence_dirs(root):  # a split folder
        split = root.name if root.name in SPLITS else ""
        sequences[split] = [Sequence(p, split, skip_bad) for p in _sequence_dirs(root)]
    else:
        with os.scandir(root) as it:
            subdirs = sorted(e.name for e in it if e.is_dir() and not e.name.startswith("."))
        names = [s for s in SPLITS if s in subdirs] + [s for s in subdirs if s not in SPLITS]
        for name in names:
            seq_dirs = _sequence_dirs(root / name)
            if seq_dirs:
                sequences[name] = [Sequence(p, name, skip_bad) for p in seq_dirs]
    if not sequences:
        raise ValueError(
            f"--data {root}: no sequences found (expected {{train,val,test}}/seqNNNN/ with "
            f"{IMAGE}/, {AVIA}/ ... folders, a split folder, or one sequence folder)"
        )
    calib_path = next(
        (p / CALIB_FILE for p in (root, root.parent, root.parent.parent) if (p / CALIB_FILE).is_file()), None
    )
    return Dataset(root, sequences, calib_path)


__all__ = [
    "BadFile",
    "CLASS",
    "Dataset",
    "Sequence",
    "open_dataset",
]
