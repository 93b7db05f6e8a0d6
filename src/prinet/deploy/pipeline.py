"""The edge pipeline: a dataset folder's paired frames -> one latent per frame (section II's edge device).

Pair (nearest timestamp) -> rectify, detect, crop, 3DPCS (:class:`~prinet.preprocess.sample.SampleProcessor`,
the code that builds the training cache, with the run's cache config) -> the fields as the cache stores them
-> the edge part of the model. A frame therefore reaches the model exactly as its cached copy did in
training and in ``prinet evaluate``. A frame whose depth view holds no LiDAR point is encoded like any other
and flagged ``empty`` (whatever the run's cache did with such frames: the user asks for that instant too);
frames with no detection are skipped and counted by reason, never zero-filled (the tracker answers them).

Shapes: EdgeFrame.z (k,); y_img (3,); box (2,); target (3,) metres, NaN when unlabelled
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import Counter, deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prinet.data.frames import Sample
from prinet.data.mmaud import Dataset
from prinet.deploy.engine import Deployment, load_deployment
from prinet.fields import BATCH_FIELDS
from prinet.preprocess.cache import fields_of
from prinet.preprocess.dataset import batch_from_fields
from prinet.preprocess.sample import SampleProcessor, Skip
from prinet.train.records import read_run_record
from prinet.train.size_class import angular_size

PARTS = ("all", "train", "val", "test")


@dataclass(frozen=True)
class EdgeFrame:
    """One encoded frame: the results-CSV identity (sequence name, time), what goes on the wire (``empty``: no
    LiDAR point in its depth view), its label, the angle its box spans (rad; it stays on the edge: times the
    depth the server answers, the drone's size, :mod:`prinet.train.size_class`) and, for a run with a crop
    classifier, its class probabilities from the crops (C,) (``appearance``, at their weight; also edge-side,
    :mod:`prinet.train.crop_class`) and, where it reads the shade, its shade cues (9,) (``shade``: what a
    flight's shade evidence averages, :meth:`~prinet.models.shade.ShadeClassifier.log_evidence`)."""

    sequence: str
    t: float
    z: np.ndarray
    y_img: np.ndarray
    box: np.ndarray
    target: np.ndarray
    empty: bool = False
    angular_size: float = float("nan")
    appearance: np.ndarray | None = None
    shade: np.ndarray | None = None


def select_sequences(ds: Dataset, deployment: Deployment, part: str = "all") -> list:
    """The sequences of ``ds``; ``part`` keeps only those of that part of the run's split (``test``: the flights
    the run never trained on)."""
    if part not in PARTS:
        raise ValueError(f"--split: expected one of {list(PARTS)}, found {part!r}")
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
    return sequences


def select_samples(ds: Dataset, deployment: Deployment, part: str = "all") -> list[Sample]:
    """The paired samples of :func:`select_sequences` in sequence and time order."""
    config = _cache_config(deployment)
    sequences = select_sequences(ds, deployment, part)
    return [sample for seq in sequences for sample in seq.samples(config=config.pairing)]


#: A template row may lie this far outside its flight's sensor time span (beyond it, it is the wrong flight).
OUTSIDE_S = 60.0


@dataclass
class Queries:
    """What to answer: the samples to run the model on, the query times per sequence name, and for a template
    its rows in order (the sequence's folder name, the time, the name as the template wrote it)."""

    samples: list[Sample]
    times: dict[str, np.ndarray]
    rows: list[tuple[str, float, str]] | None = None


def plan_queries(
    ds: Dataset, deployment: Deployment, part: str = "all", template=None, every_frame: bool = False
) -> Queries:
    """The :class:`Queries` of a ``predict`` / ``edge`` run.

    - ``template`` (a results CSV path): exactly its rows; each sequence's samples are paired on its rows' times.
    - ``every_frame``: every camera frame of the chosen sequences (samples paired on the image times).
    - otherwise every labelled instant (ground-truth times; a sequence without labels: its paired frames).
    """
    from prinet.data.frames import IMAGE, LABEL

    pairing = _cache_config(deployment).pairing
    if template is not None:
        return _template_queries(ds, Path(template), pairing)
    samples, times = [], {}
    for seq in select_sequences(ds, deployment, part):
        ref_t = seq.timestamps(IMAGE) if every_frame else None
        found = seq.samples(config=pairing, ref_t=ref_t)
        samples += found
        if every_frame:
            times[seq.name] = ref_t
        elif seq.has_labels:
            times[seq.name] = seq.timestamps(LABEL)
        else:
            times[seq.name] = np.asarray([x.t for x in found], np.float64)
    return Queries(samples, times)


def _template_queries(ds: Dataset, path: Path, pairing) -> Queries:
    from prinet.data.frames import IMAGE
    from prinet.data.results import read_results_csv

    rows = read_results_csv(path)
    if not rows:
        raise ValueError(f"--template {path}: no rows (expected Sequence, Timestamp rows to answer)")
    by_name = {s.name: s for s in ds.sequences()}
    by_number = {s.number: s for s in ds.sequences() if s.number >= 0}
    seen: dict[tuple[str, float], int] = {}
    wanted: dict[str, list[float]] = {}
    spans: dict[str, np.ndarray] = {}
    for line, row in enumerate(rows, start=2):
        where = f"--template {path}:{line}"
        seq = by_name.get(row.sequence)
        if seq is None and row.sequence.startswith("seq") and row.sequence[3:].isdigit():
            seq = by_number.get(int(row.sequence[3:]))
        if seq is None:
            raise ValueError(f"{where}: sequence {row.sequence!r} is not in --data {ds.root}")
        key = (seq.name, row.timestamp)
        if key in seen:
            raise ValueError(f"{where}: duplicate of row {seen[key]} ({row.sequence} @ {row.timestamp!r})")
        seen[key] = line
        if seq.name not in spans:
            spans[seq.name] = seq.timestamps(IMAGE)
        span = spans[seq.name]
        if not len(span) or row.timestamp < span[0] - OUTSIDE_S or row.timestamp > span[-1] + OUTSIDE_S:
            what = f"{span[0]!r}..{span[-1]!r}" if len(span) else "no image"
            raise ValueError(f"{where}: time {row.timestamp!r} is far outside flight {seq.name} ({what})")
        wanted.setdefault(seq.name, []).append(row.timestamp)
    samples, times = [], {}
    for name, ts in wanted.items():
        times[name] = np.asarray(ts, np.float64)
        samples += by_name[name].samples(config=pairing, ref_t=np.unique(times[name]))
    order = [(seq_name, t, row.sequence) for (seq_name, t), row in zip(seen, rows)]
    return Queries(samples, times, order)


def _cache_config(deployment: Deployment):
    if deployment.cache_config is None:
        raise ValueError(
            f"--run {deployment.run}: its training cache's manifest.json is gone; "
            "pass --cache with a cache built by the same config"
        )
    return deployment.cache_config


class EdgePipeline:
    """Samples -> :class:`EdgeFrame` or :class:`Skip`; ``seconds`` sums each stage's wall time; ``classes``: the
    run's class ids, the order of the class probabilities the server answers with.

    :meth:`frames` preprocesses ``read_ahead`` samples in threads while the encoder runs (image decoding, most
    of a full-resolution frame's time, releases the GIL); the result does not depend on it: every stage is a
    function of its sample (the truth detector's jitter is seeded per frame) and frames come out in order.
    """

    def __init__(self, deployment: Deployment, calib, encoder, read_ahead: int = 2) -> None:
        config = _cache_config(deployment)
        _check_calib(deployment, calib)
        every_frame = dataclasses.replace(config.sample, require_points=False)
        self.processor = SampleProcessor(calib, every_frame, config.detector)
        self.camera = calib.left.rectified
        shapes = fields_of(config.sample)
        self.shapes = {f.name: shapes[f.name] for f in BATCH_FIELDS}
        self.encoder = encoder
        self.classes = deployment.classes
        self.crop = deployment.crop_classifier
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
        batch = batch_from_fields(fields)
        z, y_img = self.encoder(batch)
        self.seconds["encode"] += time.perf_counter() - t1
        box, angle = record.bbox[4:6].copy(), float(angular_size(record.bbox[None], self.camera)[0])
        appearance = shade = None
        if self.crop is not None:
            t2 = time.perf_counter()
            scores = self.crop.cue_scores(batch.left, batch.right, [angle])
            appearance = self.crop.combine(scores, ("crops",))[0].numpy()
            shade = scores["shade_cues"][0].numpy() if "shade_cues" in scores else None
            self.seconds["crop_classify"] += time.perf_counter() - t2
        name = sample.sequence.rsplit("/", 1)[-1]
        empty = record.n_points == 0
        return EdgeFrame(name, record.t, z[0], y_img[0], box, record.target, empty, angle, appearance, shade)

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
    run,
    data,
    cache=None,
    engine: str = "torch",
    onnx_dir=None,
    part: str = "all",
    template=None,
    every_frame: bool = False,
) -> tuple[Deployment, EdgePipeline, Queries]:
    """The run's deployment, an edge pipeline on ``engine`` for dataset ``data``, and what to answer
    (:func:`plan_queries`: its samples to process and the instants asked about)."""
    from prinet.data.mmaud import open_dataset
    from prinet.deploy.engine import edge_engine

    deployment = load_deployment(run, cache)
    ds = open_dataset(data)
    queries = plan_queries(ds, deployment, part, template, every_frame)
    pipeline = EdgePipeline(deployment, ds.calib, edge_engine(deployment, engine, onnx_dir))
    return deployment, pipeline, queries
