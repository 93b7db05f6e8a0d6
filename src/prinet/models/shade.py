"""The shade classifier: the drone's type from how dark it shows against its sky (beyond the paper; MMAUD's class).

Seen from below, a drone is its shadowed underside against the sky. The Mavic 3 (a grey shell) and the Phantom 4
(a white one) are 11 % apart in size, which the size classifier cannot always tell, and about 3x apart in the
light their undersides return; the crop classifier (:mod:`prinet.models.crop_class`) learns that from the
crops' absolute levels, which the sky's brightness and the exposure rescale from flight to flight. The ratio of
the drone's darkest level to its sky's does not depend on those, but it does on the sky itself: a cloud is
brighter than the clear sky while the underside is lit the same, so its ratio to a grey sky falls. The sky's
colour tells which sky it is (a clear one is blue, a cloud grey), so the classifier reads the ratio *given* the
sky's colour and the box's size (a smaller drone mixes more sky into its darkest pixel).

:func:`shade_cues` measures, per view and channel, the log ratio of the darkest level of the crop's central half
(its darkest 3 x 3 mean and the mean of its darkest 5 % of pixels) to the median of its outer ring (the sky),
the two views averaged: 6 ``features``; and 3 ``covariates``: the box's log angular size and the sky's log
red / blue and green / blue. :class:`ShadeClassifier` is one Gaussian per class in the features, its mean
linear in the covariates, its spread shared by the classes: the spread of a flight's mean (what a flight shares:
its sky, its yaw) plus that of its frames around it. Fitted in closed form on training flights
(:func:`prinet.train.crop_class.fit_shade_classifier`), weighed beside the size and the crops on the validation
flights, and kept in the crop classifier's file. Over a flight the evidence is that of its frames' mean cues
(:meth:`ShadeClassifier.log_evidence`): their own noise averages out, what they share does not, as for the size
(:meth:`prinet.train.size_class.SizeClassifier.posterior`). Measured in docs/accuracy.md, "Classification".

Shapes: left, right (B, 3, H, W) float in [0, 1]; angle (B,) rad -> features (B, 6), covariates (B, 3);
log-likelihoods and probabilities (B, C) in the order of ``classes``
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

N_FEATURES, N_COVARIATES = 6, 3
#: A frame's shade cues side by side: its features, then its covariates (:meth:`ShadeClassifier.log_evidence`).
N_CUES = N_FEATURES + N_COVARIATES
#: The darkest fraction of the central pixels whose mean is the second feature.
DARKEST = 0.05
#: Levels below this (of 1) are read as this: an 8-bit image has no darker step.
FLOOR = 0.5 / 255
#: The smallest spread (log ratio) the likelihood divides by, per feature: a feature constant in training (a
#: synthetic sky) would otherwise make a singular covariance and near-certain decisions.
MIN_SD = 0.01


def _box_mean3(x: np.ndarray) -> np.ndarray:
    """The 3 x 3 mean of every interior pixel. Shapes: (B, C, H, W) -> (B, C, H - 2, W - 2)."""
    h, w = x.shape[-2:]
    return sum(x[..., i : h - 2 + i, j : w - 2 + j] for i in range(3) for j in range(3)) / 9.0


def _view_cues(view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel: the log ratios of the darkest 3 x 3 mean and of the darkest 5 % mean of the central half to
    the sky (the outer ring's median), and the sky's log level. Pixels black in every channel are missing
    (outside the image, or Table II's occlusion squares): they count as sky. Shapes: (B, 3, H, W) -> (B, 3, 2),
    (B, 3)."""
    B, C, H, W = view.shape
    missing = view.max(axis=1, keepdims=True) <= 0  # (B, 1, H, W)
    ring = np.ones((H, W), bool)
    edge_h, edge_w = max(1, H // 10), max(1, W // 10)
    ring[edge_h:-edge_h, edge_w:-edge_w] = False
    in_ring = np.where(missing[:, :, ring], np.nan, view[:, :, ring])  # (B, C, R)
    with warnings.catch_warnings():  # an all-NaN row (a view without a pixel) is answered NaN: unknown
        warnings.simplefilter("ignore", RuntimeWarning)
        sky = np.nanmedian(in_ring, axis=2)  # (B, C)
        no_ring = np.isnan(sky).any(axis=1)  # the ring all missing: the sky is the median of what is left
        if no_ring.any():
            rest = np.where(missing[no_ring], np.nan, view[no_ring]).reshape(int(no_ring.sum()), C, -1)
            sky[no_ring] = np.nanmedian(rest, axis=2)
    filled = np.where(missing, np.nan_to_num(sky, nan=1.0)[:, :, None, None], view)
    qh, qw = H // 4, W // 4
    centre = filled[:, :, qh : H - qh, qw : W - qw]  # (B, C, H/2, W/2)
    darkest3 = _box_mean3(centre).reshape(B, C, -1).min(axis=2)
    flat = np.sort(centre.reshape(B, C, -1), axis=2)
    darkest_frac = flat[:, :, : max(1, int(DARKEST * flat.shape[2]))].mean(axis=2)
    log_sky = np.log(np.maximum(sky, FLOOR))  # NaN stays NaN: a view without a pixel
    ratios = np.stack([np.log(np.maximum(darkest3, FLOOR)), np.log(np.maximum(darkest_frac, FLOOR))], axis=2)
    return ratios - log_sky[:, :, None], log_sky


def shade_cues(left: np.ndarray, right: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shade ``features`` and ``covariates`` of stereo crops whose boxes span ``angle`` (rad): see the module
    docstring. A row is NaN where a view has no pixel or the angle is unknown.
    Shapes: (B, 3, H, W), (B, 3, H, W), (B,) -> (B, 6), (B, 3)."""
    left, right = np.asarray(left, np.float64), np.asarray(right, np.float64)
    if left.ndim != 4 or left.shape != right.shape or left.shape[1] != 3:
        raise ValueError(
            f"shade cues: expected left and right crops (B, 3, H, W) of one shape, found {left.shape} and "
            f"{right.shape}"
        )
    angle = np.asarray(angle, np.float64).reshape(-1)
    if angle.shape != (len(left),):
        raise ValueError(f"shade cues: expected one angle per crop ({len(left)}), found {angle.shape}")
    (ratio_l, sky_l), (ratio_r, sky_r) = _view_cues(left), _view_cues(right)
    features = ((ratio_l + ratio_r) / 2).reshape(len(left), N_FEATURES)  # (B, 6): r, g, b x darkest 3x3, 5 %
    sky = (sky_l + sky_r) / 2  # (B, 3) log levels
    with np.errstate(divide="ignore", invalid="ignore"):
        log_angle = np.log(np.where(angle > 0, angle, np.nan))
    covariates = np.column_stack([log_angle, sky[:, 0] - sky[:, 2], sky[:, 1] - sky[:, 2]])
    return features, covariates


@dataclass
class ShadeClassifier:
    """One Gaussian per class of ``classes`` in the shade features: mean ``[1, covariates - centre] @ coef[c]``
    (``coef`` (C, 4, 6)), covariance ``flight_cov + frame_cov`` (6, 6; shared by the classes; at least :data:`MIN_SD` per feature); its
    log-likelihoods times ``weight`` (fitted beside the size; 0: it says nothing)."""

    classes: tuple[int, ...]
    centre: np.ndarray
    coef: np.ndarray
    flight_cov: np.ndarray
    frame_cov: np.ndarray
    weight: float = 1.0

    @classmethod
    def fit(cls, classes, features: np.ndarray, covariates: np.ndarray, class_ids, groups) -> ShadeClassifier:
        """Fit on training frames (rows with a NaN, or a class not among ``classes``, left out), ``groups`` their
        flights. A class needs 2 flights. Shapes: (N, 6), (N, 3), (N,), (N,)."""
        classes = tuple(int(c) for c in classes)
        features, covariates = np.asarray(features, np.float64), np.asarray(covariates, np.float64)
        class_ids, groups = np.asarray(class_ids, np.int64), np.asarray(groups)
        use = np.isfinite(features).all(1) & np.isfinite(covariates).all(1) & np.isin(class_ids, classes)
        centre = covariates[use].mean(0) if use.any() else np.zeros(N_COVARIATES)
        coef, between, within = [], [], []
        for c in classes:
            rows = use & (class_ids == c)
            flights, flight = np.unique(groups[rows], return_inverse=True)
            if len(flights) < 2:
                raise ValueError(f"shade classifier: class {c} has {len(flights)} training flights, needs 2")
            design = np.column_stack([np.ones(rows.sum()), covariates[rows] - centre])  # (M, 4)
            b = np.linalg.lstsq(design, features[rows], rcond=None)[0]  # (4, 6)
            residual = features[rows] - design @ b
            means = np.stack([residual[flight == i].mean(0) for i in range(len(flights))])  # (F, 6)
            coef.append(b)
            between.append((means.T @ means, len(flights)))
            within.append(((residual - means[flight]).T @ (residual - means[flight]), int(rows.sum())))
        flight_cov = sum(s for s, _ in between) / max(1, sum(n - 1 for _, n in between))
        frame_cov = sum(s for s, _ in within) / max(1, sum(n - 1 for _, n in within))
        return cls(classes, centre, np.stack(coef), flight_cov, frame_cov)

    def log_likelihood(self, features: np.ndarray, covariates: np.ndarray) -> np.ndarray:
        """Each class's log-likelihood of one frame's features, up to a constant (0 in every class where the
        row holds a NaN: the shade says nothing). Shapes: (N, 6), (N, 3) -> (N, C)."""
        return self._log_likelihood(features, covariates, np.ones(len(features)))

    def log_evidence(self, cues: np.ndarray, n: np.ndarray) -> np.ndarray:
        """``weight`` times each class's log-likelihood of a flight whose ``n`` frames average the shade cues
        ``cues`` (features then covariates, as :func:`shade_cues` gives them, each averaged): the Gaussian of a
        mean, covariance ``flight_cov + frame_cov / n``, so that a flight's frames average their own noise and
        not what they share (their sky, their yaw); at ``n`` 1, a frame's :meth:`log_likelihood`, weighted. (A
        class's mean is linear in the covariates, so at the mean covariates it is the mean of the frames' own.)
        Shapes: (M, 9), (M,) -> (M, C)."""
        cues = np.asarray(cues, np.float64)
        return self.weight * self._log_likelihood(cues[:, :N_FEATURES], cues[:, N_FEATURES:], n)

    def _log_likelihood(self, features: np.ndarray, covariates: np.ndarray, n: np.ndarray) -> np.ndarray:
        features, covariates = np.asarray(features, np.float64), np.asarray(covariates, np.float64)
        known = np.isfinite(features).all(1) & np.isfinite(covariates).all(1)
        out = np.zeros((len(features), len(self.classes)))
        design = np.column_stack([np.ones(known.sum()), covariates[known] - self.centre])  # (M, 4)
        # one precision per distinct frame count (every frame's own: all 1)
        counts, which = np.unique(np.maximum(np.asarray(n, np.float64)[known], 1.0), return_inverse=True)
        spread = self.flight_cov + self.frame_cov / counts[:, None, None] + MIN_SD**2 * np.eye(N_FEATURES)
        precision = np.linalg.inv(spread)[which]  # (M, 6, 6)
        for i, b in enumerate(self.coef):
            r = features[known] - design @ b  # (M, 6)
            out[known, i] = -0.5 * np.einsum("ni,nij,nj->n", r, precision, r)
        return out

    def log_probs(self, features: np.ndarray, covariates: np.ndarray) -> np.ndarray:
        """The weighted log-likelihoods, normalised over the classes. Shapes: (N, 6), (N, 3) -> (N, C)."""
        logit = self.weight * self.log_likelihood(features, covariates)
        logit -= logit.max(axis=1, keepdims=True)
        return logit - np.log(np.exp(logit).sum(axis=1, keepdims=True))

    def to_dict(self) -> dict:
        return {
            "classes": list(self.classes),
            "centre": self.centre.tolist(),
            "coef": self.coef.tolist(),
            "flight_cov": self.flight_cov.tolist(),
            "frame_cov": self.frame_cov.tolist(),
            "weight": self.weight,
        }

    @classmethod
    def from_dict(cls, d: dict, where: str) -> ShadeClassifier:
        try:
            classes = tuple(int(c) for c in d["classes"])
            out = cls(
                classes,
                np.asarray(d["centre"], np.float64).reshape(N_COVARIATES),
                np.asarray(d["coef"], np.float64).reshape(len(classes), N_COVARIATES + 1, N_FEATURES),
                np.asarray(d["flight_cov"], np.float64).reshape(N_FEATURES, N_FEATURES),
                np.asarray(d["frame_cov"], np.float64).reshape(N_FEATURES, N_FEATURES),
                float(d["weight"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: not a shade classifier ({type(exc).__name__}: {exc})") from None
        values = (out.centre, out.coef, out.flight_cov, out.frame_cov, np.asarray(out.weight))
        if not all(np.isfinite(v).all() for v in values):
            raise ValueError(f"{where}: the shade classifier holds NaN or inf")
        return out


__all__ = ["MIN_SD", "N_COVARIATES", "N_CUES", "N_FEATURES", "ShadeClassifier", "shade_cues"]
