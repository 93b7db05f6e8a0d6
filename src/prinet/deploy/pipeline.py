"""The edge pipeline: a dataset folder's paired frames -> one latent per frame (section II's edge device).

Pair (nearest timestamp) -> rectify, detect, crop, 3DPCS (:class:`~prinet.preprocess.sample.SampleProcessor`,
the code that builds the training cache, with the run's cache config) -> the fields as the cache stores them
-> the edge part of the model. A frame therefore reaches the model exactly as its cached copy did in
training and in ``prinet evaluate``. Frames with no detection (or no LiDAR point in the ROI, when the run's
cache required one) are skipped and counted by reason, never zero-filled.

Shapes: EdgeFrame.z (k,); y_img (3,); box (2,); target (3,) metres, NaN when unlabelled
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from prinet.data.frames import Sample
from prinet.data.mmaud import Dataset
from prinet.deploy.engine import Deployment, load_deployment
from prinet.fields import BATCH_FIELDS
from prinet.preprocess.cache import fields_of
from prinet.preprocess.dataset import batch_from_fields
from prinet.preprocess.sample import SampleProcessor, Skip
from prinet.train.records import read_run_record

PARTS = ("all", "train", "val", "test")


@dataclass(frozen=True)
class EdgeFrame:
    """One encoded frame: the results-CSV identity (sequence name, time) and what goes on the wire."""

    sequence: str
    t: float
    z: np.ndarray
    y_img: np.ndarray
    box: np.ndarray
    target: np.ndarray


def select_samples(ds: Dataset, deployment: Deployment, part: str = "all") -> list[Sample]:
    """The paired samples of ``ds`` in sequence and time order; ``part`` keeps only the sequences of that part
    of the run's split (``test``: the flights the run never trained on)."""
    if part not in PARTS:
        raise ValueError(f"--split: expected one of {list(PARTS)}, found {part!r}")
    config = _cache_config(deployment)
    sequences = ds.sequences()
    if part != "all":
        split = read_run_record(deployment.run).split
        if split.by != "sequence":  # its parts share flights: a flight of "test" also trained
            raise ValueError(
                f"--split {part}: run {deployment.run} was split by {split.by}, not by sequence, so no flight "
                "belongs to one part only; use --split all"
            )
        wanted = set(split.sequences(part))
        sequences = [s for s in sequences if s.key in wanted]
        if not sequences:
            raise ValueError(f"--data {ds.root}: none of the run's {part} sequences is here")
    return [sample for seq in sequences for sample in seq.samples(config=config.pairing)]


def _cache_config(deployment: Deployment):
    if deployment.cache_config is None:
        raise ValueError(
            f"--run {deployment.run}: its training cache's manifest.json is gone; "
            "pass --cache with a cache built by the same config"
        )
    return deployment.cache_config


class EdgePipeline:
    """Samples -> :class:`EdgeFrame` or :class:`Skip`; ``seconds`` sums each stage's wall time.

    :meth:`frames` preprocesses ``read_ahead`` samples in threads while the encoder runs (image decoding, most
    of a full-resolution frame's time, releases the GIL); the result does not depend on it: every stage is a
    function of its sample (the truth detector's jitter is seeded per frame) and frames come out in order.
    """

    def __init__(self, deployment: Deployment, calib, encoder, read_ahead: int = 2) -> None:
        config = _cache_config(deployment)
        _check_calib(deployment, calib)
        self.processor = SampleProcessor(calib, config.sample, config.detector)
        shapes = fields_of(config.sample)
        self.shapes = {f.name: shapes[f.name] for f in BATCH_FIELDS}
        self.encoder = encoder
        self.read_ahead = read_ahead
        self._lock = threading.Lock()  # the preprocessing threads add to ``seconds``
        self.skipped: Counter = Counter()
        self.seconds: Counter = Counter()

    def __call__(self, sample: Sample) -> EdgeFrame | Skip:
        return self._encode(sample, self._preprocess(sample))

    def _preprocess(self, sample: Sample):
        t0 = time.perf_counter()
        record = self.processor.process(sample)
        with self._lock:
            self.seconds["preprocess"] += time.perf_counter() - t0
        return record

    def _encode(self, sample: Sample, record) -> EdgeFrame | Skip:
        t1 = time.perf_counter()
        if isinstance(record, Skip):
            self.skipped[record.reason] += 1
            return record
        fields = {}
        for name, (shape, dtype) in self.shapes.items():
            fields[name] = np.empty((1, *shape), dtype)  # (1, ...) as a cache shard stores it
            fields[name][0] = getattr(record, name)
        z, y_img = self.encoder(batch_from_fields(fields))
        self.seconds["encode"] += time.perf_counter() - t1
        name = sample.sequence.rsplit("/", 1)[-1]
        return EdgeFrame(name, record.t, z[0], y_img[0], record.bbox[4:6].copy(), record.target)

    def frames(self, samples: list[Sample]) -> Iterator[EdgeFrame]:
        """The encoded frames of ``samples`` in order (skipped ones counted in ``skipped``)."""
        if self.read_ahead < 1:
            outs = (self(sample) for sample in samples)
            yield from (out for out in outs if not isinstance(out, Skip))
            return
        samples = iter(samples)
        with ThreadPoolExecutor(self.read_ahead, thread_name_prefix="edge-preprocess") as pool:
            pending: deque = deque()
            try:
                for sample in samples:
                    pending.append((sample, pool.submit(self._preprocess, sample)))
                    if len(pending) > self.read_ahead:
                        out = self._encode(*_result(pending.popleft()))
                        if not isinstance(out, Skip):
                            yield out
                while pending:
                    out = self._encode(*_result(pending.popleft()))
                    if not isinstance(out, Skip):
                        yield out
            finally:
                for _, future in pending:
                    future.cancel()


def _result(item):
    sample, future = item
    return sample, future.result()


def _check_calib(deployment: Deployment, calib) -> None:
    """A dataset whose rectified left camera differs from the run's decodes ray targets wrongly: refuse it."""
    space = deployment.loaded.target_space
    if calib is None:
        raise ValueError("--data: no calib.yaml at the dataset root (cameras and cam_from_lidar are needed)")
    if space.kind != "ray":
        return
    rect = calib.left.rectified
    found = (rect.fx, rect.fy, rect.cx, rect.cy, float(rect.width), float(rect.height))
    if not np.allclose(found, space.camera, rtol=1e-6) or not np.allclose(
        np.asarray(calib.left.rect_from_lidar).ravel(), space.rect_from_lidar, atol=1e-9
    ):
        raise ValueError(
            f"--data: calib.yaml's rectified left camera {found} differs from the run's {space.camera} "
            "(another rig; the run's positions would be wrong)"
        )


def open_pipeline(
    run, data, cache=None, engine: str = "torch", onnx_dir=None, part: str = "all"
) -> tuple[Deployment, EdgePipeline, list[Sample]]:
    """The run's deployment, an edge pipeline on ``engine`` for dataset ``data``, and its samples to process."""
    from prinet.data.mmaud import open_dataset
    from prinet.deploy.engine import edge_engine

    deployment = load_deployment(run, cache)
    ds = open_dataset(data)
    samples = select_samples(ds, deployment, part)
    pipeline = EdgePipeline(deployment, ds.calib, edge_engine(deployment, engine, onnx_dir))
    return deployment, pipeline, samples
