"""The drone's class over a track: per-frame class probabilities accumulated into one decision.

A flight carries one drone, so the class of every instant of a track is the class its frames agree on, not
each frame's own argmax. The accumulation is the mean of the per-frame probabilities (a soft vote): the
product of the probabilities (summed logs) would be the Bayes decision for independent frames, but
neighbouring frames share their errors and a network's probabilities are overconfident, so one frame's
confident mistake would outvote many; the mean bounds each frame's say by 1/n.

``offline`` decides once per track from all its frames (``prinet predict``); ``online`` is causal, the
running mean up to each frame (what the edge answers as frames arrive). Both return, per frame, the decided
class index and its accumulated probability.

Shapes: probs (N, C) per frame, rows summing to 1; groups (N,) the track (sequence) of each frame, frames in
time order within a group; -> index (N,) int64, probability (N,) float64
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


def online(probs: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's causal decision: argmax of the mean probability of its group's frames up to it."""
    probs, groups = _check(probs, groups)
    index = np.empty(len(probs), np.int64)
    prob = np.empty(len(probs), np.float64)
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        running = np.cumsum(probs[rows], axis=0) / np.arange(1, len(rows) + 1)[:, None]  # (n, C)
        index[rows], prob[rows] = running.argmax(axis=1), running.max(axis=1)
    return index, prob


def offline(probs: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's track decision from every frame of its group: the causal decision at its last frame, whose
    running mean is the group's mean."""
    index, prob = online(probs, groups)
    for g in np.unique(groups):
        rows = np.flatnonzero(np.asarray(groups) == g)
        index[rows], prob[rows] = index[rows[-1]], prob[rows[-1]]
    return index, prob


__all__ = ["offline", "online"]
