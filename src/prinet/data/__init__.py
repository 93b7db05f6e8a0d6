"""prinet.data: the MMAUD reader, timestamp pairing, sequence splits, and the simulator.

Reader (numpy only at import)::

    from prinet.data import open_dataset
    ds = open_dataset("/data/mmaud")            # root, split folder or sequence folder
    seq = ds.sequences("train")[0]
    for sample in seq.samples(gate_ms=50):      # Sample objects with lazy loaders
        left, right = sample.load_images()

``read_calib`` / ``write_calib`` / ``default_calib`` (camera geometry) and ``simulate`` / ``load_scenario``
are imported on first use, so ``import prinet.data`` stays light. See docs/data.md.
"""

from __future__ import annotations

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
from prinet.data.mmaud import (
    Dataset,
    ResultRow,
    Sequence,
    open_dataset,
    read_results_csv,
    write_results_csv,
)
from prinet.data.pairing import Pairing, PairingConfig, nearest_within, pair_timestamps
from prinet.data.splits import SequenceSplit, SplitConfig, kfold, split_indices, train_test_split

_LAZY = {
    "Calib": "prinet.data.calib",
    "CameraCalib": "prinet.data.calib",
    "default_calib": "prinet.data.calib",
    "read_calib": "prinet.data.calib",
    "write_calib": "prinet.data.calib",
    "ScenarioConfig": "prinet.data.simulator",
    "load_scenario": "prinet.data.simulator",
    "simulate": "prinet.data.simulator",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'prinet.data' has no attribute {name!r}")


__all__ = [
    "AVIA", "BBOX", "CLASS", "CLOUD_MODALITIES", "IMAGE", "LABEL", "MID360", "MODALITIES", "RADAR",
    "DataFileError", "Dataset", "Frame", "Pairing", "PairingConfig", "ResultRow", "Sample", "Sequence",
    "SequenceSplit", "SplitConfig", "kfold", "nearest_within", "open_dataset", "pair_timestamps",
    "read_results_csv", "split_indices", "train_test_split", "write_results_csv", *_LAZY,
]  # fmt: skip
