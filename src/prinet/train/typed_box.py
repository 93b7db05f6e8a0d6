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

A type's line is right on average, but each flight is off it by its own few per cent (its drone seen at its own
attitudes and heading: the line's log-depth residual is 0.07 per frame and 0.03-0.05 per flight on the
full-resolution held-out flights). Where the flight's other frames hold LiDAR points, they measured it: the mean
residual of the flight's frames with a point (their estimate's depth against the line at their box's size), shrunk
by ``n / (n + flight_k)`` towards 0 (``flight_k`` the within- over the between-flight variance of the residuals on
the training flights), shifts the line in log depth for the flight's frames without one
(:meth:`TypedBox.flight_shifts`; a file from before it has no ``flight_k``, and no shift).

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
    (3,): the answer is ``box + trust * (network - box)`` per rect-frame axis (0: the box line alone);
    ``flight_k``: the shrinkage of a flight's own shift (see the module docstring; ``None``: no shift)."""

    classes: tuple[int, ...]
    coef: np.ndarray
    generic: np.ndarray
    trust: np.ndarray = field(default_factory=lambda: np.zeros(3))
    flight_k: float | None = None

    def log_depth(self, size_px: np.ndarray, class_ids: np.ndarray) -> np.ndarray:
        """The type's line ``a + b log size_px``: the log depth of boxes ``size_px`` (N,). Shapes: -> (N,)."""
        a, b = self._coef(class_ids).T
        return a + b * np.log(np.asarray(size_px, np.float64))

    def flight_shifts(
        self,
        groups: np.ndarray,
        seen: np.ndarray,
        class_ids: np.ndarray,
        size_px: np.ndarray,
        depth: np.ndarray,
        cumulative: bool = False,
    ) -> np.ndarray:
        """Each row's flight shift in log depth: over the other rows of its group (flight) that are ``seen`` (a
        LiDAR point; ``depth`` (N,) their estimate's depth, rect frame), ``sum(log depth - line) / (n + flight_k)``,
        the line that of the row's own class (a causal client's decision may change along the flight);
        ``cumulative``: over those up to it (rows in time order), as a causal client knows them. 0 without
        ``flight_k`` or such a row. Shapes: groups, seen, class_ids, size_px, depth (N,) -> (N,)."""
        out = np.zeros(len(seen))
        if self.flight_k is None or not np.any(seen):
            return out
        seen = np.asarray(seen, bool)
        log_d, log_s = np.zeros(len(seen)), np.zeros(len(seen))
        log_d[seen] = np.log(np.maximum(np.asarray(depth, np.float64)[seen], 1e-3))
        log_s[seen] = np.log(np.asarray(size_px, np.float64)[seen])
        a, b = self._coef(class_ids).T  # each row's own line
        groups = np.asarray(groups)
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            own = np.stack([seen[rows].astype(np.float64), log_d[rows], log_s[rows]])  # (3, M)
            sums = (
                np.cumsum(own, axis=1) if cumulative else np.repeat(own.sum(1, keepdims=True), len(rows), 1)
            )
            n, sum_d, sum_s = sums - own  # a row's own left out
            total = sum_d - n * a[rows] - b[rows] * sum_s  # sum over those rows of log depth - the row's line
            den = n + self.flight_k
            out[rows] = np.where(den > 0, total / np.maximum(den, 1e-12), 0.0)
        return out

    def _coef(self, class_ids: np.ndarray) -> np.ndarray:
        """(N, 2): each sample's line, the generic one for an id not among ``classes``."""
        class_ids = np.asarray(class_ids, np.int64)
        table = np.vstack([self.coef, self.generic])  # (C + 1, 2)
        col = np.full(len(class_ids), len(self.classes))
        for i, c in enumerate(self.classes):
            col[class_ids == c] = i
        return table[col]

    def rect_position(
        self, bbox: np.ndarray, class_ids: np.ndarray, camera: PinholeCamera, shift=0.0
    ) -> np.ndarray:
        """The box centre's ray at its type's depth (``shift`` (N,) in log depth: the flight's), rect frame.
        Shapes: -> (N, 3)."""
        bbox = np.asarray(bbox, np.float64)
        return self.centre_position(bbox[:, 4:6], box_size_px(bbox, camera), class_ids, camera, shift)

    def centre_position(
        self, centre: np.ndarray, size_px: np.ndarray, class_ids: np.ndarray, camera: PinholeCamera, shift=0.0
    ) -> np.ndarray:
        """:meth:`rect_position` of boxes given by their centres ``centre`` (N, 2) (divided by the image size, as
        the box vector's ``u_c, v_c``) and sizes ``size_px`` (N,) (:func:`~prinet.train.baselines.box_size_px`).
        Shapes: -> (N, 3)."""
        depth = np.exp(self.log_depth(size_px, class_ids) + shift)
        return camera.unproject(np.asarray(centre, np.float64) * (camera.width, camera.height), depth)

    def answer(
        self,
        network_lidar: np.ndarray,
        bbox: np.ndarray,
        class_ids: np.ndarray,
        camera: PinholeCamera,
        rect_from_lidar: np.ndarray,
        shift=0.0,
    ) -> np.ndarray:
        """The answer on views without a point: the type's box position (shifted by its flight's ``shift``, (N,))
        moved towards the network's ``network_lidar`` by ``trust``. Shapes: network_lidar (N, 3) -> (N, 3) LiDAR
        frame."""
        box = self.rect_position(bbox, class_ids, camera, shift)
        return self.towards(network_lidar, box, rect_from_lidar)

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
        shift=0.0,
    ) -> TypedBox:
        """Set ``trust`` to ``argmin_t ||y - (box + t (network - box))||^2`` per rect axis, clamped to [0, 1]
        (``box`` shifted by each flight's ``shift``, (N,))."""
        if len(bbox) == 0:
            raise ValueError("typed box: no validation sample to fit its trust on")
        box = self.rect_position(bbox, class_ids, camera, shift)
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
        } | ({} if self.flight_k is None else {"flight_k": float(self.flight_k)})

    @classmethod
    def from_dict(cls, d: dict, where: str) -> TypedBox:
        try:
            out = cls(
                tuple(int(c) for c in d["classes"]),
                np.asarray(d["coef"], np.float64).reshape(len(d["classes"]), 2),
                np.asarray(d["generic"], np.float64).reshape(2),
                np.asarray(d["trust"], np.float64).reshape(3),
                None if d.get("flight_k") is None else float(d["flight_k"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: not a typed box ({type(exc).__name__}: {exc})") from None
        if not (
            np.isfinite(out.coef).all() and np.isfinite(out.generic).all() and np.isfinite(out.trust).all()
        ):
            raise ValueError(f"{where}: a typed box with non-finite numbers")
        if out.flight_k is not None and not (np.isfinite(out.flight_k) and out.flight_k >= 0):
            raise ValueError(f"{where}: flight_k: expected a finite number >= 0, found {out.flight_k}")
        return out


def fit_typed_box(cache: Cache, train_indices: np.ndarray, classes) -> TypedBox:
    """The per-type lines of ``classes`` fitted on training samples ``train_indices`` of ``cache`` (their class
    ids and true depths); a class with fewer than 2 of them gets the line over every type. ``trust`` is 0;
    ``flight_k`` from the lines' residuals per training flight (:func:`flight_shrinkage`)."""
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
    box = TypedBox(tuple(int(c) for c in classes), coef.reshape(len(classes), 2), generic)
    depth = transform_points(cache.rect_from_lidar, target)[:, 2]
    resid = np.log(np.maximum(depth, 1e-3)) - box.log_depth(box_size_px(bbox, cache.rectified_left), ids)
    box.flight_k = flight_shrinkage(resid, cache.sequences[train_indices])
    return box


def flight_shrinkage(resid: np.ndarray, groups: np.ndarray) -> float | None:
    """``sigma_w^2 / sigma_b^2`` of residuals ``resid`` (N,) in flights ``groups`` (N,): the within-flight
    variance over the between-flight one (the variance of the flight means less what their own noise gives), so
    that a flight's mean residual over n rows is shrunk by ``n / (n + k)``; ``None`` under two flights or no
    between-flight variance left."""
    groups = np.asarray(groups)
    names, inverse, n = np.unique(groups, return_inverse=True, return_counts=True)
    if len(names) < 2 or len(resid) <= len(names):
        return None
    means = np.bincount(inverse, resid) / n
    within = float(((resid - means[inverse]) ** 2).sum() / (len(resid) - len(names)))
    between = float(means.var(ddof=1) - np.mean(within / n))
    return within / between if between > 0 else None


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
        model = load_model(run / "best.ckpt")
        network = predict_m(model, cache, val, EMPTIED, device=device)
        rows = cache.read(val, ("bbox", "target"))
        ids = cache.column("class_id").astype(np.int64)[val]
        camera, rect_from_lidar = cache.rectified_left, cache.rect_from_lidar
        # each flight's shift from its own frames with a point, as deployed (their network answers)
        depth = transform_points(rect_from_lidar, predict_m(model, cache, val, device=device))[:, 2]
        seen = cache.column("n_points")[val] > 0
        size_px = box_size_px(rows["bbox"], camera)
        shift = box.flight_shifts(cache.sequences[val], seen, ids, size_px, depth)
        box.fit_trust(network, rows["bbox"], ids, rows["target"], camera, rect_from_lidar, shift)
    write_json(path, {"format": FORMAT, "version": VERSION, "source": str(cache.root), **box.to_dict()})
    return box


__all__ = ["TYPED_BOX_FILE", "TypedBox", "fit_typed_box", "flight_shrinkage", "run_typed_box"]
