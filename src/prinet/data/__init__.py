"""prinet.data: the MMAUD reader, calibration, timestamp pairing, sequence splits and the results CSV.

Reader::

    from prinet.data import open_dataset
    ds = open_dataset("/data/mmaud")            # root, split folder or sequence folder
    seq = ds.sequences("train")[0]
    for sample in seq.samples(gate_ms=50):      # Sample objects with lazy loaders
        left, right = sample.load_images()

The simulator, which writes the same layout, is the subpackage :mod:`prinet.data.sim`. See docs/data.md.
"""

from __future__ import annotations

from prinet.data.calib import Calib, CameraCalib, default_calib, read_calib, write_calib
from prinet.data.files import DataFileError
from prinet.data.frames import (
    AVIA,
    BBOX,
    CLASS,
    CLOUD_MODALITIES,
    IMAGE,
    LABEL,
    MID360,
    MODALITIES,
    RADAR,
    Frame,
    Sample,
)
from prinet.data.mmaud import Dataset, Sequence, open_dataset
from prinet.data.pairing import Pairing, PairingConfig, nearest_within, pair_timestamps
from prinet.data.results import ResultRow, read_results_csv, write_results_csv
from prinet.data.splits import SequenceSplit, SplitConfig, kfold, split_indices, train_test_split

__all__ = [
    "AVIA",
    "BBOX",
    "CLASS",
    "CLOUD_MODALITIES",
    "IMAGE",
    "LABEL",
    "MID360",
    "MODALITIES",
    "RADAR",
    "Calib",
    "CameraCalib",
    "DataFileError",
    "Dataset",
    "Frame",
    "Pairing",
    "PairingConfig",
    "ResultRow",
    "Sample",
    "Sequence",
    "SequenceSplit",
    "SplitConfig",
    "default_calib",
    "kfold",
    "nearest_within",
    "open_dataset",
    "pair_timestamps",
    "read_calib",
    "read_results_csv",
    "split_indices",
    "train_test_split",
    "write_calib",
    "write_results_csv",
]
