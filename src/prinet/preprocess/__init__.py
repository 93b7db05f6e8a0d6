"""prinet.preprocess: a dataset folder -> the training cache (paper section IV-A); see docs/preprocessing.md.

Rectify (Mei -> pinhole) · detect (frozen YOLOv7 ONNX, or the truth detector on simulator data) · crop and
box vector · 3DPCS depth view and geometric tensor · the cache's shards and manifest. ``build_cache`` runs it
in parallel and resumably; ``Cache`` reads a finished cache.

The torch ``CacheDataset`` (cache -> ``Batch``) is imported from :mod:`prinet.preprocess.dataset` itself, so
that preprocessing workers, which import this package, never load torch (about 2 s each).
"""

from prinet.preprocess.build import build_cache
from prinet.preprocess.cache import Cache, CacheConfig, input_sizes
from prinet.preprocess.detect import (
    Detections,
    DetectorChoice,
    DetectorConfig,
    OnnxYolo,
    TruthDetector,
    TruthDetectorConfig,
    best_box,
)
from prinet.preprocess.rectify import Rectifier
from prinet.preprocess.roi import RoiConfig, box_vector, crop_box
from prinet.preprocess.sample import Record, SampleConfig, SampleProcessor, Skip
from prinet.preprocess.splat import GeoConfig, geometric_tensor, splat_depth

__all__ = [
    "Cache",
    "CacheConfig",
    "Detections",
    "DetectorChoice",
    "DetectorConfig",
    "GeoConfig",
    "OnnxYolo",
    "Record",
    "Rectifier",
    "RoiConfig",
    "SampleConfig",
    "SampleProcessor",
    "Skip",
    "TruthDetector",
    "TruthDetectorConfig",
    "best_box",
    "box_vector",
    "build_cache",
    "crop_box",
    "geometric_tensor",
    "input_sizes",
    "splat_depth",
]
