"""Motion matrices against the textbook ones (filterpy's Q_continuous_white_noise), both directions."""

from __future__ import annotations

import numpy as np
import pytest

from prinet.track.model import process_noise, step_matrices, transition
from tests.track.flights import model_matrices


@pytest.mark.parametrize(("motion", "d"), [("cv", 2), ("ca", 3)])
def test_matrices_match_the_textbook(motion, d):
    dts = np.array([0.0, 0.013, 0.1, 0.7, 3.0])
    F, Q = transition(dts, d), process_noise(dts, d, 0.8)  # (5, d, d)
    for i, dt in enumerate(dts):
        F_ref, Q_ref = model_matrices(motion, dt, 0.8)
        np.testing.assert_allclose(F[i], F_ref, rtol=1e-14, atol=0)
        np.testing.assert_allclose(Q[i], Q_ref, rtol=1e-14, atol=0)
        F1, Q1 = step_matrices(float(dt), d, 0.8)
        np.testing.assert_allclose(F1, F_ref, rtol=1e-14, atol=0)
        np.testing.assert_allclose(Q1, Q_ref, rtol=1e-14, atol=0)
    # backwards: F(-dt) undoes F(dt); the reversed noise is D Q D with D = diag(1, -1, 1)
    D = np.diag([1.0, -1.0, 1.0][:d])
    np.testing.assert_allclose(transition(-dts, d) @ F, np.broadcast_to(np.eye(d), F.shape), atol=1e-12)
    np.testing.assert_allclose(process_noise(-dts, d, 0.8), D @ Q @ D, rtol=1e-14, atol=0)
    # white noise adds up: Q(a + b) = F(b) Q(a) F(b)^T + Q(b)
    a, b = 0.3, 0.45
    composed = transition(b, d) @ process_noise(a, d, 0.8) @ transition(b, d).T + process_noise(b, d, 0.8)
    np.testing.assert_allclose(composed, process_noise(a + b, d, 0.8), rtol=1e-12)
