"""Per-frame uncertainty: a per-axis standard deviation for every estimate, calibrated on the validation flights.

A frame's error depends mostly on two things the deployed edge and server both know: whether its depth view
held a LiDAR point (with one the depth branch measures the range, 0.1 m; without, only the image speaks, metres)
and how far the drone is (the box shrinks and the LiDAR thins with range). So the sigma of an estimate is a
table over those regimes, filled from the run's own validation predictions (flights it never trained on), as its
client answers them (:func:`prinet.train.evaluate.run_answers`: the empty views by their flight's box line where
the run answers so): ``points`` / ``no_points`` x range bins of the *predicted* range (the truth is not known at
run time).

The per-bin scale is chosen so that the fractions of errors within 1 and 2 sigma are those of a Gaussian where
possible: ``max(q68, q95 / 2)`` of ``|error|`` per axis, with q68 / q95 the 68.27 / 95.45 % quantiles. The RMS
would be the Kalman filter's textbook choice, but the errors are heavy-tailed (a few wrong boxes), so the RMS
puts 80-90 % of the errors inside 1 sigma; the quantile pair keeps the core calibrated and the tails covered,
which is what the tracker's gate and its weights need (measured in docs/accuracy.md, "Uncertainty").
A bin with fewer than :data:`MIN_BIN` samples takes its regime's pooled value; a regime with none (a run trained
on a cache that skipped the no-point samples) takes the validation RMS of predicting the training mean, the
ceiling: an honest "I do not know" rather than a confident guess. The same pair (the training mean position,
that RMS) is the table's ``prior``: the answer for a flight in which no frame could be answered at all.

An image-only estimate's error is not the same on every axis: the box's centre gives the bearing to a few
centimetres, its size the range to metres (docs/accuracy.md, "Every instant"). So for the ``no_points`` regime the
table also holds that error along and across the ray from the camera (:class:`RaySigma`, same range bins, same
quantile pair), which :meth:`SigmaTable.ray_cov` turns into a full covariance: the track fuses an image-only frame
it does not take in by it (:mod:`prinet.deploy.instants`), the bearing it can trust and not the range.

The table is written to ``RUN/uncertainty.json`` the first time a run is deployed or evaluated (atomically)
and read back after (a table written before :class:`RaySigma` reads without it: delete the file to calibrate it).

Shapes: pos (B, 3) m; empty (B,) bool; sigma (B, 3) m
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from prinet.geometry.se3 import invert
from prinet.storage import read_versioned_json, write_json

log = logging.getLogger(__name__)

UNCERTAINTY_FILE = "uncertainty.json"
FORMAT, VERSION = "prinet-uncertainty", 1
RANGE_EDGES_M = (0.0, 10.0, 20.0, 30.0, float("inf"))
MIN_BIN = 20
REGIMES = ("points", "no_points")


def sigma_scale(err: np.ndarray) -> np.ndarray:
    """The per-axis scale ``max(q68, q95 / 2)`` of errors ``err`` (N, 3) (see the module docstring) -> (3,)."""
    a = np.abs(np.asarray(err, np.float64))
    q68, q95 = np.quantile(a, [0.6827, 0.9545], axis=0)
    return np.maximum(q68, q95 / 2.0)


def ray_parts(err: np.ndarray, pred: np.ndarray, centre_m) -> tuple[np.ndarray, np.ndarray]:
    """Errors ``err`` (N, 3) of estimates ``pred`` (N, 3) split along the ray from ``centre_m`` (3,) through each
    estimate and across it (two orthonormal directions). Shapes: -> radial (N,), lateral (N, 2)."""
    err, u = np.asarray(err, np.float64), _unit_rays(pred, centre_m)
    a = np.where(np.abs(u[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])  # not parallel to u
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    return (err * u).sum(1), np.stack([(err * e1).sum(1), (err * e2).sum(1)], axis=1)


def _unit_rays(pred: np.ndarray, centre_m) -> np.ndarray:
    d = np.asarray(pred, np.float64).reshape(-1, 3) - np.asarray(centre_m, np.float64)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)


@dataclass(frozen=True)
class RaySigma:
    """The sigma [m] of an estimate without a LiDAR point along its ray from the camera centre ``centre_m`` (3,)
    (LiDAR frame; ``radial_m``) and across it (``lateral_m``, either direction), one per range bin of the table."""

    centre_m: tuple[float, float, float]
    radial_m: tuple[float, ...]
    lateral_m: tuple[float, ...]


@dataclass(frozen=True)
class SigmaTable:
    """Per-axis sigma [m] per regime and range bin; ``counts`` the validation samples behind each cell;
    ``prior_m`` / ``prior_sigma_m`` the answer where nothing was estimated (the training mean, the ceiling)."""

    edges_m: tuple[float, ...]
    sigma_m: dict[str, tuple[tuple[float, float, float], ...]]  # regime -> one (3,) per bin
    counts: dict[str, tuple[int, ...]]
    prior_m: tuple[float, float, float]
    prior_sigma_m: tuple[float, float, float]
    source: str = ""
    ray: RaySigma | None = None  # the no_points regime along / across the ray (None: a table from before it)

    def __call__(self, pos: np.ndarray, empty: np.ndarray) -> np.ndarray:
        """Sigma (B, 3) of estimates ``pos`` (B, 3) whose depth views were ``empty`` (B,)."""
        pos = np.asarray(pos, np.float64).reshape(-1, 3)
        empty = np.asarray(empty, bool).reshape(-1)
        if len(empty) != len(pos):
            raise ValueError(f"sigma: {len(pos)} positions but {len(empty)} empty flags")
        b = _range_bins(pos, self.edges_m)
        out = np.empty((len(pos), 3), np.float64)
        for regime, mask in (("points", ~empty), ("no_points", empty)):
            table = np.asarray(self.sigma_m[regime], np.float64)  # (bins, 3)
            out[mask] = table[b[mask]]
        return out.astype(np.float32)

    def ray_cov(self, pos: np.ndarray, radial_scale: np.ndarray | None = None) -> np.ndarray:
        """The covariance [m^2] of estimates ``pos`` (B, 3) without a LiDAR point: ``radial^2 u u^T + lateral^2
        (I - u u^T)``, ``u`` the unit ray from the camera through each (:class:`RaySigma`), ``radial`` times each
        one's ``radial_scale`` (B,) where given (:meth:`prinet.train.typed_box.TypedBox.radial_scale`). Shapes:
        -> (B, 3, 3)."""
        if self.ray is None:
            raise ValueError(f"sigma table {self.source!r}: no sigma along the ray (calibrated before it)")
        pos = np.asarray(pos, np.float64).reshape(-1, 3)
        b = _range_bins(pos, self.edges_m)
        u = _unit_rays(pos, self.ray.centre_m)
        uu = u[:, :, None] * u[:, None, :]
        radial, lateral = np.asarray(self.ray.radial_m)[b], np.asarray(self.ray.lateral_m)[b]
        if radial_scale is not None:
            radial = radial * np.asarray(radial_scale, np.float64).reshape(-1)
        return radial[:, None, None] ** 2 * uu + lateral[:, None, None] ** 2 * (np.eye(3) - uu)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["edges_m"] = [e if np.isfinite(e) else None for e in self.edges_m]
        if self.ray is None:
            del d["ray"]
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str) -> SigmaTable:
        try:
            edges = tuple(float("inf") if e is None else float(e) for e in d["edges_m"])
            n = len(edges) - 1
            sigma = {r: tuple(tuple(float(v) for v in row) for row in d["sigma_m"][r]) for r in REGIMES}
            counts = {r: tuple(int(c) for c in d["counts"][r]) for r in REGIMES}
            prior = tuple(float(v) for v in d["prior_m"])
            prior_sigma = tuple(float(v) for v in d["prior_sigma_m"])
            ray = d.get("ray")
            if ray is not None:
                ray = RaySigma(
                    tuple(float(v) for v in ray["centre_m"]),  # type: ignore[arg-type]
                    tuple(float(v) for v in ray["radial_m"]),
                    tuple(float(v) for v in ray["lateral_m"]),
                )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: not an uncertainty table ({type(exc).__name__}: {exc})") from None
        for r in REGIMES:
            rows = np.asarray(sigma[r])
            if rows.shape != (n, 3) or not (np.isfinite(rows).all() and (rows > 0).all()):
                raise ValueError(f"{where}: sigma_m.{r}: expected {n} rows of 3 positive numbers")
        if len(prior) != 3 or len(prior_sigma) != 3 or not all(v > 0 for v in prior_sigma):
            raise ValueError(f"{where}: prior_m / prior_sigma_m: expected 3 numbers each, sigmas > 0")
        if ray is not None:
            parts = np.asarray([ray.radial_m, ray.lateral_m])
            if (
                len(ray.centre_m) != 3
                or parts.shape != (2, n)
                or not (np.isfinite(parts).all() and (parts > 0).all())
            ):
                raise ValueError(
                    f"{where}: ray: expected a centre of 3 numbers and {n} positive sigmas on each side"
                )
        source = str(d.get("source", ""))
        return cls(edges, sigma, counts, prior, prior_sigma, source, ray)  # type: ignore[arg-type]


def calibrate_sigma(
    pred: np.ndarray,
    target: np.ndarray,
    empty: np.ndarray,
    prior_m: np.ndarray,
    fallback_m: np.ndarray | None = None,
    edges_m: tuple[float, ...] = RANGE_EDGES_M,
    source: str = "",
) -> SigmaTable:
    """The :class:`SigmaTable` of predictions ``pred`` (N, 3) against ``target`` (N, 3), regimes by ``empty`` (N,);
    ``prior_m`` (3,) the training mean and ``fallback_m`` (3,) the RMS of predicting it (default: on ``target``),
    which stands in for a regime without samples (see the module docstring)."""
    pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    if fallback_m is None:
        fallback_m = np.sqrt(np.mean((target - np.asarray(prior_m, np.float64)) ** 2, axis=0))
    empty = np.asarray(empty, bool)
    err = pred - target
    b = _range_bins(pred, edges_m)

    def scale_of(cell):
        return sigma_scale(err[cell])

    sigma, counts = {}, {}
    for regime, mask in (("points", ~empty), ("no_points", empty)):
        pooled = scale_of(mask) if mask.sum() >= MIN_BIN else np.asarray(fallback_m, np.float64)
        sigma[regime] = _per_bin(scale_of, mask, b, len(edges_m) - 1, pooled)
        counts[regime] = tuple(int(c) for c in np.bincount(b[mask], minlength=len(edges_m) - 1))
    prior = tuple(float(v) for v in prior_m)
    prior_sigma = tuple(float(max(v, 1e-3)) for v in fallback_m)
    return SigmaTable(tuple(edges_m), sigma, counts, prior, prior_sigma, source)  # type: ignore[arg-type]


def calibrate_ray(
    pred: np.ndarray, target: np.ndarray, centre_m, edges_m: tuple[float, ...] = RANGE_EDGES_M
) -> RaySigma | None:
    """The :class:`RaySigma` of image-only predictions ``pred`` (N, 3) against ``target`` (N, 3) about the camera
    centre ``centre_m`` (3,, LiDAR frame), per range bin as :func:`calibrate_sigma` does; ``None`` under
    :data:`MIN_BIN` predictions."""
    pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    if len(pred) < MIN_BIN:
        return None
    radial, lateral = ray_parts(pred - target, pred, centre_m)

    def scale_of(cell):  # either lateral direction is a sample of the one lateral scale
        return sigma_scale(radial[cell, None])[0], sigma_scale(lateral[cell].reshape(-1, 1))[0]

    every = np.ones(len(pred), bool)
    rows = _per_bin(scale_of, every, _range_bins(pred, edges_m), len(edges_m) - 1, scale_of(every))
    centre = tuple(float(v) for v in centre_m)
    return RaySigma(centre, tuple(r for r, _ in rows), tuple(lat for _, lat in rows))  # type: ignore[arg-type]


def _range_bins(pred: np.ndarray, edges_m) -> np.ndarray:
    rng = np.linalg.norm(pred, axis=1)
    return np.clip(np.searchsorted(edges_m, rng, side="right") - 1, 0, len(edges_m) - 2)


def _per_bin(scale_of, mask: np.ndarray, bins: np.ndarray, n_bins: int, pooled) -> tuple:
    """``scale_of(cell)`` of each of the ``n_bins`` range bins' part of ``mask``, ``pooled`` in a bin under
    MIN_BIN samples."""
    cells = (mask & (bins == i) for i in range(n_bins))
    return tuple(
        tuple(float(max(v, 1e-3)) for v in (scale_of(cell) if cell.sum() >= MIN_BIN else pooled))
        for cell in cells
    )


def coverage(pred: np.ndarray, target: np.ndarray, sigma: np.ndarray) -> dict:
    """Fractions of errors within 1 and 2 sigma, per axis, and the count: the calibration figures."""
    z = np.abs(np.asarray(pred, np.float64) - np.asarray(target, np.float64)) / np.asarray(sigma, np.float64)
    out = {"count": int(len(z))}
    for k in (1, 2):
        within = (z <= k).mean(axis=0) if len(z) else np.full(3, np.nan)
        out[f"within_{k}sigma"] = {a: float(v) for a, v in zip("xyz", within)}
    return out


def run_sigma_table(run: str | Path, cache: str | Path | None = None, write: bool = True) -> SigmaTable:
    """The run's :class:`SigmaTable`: ``RUN/uncertainty.json``, or calibrated now on the run's validation flights
    (of ``cache``, default the run's training cache) and written there."""
    run = Path(run)
    path = run / UNCERTAINTY_FILE
    if path.is_file():
        return SigmaTable.from_dict(read_versioned_json(path, FORMAT, VERSION), str(path))
    from prinet.train.checkpoint import BEST, load_model
    from prinet.train.data import open_run_cache, part_indices
    from prinet.train.evaluate import image_only_answers, run_answers

    to = "calibrate the per-frame sigma on the validation flights"
    record, cache_obj = open_run_cache(run, cache, UNCERTAINTY_FILE, to)
    part = "val" if record.split.sequences("val") else "test"
    indices = part_indices(cache_obj, record.split, part)
    target = cache_obj.target[indices].astype(np.float64)
    empty = cache_obj.column("n_points")[indices] == 0
    train = part_indices(cache_obj, record.split, "train")
    loaded = load_model(run / BEST)
    answers = run_answers(run, loaded, cache_obj, train, indices, empty)
    pred = answers.position  # as the client
    train_mean = cache_obj.target[train].astype(np.float64).mean(0)
    table = calibrate_sigma(pred, target, empty, train_mean, source=f"{part} split of {cache_obj.root}")
    # along and across the ray: on every view of the part with its depth view emptied (a few have none of
    # their own), answered as the client answers an empty view
    image_only = image_only_answers(loaded, cache_obj, train, indices, answers, empty)
    centre = invert(cache_obj.rect_from_lidar)[:3, 3]  # the rectified left camera's centre, LiDAR frame
    table = replace(table, ray=calibrate_ray(image_only, target, centre))
    if part != "val":
        log.warning("%s: no validation flights; sigma calibrated on the %s split", run, part)
    if write:
        write_json(path, {"format": FORMAT, "version": VERSION, **table.to_dict()})
    return table


__all__ = [
    "RANGE_EDGES_M",
    "RaySigma",
    "UNCERTAINTY_FILE",
    "SigmaTable",
    "calibrate_ray",
    "calibrate_sigma",
    "coverage",
    "ray_parts",
    "run_sigma_table",
    "sigma_scale",
]
