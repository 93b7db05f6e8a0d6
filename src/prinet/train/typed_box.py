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

A type's line is right on average, but each flight is off it, and by an amount that drifts along the flight:
the drone is seen at its own attitudes and heading, which turn slowly (the line's log-depth residual is 0.066 per
frame on the full-resolution held-out flights, and correlated 0.66 between frames 0.2 s apart, 0.13 at 1 s).
Where the flight's other frames hold LiDAR points they measured it: :class:`~prinet.train.flight_residuals.FlightResiduals` models the residual
as a Gaussian process in time (a flight's offset, a part that decays as ``exp(-dt / tau_s)``, each frame's own),
fitted by maximum likelihood on the training flights, and its prediction from the frames with a point (their
estimate's depth against the line at their box's size) shifts the line in log depth for the frames without one
(:meth:`TypedBox.flight_line`). A view emptied between frames that hold points is thus read near their depth;
one deep in a gap, by the flight's mean. A file from before it holds ``flight_k`` (the offset alone: the mean
residual shrunk by ``n / (n + flight_k)``, which the process reproduces exactly); one older still, no shift.
The process also says how sure the shift is at each view (:meth:`FlightResiduals.conditional`), so each view moves
towards the network by its own trust, ``L / (L + V)`` of that variance ``L`` and the network's ``V`` (fitted on the
validation flights beside the constant trust, which a file without ``V`` keeps), and carries its own sigma along
the ray into the tracks (:meth:`TypedBox.radial_scale`).

It is an answer of the flight, not of the frame: :func:`run_typed_box` fits it for a PRI-Net run with a switch
(``ModelConfig.empty_fallback``) and classes, kept in ``RUN/typed_box.json``. The evaluations and the sigma
calibration (through :func:`prinet.train.evaluate.run_answers`) apply it to the views the interference leaves
without a point, with each flight's decision under that interference; ``predict`` and ``edge``
(:mod:`prinet.deploy.instants`) to the frames without one before they enter the track, with the class their
track has decided.

Frames: ``bbox`` box vectors of the rectified left camera (eq. (6)); positions in the LiDAR frame.
Shapes: bbox (N, 8); class_ids (N,) int (an id not among ``classes``, e.g. -1: the line over every type); t (N,) s
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import invert, transform_points
from prinet.preprocess.cache import Cache
from prinet.storage import read_versioned_json, write_json
from prinet.train.baselines import BoxFit, box_size_px
from prinet.train.flight_residuals import FlightResiduals, fit_flight_residuals

TYPED_BOX_FILE = "typed_box.json"
FORMAT, VERSION = "prinet-typed-box", 1


@dataclass
class TypedBox:
    """Per class id of ``classes`` the ``(a, b)`` of ``log z = a + b log size_px`` (``coef`` (C, 2), fitted on
    that type's training samples; ``generic`` (2,) over every type, for an id it does not know), and ``trust``
    (3,): the answer is ``box + trust * (network - box)`` per rect-frame axis (0: the box line alone);
    ``residuals``: how the line's residual runs along a flight, what shifts a flight's line (see the module
    docstring; ``None``: no shift). With ``network_var`` (3,), each view's trust is its own, the shifted line's
    variance there over the sum of it and ``network_var`` (:meth:`weights`; the network's variance per axis in
    the line's log-depth units, fitted as the trust is): a view between frames with a point keeps to the line, one
    deep in a gap, or of a flight no point has seen, leans towards the network. ``reference_var``: the median
    variance of the answer so blended along the range (:meth:`blended_var`) over the views the trust was fitted on,
    the views the run's sigma along the ray is calibrated on; a view's sigma along its ray is that sigma times
    :meth:`radial_scale`."""

    classes: tuple[int, ...]
    coef: np.ndarray
    generic: np.ndarray
    trust: np.ndarray = field(default_factory=lambda: np.zeros(3))
    residuals: FlightResiduals | None = None
    network_var: np.ndarray | None = None
    reference_var: float | None = None

    def log_depth(self, size_px: np.ndarray, class_ids: np.ndarray) -> np.ndarray:
        """The type's line ``a + b log size_px``: the log depth of boxes ``size_px`` (N,). Shapes: -> (N,)."""
        a, b = self._coef(class_ids).T
        return a + b * np.log(np.asarray(size_px, np.float64))

    def flight_line(
        self,
        groups: np.ndarray,
        t: np.ndarray,
        seen: np.ndarray,
        class_ids: np.ndarray,
        size_px: np.ndarray,
        depth: np.ndarray,
        cumulative: bool = False,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Each row's flight shift in log depth and its variance, from one conditional of the ``residuals``
        (:meth:`FlightResiduals.conditional`) per group (flight): the prediction of the row's line residual from
        the other rows of its flight at times ``t`` that are ``seen`` (a LiDAR point; ``depth`` (N,) their
        estimate's depth, rect frame), against the line of the row's own class (a causal client's decision may
        change along the flight); ``cumulative``: from those before it (rows in time order), as a causal client
        knows them. The shift is 0 where no such row informs it; without ``residuals`` it is 0 and the variance
        ``None``. Shapes: groups, t, seen, class_ids, size_px, depth (N,) -> (N,), (N,) or None."""
        out = np.zeros(len(seen))
        if self.residuals is None:
            return out, None
        seen, groups, t = np.asarray(seen, bool), np.asarray(groups), np.asarray(t, np.float64)
        # given the line, a residual is linear in (1, log depth, log size): predict those, apply each row's line
        signals = np.zeros((len(seen), 3))
        signals[seen, 0] = 1.0
        signals[seen, 1] = np.log(np.maximum(np.asarray(depth, np.float64)[seen], 1e-3))
        signals[seen, 2] = np.log(np.asarray(size_px, np.float64)[seen])
        a, b = self._coef(class_ids).T  # each row's own line
        var = np.empty(len(seen))
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            mean, var[rows] = self.residuals.conditional(t[rows], seen[rows], signals[rows], cumulative)
            ones, log_d, log_s = mean.T
            out[rows] = log_d - a[rows] * ones - b[rows] * log_s
        return out, var

    def weights(self, line_var: np.ndarray | None, n: int) -> np.ndarray:
        """The trust of each of ``n`` views, (n, 3): ``line_var / (line_var + network_var)`` per axis with both,
        else ``trust``. Shapes: line_var (n,) or None -> (n, 3)."""
        if line_var is None or self.network_var is None:
            return np.broadcast_to(self.trust, (n, 3))
        line_var = np.asarray(line_var, np.float64)[:, None]
        return line_var / (line_var + self.network_var)

    def blended_var(self, line_var: np.ndarray) -> np.ndarray:
        """The variance in log depth of each view's answer along the range (the rect frame's z): the line's
        ``line_var`` and the network's ``network_var`` blended by :meth:`weights`, ``L V / (L + V)``, the variance of
        the best mix of two independent estimates. Shapes: (n,) -> (n,)."""
        line_var, v = np.asarray(line_var, np.float64), float(self.network_var[2])
        return line_var * v / (line_var + v)

    def radial_scale(self, line_var: np.ndarray | None, n: int) -> np.ndarray:
        """How many times its run's sigma along the ray each of ``n`` views' answers is off: ``sqrt(blended_var /
        reference_var)``, above 1 deep in a gap (the line forgets its flight's measured frames), below it between
        them; 1 without ``line_var``, ``network_var`` or ``reference_var``. Shapes: (n,) or None -> (n,)."""
        if line_var is None or self.network_var is None or self.reference_var is None:
            return np.ones(n)
        return np.sqrt(self.blended_var(line_var) / self.reference_var)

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
        line_var: np.ndarray | None = None,
    ) -> np.ndarray:
        """The answer on views without a point: the type's box position (shifted by its flight's ``shift``, (N,))
        moved towards the network's ``network_lidar`` by each view's trust (:meth:`weights` of its ``line_var``).
        Shapes: network_lidar (N, 3) -> (N, 3) LiDAR frame."""
        box = self.rect_position(bbox, class_ids, camera, shift)
        return self.towards(network_lidar, box, rect_from_lidar, line_var)

    def towards(
        self,
        network_lidar: np.ndarray,
        box_rect: np.ndarray,
        rect_from_lidar: np.ndarray,
        line_var: np.ndarray | None = None,
    ) -> np.ndarray:
        """Box positions ``box_rect`` (rect frame) moved towards ``network_lidar`` by each view's trust:
        :meth:`answer`. Shapes: (N, 3), (N, 3), line_var (N,) or None -> (N, 3) LiDAR frame."""
        network = transform_points(rect_from_lidar, np.asarray(network_lidar, np.float64))
        step = self.weights(line_var, len(box_rect)) * (network - box_rect)
        return transform_points(invert(rect_from_lidar), box_rect + step)

    def fit_trust(
        self,
        network_lidar: np.ndarray,
        bbox: np.ndarray,
        class_ids: np.ndarray,
        target_lidar: np.ndarray,
        camera: PinholeCamera,
        rect_from_lidar: np.ndarray,
        shift=0.0,
        line_var: np.ndarray | None = None,
    ) -> TypedBox:
        """Set ``trust`` to ``argmin_t ||y - (box + t (network - box))||^2`` per rect axis, clamped to [0, 1]
        (``box`` shifted by each flight's ``shift``, (N,)); with each view's ``line_var`` (N,) also
        ``network_var``, the same least squares over each view's own trust (:meth:`weights`), and
        ``reference_var``, the median :meth:`blended_var` of these views."""
        if len(bbox) == 0:
            raise ValueError("typed box: no validation sample to fit its trust on")
        box = self.rect_position(bbox, class_ids, camera, shift)
        network = transform_points(rect_from_lidar, np.asarray(network_lidar, np.float64))
        y = transform_points(rect_from_lidar, np.asarray(target_lidar, np.float64))
        step, miss = network - box, y - box
        self.trust = np.clip((step * miss).sum(0) / np.maximum((step**2).sum(0), 1e-12), 0.0, 1.0)
        self.network_var = self.reference_var = None
        if line_var is not None:
            line_var = np.asarray(line_var, np.float64)
            self.network_var = np.array(
                [_fit_network_var(line_var, step[:, a], miss[:, a]) for a in range(3)]
            )
            self.reference_var = float(np.median(self.blended_var(line_var)))
        return self

    def to_dict(self) -> dict:
        return (
            {
                "classes": list(self.classes),
                "coef": np.asarray(self.coef).tolist(),
                "generic": np.asarray(self.generic).tolist(),
                "trust": np.asarray(self.trust).tolist(),
            }
            | ({} if self.residuals is None else {"residuals": self.residuals.to_dict()})
            | ({} if self.network_var is None else {"network_var": np.asarray(self.network_var).tolist()})
            | ({} if self.reference_var is None else {"reference_var": self.reference_var})
        )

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
        if d.get("residuals") is not None:
            try:
                out.residuals = FlightResiduals.from_dict(d["residuals"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{where}: residuals: {exc}") from None
        elif d.get("flight_k") is not None:  # a file from before the drift: the flight's offset alone
            k = d["flight_k"]
            if not (isinstance(k, (int, float)) and np.isfinite(k) and k >= 0):
                raise ValueError(f"{where}: flight_k: expected a finite number >= 0, found {k}")
            out.residuals = FlightResiduals.shrinkage(float(k))
        if d.get("network_var") is not None:
            try:
                out.network_var = np.asarray(d["network_var"], np.float64).reshape(3)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}: network_var: {exc}") from None
            if not (np.isfinite(out.network_var).all() and (out.network_var > 0).all()):
                raise ValueError(
                    f"{where}: network_var: expected 3 finite numbers > 0, found {d['network_var']}"
                )
        ref = d.get("reference_var")
        if ref is not None:
            if not (isinstance(ref, (int, float)) and np.isfinite(ref) and ref > 0):
                raise ValueError(f"{where}: reference_var: expected a finite number > 0, found {ref}")
            out.reference_var = float(ref)
        return out


def _fit_network_var(line_var: np.ndarray, step: np.ndarray, miss: np.ndarray) -> float:
    """``argmin_v ||miss - line_var / (line_var + v) step||^2`` over ``v > 0``: a grid over twelve decades about
    the median ``line_var``, then the bounded minimum about its best. Shapes: (N,), (N,), (N,) -> ()."""

    def loss(log_v: float) -> float:
        w = line_var / (line_var + np.exp(log_v))
        return float(((miss - w * step) ** 2).sum())

    centre = np.log(max(float(np.median(line_var)), 1e-12))
    grid = centre + np.linspace(-6, 6, 241) * np.log(10)
    best = int(np.argmin([loss(g) for g in grid]))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    return float(np.exp(minimize_scalar(loss, bounds=(lo, hi), method="bounded").x))


def fit_typed_box(cache: Cache, train_indices: np.ndarray, classes) -> TypedBox:
    """The per-type lines of ``classes`` fitted on training samples ``train_indices`` of ``cache`` (their class
    ids and true depths); a class with fewer than 2 of them gets the line over every type. ``trust`` is 0;
    ``residuals`` fitted on the lines' residuals along the training flights (:func:`fit_flight_residuals`)."""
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
    box.residuals = fit_flight_residuals(resid, cache.sequences[train_indices], cache.t[train_indices])
    return box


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
        groups, t = cache.sequences[val], cache.t[val]
        shift, line_var = box.flight_line(groups, t, seen, ids, size_px, depth)
        box.fit_trust(network, rows["bbox"], ids, rows["target"], camera, rect_from_lidar, shift, line_var)
    write_json(path, {"format": FORMAT, "version": VERSION, "source": str(cache.root), **box.to_dict()})
    return box


__all__ = [
    "TYPED_BOX_FILE",
    "TypedBox",
    "fit_typed_box",
    "run_typed_box",
]
