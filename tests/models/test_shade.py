"""The shade classifier: its cues match a slow loop, read the drone against its sky whatever the exposure, count
missing pixels as sky; its Gaussians decide what they were fitted on, say nothing on NaN, and round-trip."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prinet.models.shade import MIN_SD, N_COVARIATES, N_FEATURES, ShadeClassifier, shade_cues
from tests.reference.shade_loop import shade_cues_loop


def _scene(rng, n, h=24, w=20, sky=(0.3, 0.45, 0.85), drone=0.05, spot=4):
    """``n`` crop pairs (n, 3, h, w): a sky of colour ``sky`` (x 0.9-1.1 noise) with a grey square of level
    ``drone`` and side ``spot`` in the middle."""
    views = []
    for _ in range(2):
        v = np.asarray(sky)[None, :, None, None] * rng.uniform(0.9, 1.1, (n, 3, h, w))
        top, left = h // 2 - spot // 2, w // 2 - spot // 2
        v[:, :, top : top + spot, left : left + spot] = drone
        views.append(v)
    return views[0], views[1]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), h=st.integers(8, 17), w=st.integers(8, 15), holes=st.booleans())
def test_the_cues_match_the_slow_loop(seed, h, w, holes):
    rng = np.random.default_rng(seed)
    left, right = rng.uniform(0.0, 1.0, (2, 2, 3, h, w))
    if holes:  # missing pixels, black in every channel (a square, a border)
        left[0, :, : h // 3, : w // 2] = 0.0
        right[1, :, :, -2:] = 0.0
    angle = rng.uniform(0.001, 0.05, 2)
    features, covariates = shade_cues(left, right, angle)
    assert features.shape == (2, N_FEATURES) and covariates.shape == (2, N_COVARIATES)
    for i in range(2):
        want_f, want_c = shade_cues_loop(left[i].tolist(), right[i].tolist(), float(angle[i]))
        np.testing.assert_allclose(features[i], want_f, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(covariates[i], want_c, rtol=1e-9, atol=1e-12)


def test_the_cues_read_the_drone_against_its_sky_not_the_exposure():
    rng = np.random.default_rng(0)
    left, right = _scene(rng, 3, sky=(0.5, 0.5, 0.5), drone=0.05)
    features, covariates = shade_cues(left, right, np.full(3, 0.01))
    # a 4-px square: the darkest 3x3 and the darkest 5 % are the square itself, a tenth of the sky
    np.testing.assert_allclose(features, np.log(0.1), atol=0.11)
    np.testing.assert_allclose(covariates[:, 0], np.log(0.01))
    np.testing.assert_allclose(covariates[:, 1:], 0.0, atol=0.05)  # a grey sky
    darker, _ = shade_cues(left * 0.4, right * 0.4, np.full(3, 0.01))  # the exposure: both scale
    np.testing.assert_allclose(darker, features, atol=1e-9)
    blue_left, blue_right = _scene(np.random.default_rng(0), 3, drone=0.05)
    _, blue = shade_cues(blue_left, blue_right, np.full(3, 0.01))
    assert (blue[:, 1] < -0.9).all() and (blue[:, 2] < -0.4).all()  # red and green below blue


def test_missing_pixels_count_as_sky_and_an_empty_view_is_unknown():
    rng = np.random.default_rng(1)
    left, right = _scene(rng, 2, drone=0.05)
    features, _ = shade_cues(left, right, np.full(2, 0.01))
    occluded = left.copy()
    occluded[0, :, 2:8, 2:8] = 0.0  # a black square away from the drone: not read as a dark drone
    again, _ = shade_cues(occluded, right, np.full(2, 0.01))
    np.testing.assert_allclose(again, features, atol=0.06)
    covered = left.copy()
    covered[0, :, 8:16, 6:14] = 0.0  # the drone itself covered: the view shows sky only
    hidden, _ = shade_cues(covered, covered, np.full(2, 0.01))
    assert (hidden[0] > -0.15).all() and (hidden[1] < -1.5).all()
    blank = np.zeros_like(left)
    nothing, covariates = shade_cues(blank, right, np.array([0.01, 0.0]))
    assert np.isnan(nothing).all() and np.isnan(covariates[1, 0]) and np.isfinite(covariates[0, 0])
    with pytest.raises(ValueError, match="one angle per crop"):
        shade_cues(left, right, np.zeros(3))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        shade_cues(left[:, :2], right[:, :2], np.zeros(2))


def _synthetic(rng, n_flights=8, per_flight=30):
    """Two classes whose features shift by 0.6 (a flight shares an offset of spread 0.1, frames 0.2) and fall
    with the first covariate by class-specific slopes; class 5 has a third of the flights."""
    rows = []
    for f in range(n_flights):
        c = 5 if f % 3 == 0 else 2
        offset = rng.normal(0, 0.1, N_FEATURES)
        z = rng.normal(0, 1, (per_flight, N_COVARIATES))
        slope = -0.5 if c == 2 else -1.0
        x = (
            (0.6 if c == 5 else 0.0)
            + slope * z[:, :1]
            + offset
            + rng.normal(0, 0.2, (per_flight, N_FEATURES))
        )
        rows.append((x, z, np.full(per_flight, c), np.full(per_flight, f)))
    return [np.concatenate(parts) for parts in zip(*rows)]


def test_the_gaussians_fit_what_they_were_given_and_decide_it():
    rng = np.random.default_rng(2)
    x, z, ids, groups = _synthetic(rng)
    shade = ShadeClassifier.fit((2, 5), x, z, ids, groups)
    assert shade.coef.shape == (2, N_COVARIATES + 1, N_FEATURES)
    np.testing.assert_allclose(shade.coef[:, 1].mean(axis=1), [-0.5, -1.0], atol=0.05)  # the slopes
    shift = shade.coef[1, 0] - shade.coef[0, 0]  # at the covariates' centre: 0.6 and the slopes' difference
    assert shift.mean() == pytest.approx(0.6 - 0.5 * shade.centre[0], abs=0.1)
    np.testing.assert_allclose(np.diag(shade.frame_cov), 0.04, rtol=0.25)
    assert np.diag(shade.flight_cov).mean() == pytest.approx(0.01, rel=0.8)
    xt, zt, idt, _ = _synthetic(np.random.default_rng(3))
    ll = shade.log_likelihood(xt, zt)
    assert ll.shape == (len(xt), 2)
    # the truth's own Gaussians (same spread, the two means) decide as well as the fit, no better
    mean = np.stack([-0.5 * zt[:, :1] + 0 * xt, 0.6 - 1.0 * zt[:, :1] + 0 * xt])  # (2, N, 6)
    truth = -0.5 * (((xt[None] - mean) ** 2).sum(axis=2) / 0.05)  # (2, N)
    best = (np.array([2, 5])[truth.argmax(axis=0)] == idt).mean()
    assert best > 0.85 and (np.array([2, 5])[ll.argmax(axis=1)] == idt).mean() >= best - 0.02
    logp = shade.log_probs(xt, zt)
    np.testing.assert_allclose(np.exp(logp).sum(axis=1), 1.0)
    shade.weight = 0.0  # weighed at 0 it says nothing
    np.testing.assert_allclose(np.exp(shade.log_probs(xt, zt)), 0.5)
    xt[0, 3] = np.nan
    assert (shade.log_likelihood(xt[:2], zt[:2])[0] == 0).all()
    # a constant feature has no spread: the floor keeps the likelihood finite
    x[:, 0] = 0.25
    flat = ShadeClassifier.fit((2, 5), x, z, ids, groups)
    assert np.isfinite(flat.log_likelihood(xt[1:], zt[1:])).all() and MIN_SD > 0


def test_a_flight_s_evidence_is_its_mean_cues_under_the_flight_spread():
    """``log_evidence`` of a flight's mean cues: the weighted Gaussian of a mean of n frames (covariance
    flight + frame / n), by hand; a frame's own likelihood at n = 1; surer with more frames, up to what the flight
    shares; and it decides held-out flights better than the mean of their frames' likelihoods."""
    x, z, ids, groups = _synthetic(np.random.default_rng(2))
    shade = ShadeClassifier.fit((2, 5), x, z, ids, groups)
    shade.weight = 0.7
    xt, zt, idt, gt = _synthetic(np.random.default_rng(5), n_flights=24, per_flight=20)
    cues = np.column_stack([xt, zt])
    np.testing.assert_allclose(
        shade.log_evidence(cues, np.ones(len(cues))), 0.7 * shade.log_likelihood(xt, zt), rtol=1e-12
    )
    flights = np.unique(gt)
    mean = np.stack([cues[gt == g].mean(axis=0) for g in flights])  # (F, 9)
    for k in (20, 10**9):  # by hand; at endless frames only what the flight shares is left
        got = shade.log_evidence(mean, np.full(len(flights), k))
        cov = shade.flight_cov + shade.frame_cov / k + MIN_SD**2 * np.eye(N_FEATURES)
        for i in range(len(flights)):
            design = np.concatenate([[1.0], mean[i, N_FEATURES:] - shade.centre])
            r = mean[i, :N_FEATURES][None] - design @ shade.coef  # (2, 6)
            expect = -0.5 * 0.7 * np.einsum("ci,ij,cj->c", r, np.linalg.inv(cov), r)
            np.testing.assert_allclose(got[i] - got[i, 0], expect - expect[0], rtol=1e-9, atol=1e-9)
    # surer with frames
    ratio = lambda e: np.abs(e[:, 1] - e[:, 0])  # noqa: E731
    one, many, endless = (shade.log_evidence(mean, np.full(len(flights), k)) for k in (1, 20, 10**9))
    assert (ratio(many) > ratio(one)).all() and (ratio(endless) >= ratio(many)).all()
    got = many
    # the flights' truth: the mean cues decide at least as many as the mean of the frames' likelihoods
    truth = np.array([idt[gt == g][0] for g in flights])
    frames = np.stack([shade.log_likelihood(xt[gt == g], zt[gt == g]).mean(axis=0) for g in flights])
    by_mean = (np.array([2, 5])[got.argmax(axis=1)] == truth).mean()
    assert by_mean >= (np.array([2, 5])[frames.argmax(axis=1)] == truth).mean() and by_mean > 0.8
    assert shade.log_evidence(np.full((1, 9), np.nan), np.ones(1)).tolist() == [[0.0, 0.0]]


def test_the_fit_needs_two_flights_per_class_and_ignores_other_classes():
    rng = np.random.default_rng(4)
    x, z, ids, groups = _synthetic(rng)
    ids[groups == 1] = 7  # a class not asked for: left out of the fit
    a = ShadeClassifier.fit((2, 5), x, z, ids, groups)
    b = ShadeClassifier.fit((2, 5), x[groups != 1], z[groups != 1], ids[groups != 1], groups[groups != 1])
    np.testing.assert_allclose(a.coef, b.coef)
    with pytest.raises(ValueError, match="class 5 has 1 training flights"):
        keep = (ids != 5) | (groups == 0)
        ShadeClassifier.fit((2, 5), x[keep], z[keep], ids[keep], groups[keep])


def test_the_classifier_round_trips_and_refuses_a_bad_dict():
    x, z, ids, groups = _synthetic(np.random.default_rng(5))
    shade = ShadeClassifier.fit((2, 5), x, z, ids, groups)
    shade.weight = 0.7
    again = ShadeClassifier.from_dict(shade.to_dict(), "here")
    np.testing.assert_array_equal(again.log_probs(x, z), shade.log_probs(x, z))
    broken = shade.to_dict()
    broken["coef"] = broken["coef"][:1]
    with pytest.raises(ValueError, match="here: not a shade classifier"):
        ShadeClassifier.from_dict(broken, "here")
    broken = {**shade.to_dict(), "weight": float("nan")}
    with pytest.raises(ValueError, match="NaN or inf"):
        ShadeClassifier.from_dict(broken, "here")
