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

Shapes: probs (N, C) per frame, rows summing to 1; groups (N,) the track (sequence) of each frame, frames in
time order within a group; trusted (N,) bool (default: all); -> index (N,) int64, probability (N,) float64
"""

from __future__ import annotations

import numpy as np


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


def online(
    probs: np.ndarray, groups: np.ndarray, trusted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's causal decision: argmax of the mean probability of its group's (trusted) frames up to it."""
    probs, groups = _check(probs, groups)
    trusted = np.ones(len(probs), bool) if trusted is None else np.asarray(trusted, bool)
    if trusted.shape != (len(probs),):
        raise ValueError(f"track classes: expected trusted ({len(probs)},), found {trusted.shape}")
    index = np.empty(len(probs), np.int64)
    prob = np.empty(len(probs), np.float64)
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        p, w = probs[rows], trusted[rows]
        every = np.cumsum(p, axis=0) / np.arange(1, len(rows) + 1)[:, None]  # (n, C)
        n_trusted = np.cumsum(w)[:, None]
        mine = np.cumsum(p * w[:, None], axis=0) / np.maximum(n_trusted, 1)
        running = np.where(n_trusted > 0, mine, every)
        index[rows], prob[rows] = running.argmax(axis=1), running.max(axis=1)
    return index, prob


def offline(
    probs: np.ndarray, groups: np.ndarray, trusted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's track decision from every frame of its group: the causal decision at its last frame, whose
    running mean is the group's mean (over its trusted frames, where it has one)."""
    index, prob = online(probs, groups, trusted)
    for g in np.unique(groups):
        rows = np.flatnonzero(np.asarray(groups) == g)
        index[rows], prob[rows] = index[rows[-1]], prob[rows[-1]]
    return index, prob


__all__ = ["offline", "online"]
