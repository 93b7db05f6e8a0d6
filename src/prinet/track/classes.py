"""The drone's class over a track: per-frame class probabilities accumulated into one decision.

A flight carries one drone, so the class of every instant of a track is the class its frames agree on, not
each frame's own argmax. The accumulation is the mean of the per-frame probabilities (a soft vote): the
product of the probabilities (summed logs) would be the Bayes decision for independent frames, but
neighbouring frames share their errors and a network's probabilities are overconfident, so one frame's
confident mistake would outvote many; the mean bounds each frame's say by 1/n.

``offline`` decides once per track from all its frames (``prinet predict``); ``online`` is causal, the
running mean up to each frame (what the edge answers as frames arrive). Both return, per frame, the decided
class index and its accumulated probability.

``trusted`` frames outvote the rest: the mean is over a track's trusted frames once it has one, over all its
frames before. A frame whose depth view is empty is not trusted: the class reads the physical size, box size
times depth, and without a LiDAR point the depth is the box's own guess. On held-out flights (seed 23 of
``heldout_classes``, 16 test flights) the offline decision from the frames with points is right on 13 flights,
from every frame on 12.

Given each frame's physical size (``log_size``, box times depth) and a :data:`Posterior` over it, the size
decides instead, wherever the track has a trusted frame with a size: the posterior of their mean log size, the
probabilities left as they are elsewhere. The per-frame noise of a size averages out over a flight where a
network's votes do not (on seeds 31 and 37 of ``heldout_classes`` the size decides 31 of 32 test flights right,
the mean probability 23; docs/accuracy.md, "Classification"), so this is what ``predict`` and ``edge`` decide
with; :func:`per_frame` is each frame's own decision, the same way.

Given each frame's ``appearance`` (the crop classifier's reading, :mod:`prinet.models.crop_class`: the drone's
shape and shade, from a crop scaled to its box, so independent of its size), it multiplies what the rest decides:
per frame its own; over a track, the geometric mean of its frames' crop probabilities up to the decision (the mean
log probability: a track's many frames count as one, for the reason the vote is a mean) times the shade's
evidence of their mean cues (:class:`Appearance`: a physical measurement, like the size, whose frames average
their own noise but not what the flight shares). Where the size cannot tell two types apart (a Mavic 3 and a
Phantom 4, 11 % apart) their shape and shade do, and the other way round (an M30 and an M300).

Shapes: probs (N, C) per frame, rows summing to 1; appearance an :class:`Appearance` of N frames, or its
probabilities (N, C) alone; groups (N,) the track (sequence) of each frame,
frames in time order within a group; trusted (N,) bool (default: all); log_size (N,) log metres, NaN where
unknown; -> index (N,) int64, probability (N,) float64
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: ``posterior(mean_log_size, n)``: the class probabilities (M, C) of a track whose ``n`` (M,) measured frames
#: have the mean log size ``mean_log_size`` (M,) (:meth:`prinet.train.size_class.SizeClassifier.posterior`).
Posterior = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _check(probs: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    probs = np.asarray(probs, np.float64)
    groups = np.asarray(groups)
    if probs.ndim != 2 or groups.shape != (len(probs),):
        raise ValueError(
            f"track classes: expected probs (N, C) and groups (N,), found {probs.shape}, {groups.shape}"
        )
    if not np.isfinite(probs).all():
        raise ValueError("track classes: the class probabilities hold NaN or inf")
    return probs, groups


def _sized(n: int, trusted: np.ndarray | None, log_size: np.ndarray | None, posterior: Posterior | None):
    trusted = np.ones(n, bool) if trusted is None else np.asarray(trusted, bool)
    if trusted.shape != (n,):
        raise ValueError(f"track classes: expected trusted ({n},), found {trusted.shape}")
    if (log_size is None) != (posterior is None):
        raise ValueError("track classes: log_size and posterior go together")
    if log_size is None:
        return trusted, None, None
    log_size = np.asarray(log_size, np.float64)
    if log_size.shape != (n,):
        raise ValueError(f"track classes: expected log_size ({n},), found {log_size.shape}")
    return trusted, trusted & np.isfinite(log_size), log_size


@dataclass(frozen=True)
class Appearance:
    """What N frames look like to the crop classifier: ``probs`` (N, C), its crops' probabilities, and where it
    reads the shade, each frame's shade cues ``shade`` (N, D) (a row holding a NaN: unknown) with
    ``shade_evidence(mean, n)`` (M, D), (M,) -> (M, C): the class log-likelihoods of a flight whose ``n`` known
    frames average the cues ``mean`` (:meth:`prinet.models.shade.ShadeClassifier.log_evidence`)."""

    probs: np.ndarray
    shade: np.ndarray | None = None
    shade_evidence: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    def __getitem__(self, rows) -> Appearance:
        """The appearance of frames ``rows`` (an index array or mask)."""
        return Appearance(
            self.probs[rows], None if self.shade is None else self.shade[rows], self.shade_evidence
        )

    def shade_log(self, running: bool = False) -> np.ndarray:
        """The shade's log evidence (N, C) of each frame's own cues, or (``running``) of the mean cues of the
        known frames up to each (frames in time order); 0 before any is known, and everywhere without a shade."""
        out = np.zeros(self.probs.shape)
        if self.shade is None:
            return out
        known = np.isfinite(self.shade).all(axis=1)
        if not running:
            out[known] = self.shade_evidence(self.shade[known], np.ones(int(known.sum())))
            return out
        n = np.cumsum(known)
        mean = np.cumsum(np.where(known[:, None], self.shade, 0.0), axis=0) / np.maximum(n, 1)[:, None]
        out[n > 0] = self.shade_evidence(mean[n > 0], n[n > 0])
        return out


def as_appearance(appearance: Appearance | np.ndarray | None, shape: tuple[int, ...]) -> Appearance | None:
    """``appearance`` checked against class probabilities of ``shape`` (N, C); probabilities alone (N, C)
    become an :class:`Appearance` without a shade."""
    if appearance is None:
        return None
    if not isinstance(appearance, Appearance):
        appearance = Appearance(np.asarray(appearance, np.float64))
    probs, _ = _check(appearance.probs, np.zeros(len(appearance.probs)))
    if probs.shape != shape:
        raise ValueError(f"track classes: expected appearance {shape}, found {probs.shape}")
    shade = appearance.shade
    if shade is not None and (
        appearance.shade_evidence is None or np.ndim(shade) != 2 or len(shade) != len(probs)
    ):
        raise ValueError(
            f"track classes: expected shade cues ({len(probs)}, D) with their evidence, found {np.shape(shade)}"
        )
    return Appearance(
        probs, None if shade is None else np.asarray(shade, np.float64), appearance.shade_evidence
    )


def _log_probs(appearance: Appearance) -> np.ndarray:
    return np.log(np.maximum(appearance.probs, 1e-12))


def _times(p: np.ndarray, log_appearance: np.ndarray) -> np.ndarray:
    """``p`` times ``exp(log_appearance)``, rows renormalised."""
    logit = np.log(np.maximum(p, 1e-300)) + log_appearance
    q = np.exp(logit - logit.max(axis=1, keepdims=True))
    return q / q.sum(axis=1, keepdims=True)


def per_frame(
    probs: np.ndarray,
    trusted: np.ndarray | None = None,
    log_size: np.ndarray | None = None,
    posterior: Posterior | None = None,
    appearance: Appearance | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's own decision: its argmax, or where it is trusted and has a size, its size's posterior; times
    its ``appearance`` where given."""
    probs, _ = _check(probs, np.zeros(len(probs)))
    probs = probs.copy()
    _, sized, log_size = _sized(len(probs), trusted, log_size, posterior)
    if sized is not None and sized.any():
        probs[sized] = posterior(log_size[sized], np.ones(int(sized.sum())))
    app = as_appearance(appearance, probs.shape)
    if app is not None:
        probs = _times(probs, _log_probs(app) + app.shade_log())
    return probs.argmax(axis=1), probs.max(axis=1)


def online(
    probs: np.ndarray,
    groups: np.ndarray,
    trusted: np.ndarray | None = None,
    log_size: np.ndarray | None = None,
    posterior: Posterior | None = None,
    appearance: Appearance | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's causal decision: argmax of the mean probability of its group's (trusted) frames up to it;
    with ``log_size`` and ``posterior``, the posterior of the mean log size of its group's trusted frames with
    a size up to it, once there is one; times its group's ``appearance`` up to it (the geometric mean of the
    crops' probabilities, the shade's evidence of the mean cues)."""
    probs, groups = _check(probs, groups)
    trusted, sized, log_size = _sized(len(probs), trusted, log_size, posterior)
    app = as_appearance(appearance, probs.shape)
    index = np.empty(len(probs), np.int64)
    prob = np.empty(len(probs), np.float64)
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        p, w = probs[rows], trusted[rows]
        every = np.cumsum(p, axis=0) / np.arange(1, len(rows) + 1)[:, None]  # (n, C)
        n_trusted = np.cumsum(w)[:, None]
        mine = np.cumsum(p * w[:, None], axis=0) / np.maximum(n_trusted, 1)
        running = np.where(n_trusted > 0, mine, every)
        if sized is not None:
            n = np.cumsum(sized[rows])
            mean = np.cumsum(np.where(sized[rows], log_size[rows], 0.0)) / np.maximum(n, 1)
            running = np.where((n > 0)[:, None], posterior(mean, n), running)
        if app is not None:  # the crops' geometric mean, the shade's evidence of the mean cues
            looks, count = app[rows], np.arange(1, len(rows) + 1)[:, None]
            running = _times(
                running, np.cumsum(_log_probs(looks), axis=0) / count + looks.shade_log(running=True)
            )
        index[rows], prob[rows] = running.argmax(axis=1), running.max(axis=1)
    return index, prob


def offline(
    probs: np.ndarray,
    groups: np.ndarray,
    trusted: np.ndarray | None = None,
    log_size: np.ndarray | None = None,
    posterior: Posterior | None = None,
    appearance: Appearance | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's track decision from every frame of its group: the causal decision at its last frame, whose
    running mean is the group's mean (over its trusted frames, where it has one)."""
    index, prob = online(probs, groups, trusted, log_size, posterior, appearance)
    for g in np.unique(groups):
        rows = np.flatnonzero(np.asarray(groups) == g)
        index[rows], prob[rows] = index[rows[-1]], prob[rows[-1]]
    return index, prob


__all__ = ["Appearance", "Posterior", "as_appearance", "offline", "online", "per_frame"]
