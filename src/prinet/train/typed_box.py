"""The box line of the drone's type: where a view holds no LiDAR point, the flight's class sets the depth.

A box gives the range only up to the drone's size, and MMAUD's types differ in size by 2.5x, so ``box_fit``
fitted over every type is a flat compromise (``log z = a + b log s`` with ``b`` near -0.4 where one type gives
-0.9; docs/accuracy.md, "Regimes"). Fitted per type it is the closed form of a known drone: on the full-resolution
held-out flights 0.95-1.1 m against ``box_fit``'s 1.8-3.5 m, on every part of the split. A frame without a point
cannot tell its type (its crop alone is right on 62-73 % of the frames, and a wrong big-or-small guess costs
metres), but its flight can: the class decided from the flight's frames with points (their size times the depth
the LiDAR measured, and their crops; 16 of 16 flights on that seed). :class:`TypedBox` holds the per-type lines
and answers such a frame with its flight's line, moved towards the network's own answer by ``trust`` (per axis of
the rectified camera frame, the least-squares factor on the validation flights, clamped to [0, 1], as the image
head's trust is: :func:`prinet.train.prior.fit_image_trust`).

It is an answer of the flight, not of the frame: :func:`run_typed_box` fits it for a PRI-Net run with a switch
(``ModelConfig.empty_fallback``) and classes, kept in ``RUN/typed_box.json``. The evaluations and the sigma
calibration (through :func:`prinet.train.evaluate.run_answers`) apply it to the views the interference leaves
without a point, with each flight's decision under that interference; ``predict`` and ``edge``
(:mod:`prinet.deploy.instants`) to the frames without one before they enter the track, with the class their
track has decided.

Frames: ``bbox`` box vectors of the rectified left camera (eq. (6)); positions in the LiDAR frame.
Shapes: bbox (N, 8); class_ids (N,) int (an id not among ``classes``, e.g. -1: the line over every type)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import invert, transform_points
from prinet.preprocess.cache import Cache
from prinet.storage import read_versioned_json, write_json
from prinet.train.baselines import BoxFit, box_size_px

TYPED_BOX_FILE = "typed_box.json"
FORMAT, VERSION = "prinet-typed-box", 1


@dataclass
class TypedBox:
    """Per class id of ``classes`` the ``(a, b)`` of ``log z = a + b log size_px`` (``coef`` (C, 2), fitted on
    that type's training samples; ``generic`` (2,) over every type, for an id it does not know), and ``trust``
    (3,): the answer is ``box + trust * (network - box)`` per rect-frame axis (0: the box line alone)."""

    classes: tuple[int, ...]
    coef: np.ndarray
    generic: np.ndarray
    trust: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def _coef(self, class_ids: np.ndarray) -> np.ndarray:
        """(N, 2): each sample's line, the generic one for an id not among ``classes``."""
        class_ids = np.asarray(class_ids, np.int64)
        table = np.vstack([self.coef, self.generic])  # (C + 1, 2)
        col = np.full(len(class_ids), len(self.classes))
        for i, c in enumerate(self.classes):
            col[class_ids == c] = i
        return table[col]

    def rect_position(self, bbox: np.ndarray, class_ids: np.ndarray, camera: PinholeCamera) -> np.ndarray:
        """The box centre's ray at its type's depth, rect frame. Shapes: -> (N, 3)."""
        bbox = np.asarray(bbox, np.float64)
        return self.centre_position(bbox[:, 4:6], box_size_px(bbox, camera), class_ids, camera)

    def centre_position(
        self, centre: np.ndarray, size_px: np.ndarray, class_ids: np.ndarray, camera: PinholeCamera
    ) -> np.ndarray:
        """:meth:`rect_position` of boxes given by their centres ``centre`` (N, 2) (divided by the image size, as
        the box vector's ``u_c, v_c``) and sizes ``size_px`` (N,) (:func:`~prinet.train.baselines.box_size_px`).
        Shapes: -> (N, 3)."""
        a, b = self._coef(class_ids).T
        depth = np.exp(a + b * np.log(np.asarray(size_px, np.float64)))
        return camera.unproject(np.asarray(centre, np.float64) * (camera.width, camera.height), depth)

    def answer(
        self,
        network_lidar: np.ndarray,
        bbox: np.ndarray,
        class_ids: np.ndarray,
        camera: PinholeCamera,
        rect_from_lidar: np.ndarray,
    ) -> np.ndarray:
        """The answer on views without a point: the type's box position moved towards the network's
        ``network_lidar`` by ``trust``. Shapes: network_lidar (N, 3) -> (N, 3) LiDAR frame."""
        return self.towards(network_lidar, self.rect_position(bbox, class_ids, camera), rect_from_lidar)

    def towards(
        self, network_lidar: np.ndarray, box_rect: np.ndarray, rect_from_lidar: np.ndarray
    ) -> np.ndarray:
        """Box positions ``box_rect`` (rect frame) moved towards ``network_lidar`` by ``trust``: :meth:`answer`.
        Shapes: (N, 3), (N, 3) -> (N, 3) LiDAR frame."""
        network = transform_points(rect_from_lidar, np.asarray(network_lidar, np.float64))
        return transform_points(invert(rect_from_lidar), box_rect + self.trust * (network - box_rect))

    def fit_trust(
        self,
        network_lidar: np.ndarray,
        bbox: np.ndarray,
        class_ids: np.ndarray,
        target_lidar: np.ndarray,
        camera: PinholeCamera,
        rect_from_lidar: np.ndarray,
    ) -> TypedBox:
        """Set ``trust`` to ``argmin_t ||y - (box + t (network - box))||^2`` per rect axis, clamped to [0, 1]."""
        if len(bbox) == 0:
            raise ValueError("typed box: no validation sample to fit its trust on")
        box = self.rect_position(bbox, class_ids, camera)
        network = transform_points(rect_from_lidar, np.asarray(network_lidar, np.float64))
        y = transform_points(rect_from_lidar, np.asarray(target_lidar, np.float64))
        step = network - box
        self.trust = np.clip((step * (y - box)).sum(0) / np.maximum((step**2).sum(0), 1e-12), 0.0, 1.0)
        return self

    def to_dict(self) -> dict:
        return {
            "classes": list(self.classes),
            "coef": np.asarray(self.coef).tolist(),
            "generic": np.asarray(self.generic).tolist(),
            "trust": np.asarray(self.trust).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, where: str) -> TypedBox:
        try:
            out = cls(
                tuple(int(c) for c in d["classes"]),
                np.asarray(d["coef"], np.float64).reshape(len(d["classes"]), 2),
                np.asarray(d["generic"], np.float64).reshape(2),
                np.asarray(d["trust"], np.float64).reshape(3),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: not a typed box ({type(exc).__name__}: {exc})") from None
        if not (
            np.isfinite(out.coef).all() and np.isfinite(out.generic).all() and np.isfinite(out.trust).all()
        ):
            raise ValueError(f"{where}: a typed box with non-finite numbers")
        return out


def fit_typed_box(cache: Cache, train_indices: np.ndarray, classes) -> TypedBox:
    """The per-type lines of ``classes`` fitted on training samples ``train_indices`` of ``cache`` (their class
    ids and true depths); a class with fewer than 2 of them gets the line over every type. ``trust`` is 0."""
    rows = cache.read(train_indices, ("bbox", "target"))
    bbox, target = rows["bbox"].astype(np.float64), rows["target"].astype(np.float64)
    ids = cache.column("class_id").astype(np.int64)[train_indices]
    line = BoxFit(cache.rectified_left, cache.rect_from_lidar)
    generic = line.fit(bbox, target).coef.copy()
    coef = np.stack(
        [
            line.fit(bbox[ids == c], target[ids == c]).coef.copy() if (ids == c).sum() >= 2 else generic
            for c in classes
        ]
    )
    return TypedBox(tuple(int(c) for c in classes), coef.reshape(len(classes), 2), generic)


def run_typed_box(
    run: str | Path, classes, cache: Cache | str | Path | None = None, device: str = "cpu"
) -> TypedBox:
    """The run's :class:`TypedBox`: ``RUN/typed_box.json``, or fitted now on the run's training flights of
    ``cache`` (default: the run's training cache; its lines) and validation flights (its trust, over the run's
    answers with every depth view emptied, each flight's true class) and written there."""
    from prinet.train.checkpoint import load_model
    from prinet.train.data import open_run_cache, part_indices
    from prinet.train.evaluate import predict_m
    from prinet.train.prior import EMPTIED
    from prinet.train.records import read_run_record

    run, classes = Path(run), tuple(int(c) for c in classes)
    path = run / TYPED_BOX_FILE
    if path.is_file():
        box = TypedBox.from_dict(read_versioned_json(path, FORMAT, VERSION), str(path))
        if box.classes != classes:
            raise ValueError(f"{path}: classes {list(box.classes)}, the run's are {list(classes)}")
        return box
    if isinstance(cache, Cache):
        split = read_run_record(run).split
    else:
        record, cache = open_run_cache(run, cache, TYPED_BOX_FILE, "fit its box line per type")
        split = record.split
    box = fit_typed_box(cache, part_indices(cache, split, "train"), classes)
    val = part_indices(cache, split, "val")
    if len(val):
        network = predict_m(load_model(run / "best.ckpt"), cache, val, EMPTIED, device=device)
        rows = cache.read(val, ("bbox", "target"))
        ids = cache.column("class_id").astype(np.int64)[val]
        box.fit_trust(network, rows["bbox"], ids, rows["target"], cache.rectified_left, cache.rect_from_lidar)
    write_json(path, {"format": FORMAT, "version": VERSION, "source": str(cache.root), **box.to_dict()})
    return box


__all__ = ["TYPED_BOX_FILE", "TypedBox", "fit_typed_box", "run_typed_box"]
