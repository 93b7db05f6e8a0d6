"""Tracking over per-frame 3D position estimates: offline smoothing and a causal online tracker.

Inputs are only timestamps, positions and per-axis sigmas, so any estimator's output can be tracked.
``smooth`` (offline, may look ahead: gated Kalman filter + RTS smoother) serves ``prinet predict``;
``OnlineTracker`` (causal, one per client and sequence) serves the edge; ``filter_forward`` is the offline
form of the online tracker. Models and defaults: :mod:`prinet.track.model`.
"""

from prinet.track.answer import EXTRAPOLATED, FRAME, FRAME_TOL_S, NONE, SOURCES, TRACK, TrackAnswer
from prinet.track.forward import ForwardPass, OnlineTracker, extrapolate, filter_forward, forward_pass
from prinet.track.model import DEFAULT_ACCEL_SIGMA, TrackConfig
from prinet.track.smoother import rts_backward, smooth

__all__ = [
    "DEFAULT_ACCEL_SIGMA",
    "EXTRAPOLATED",
    "FRAME",
    "FRAME_TOL_S",
    "NONE",
    "SOURCES",
    "TRACK",
    "ForwardPass",
    "OnlineTracker",
    "TrackAnswer",
    "TrackConfig",
    "extrapolate",
    "filter_forward",
    "forward_pass",
    "rts_backward",
    "smooth",
]
