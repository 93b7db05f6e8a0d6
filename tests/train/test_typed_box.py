"""The box line of the drone's type (prinet.train.typed_box): per-type lines, the trust, the file."""

import numpy as np
import pytest

from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import invert, transform_points
from prinet.storage import write_json
from prinet.train.baselines import BoxFit, box_size_px
from prinet.train.flight_residuals import FlightResiduals
from prinet.train.typed_box import (
    FORMAT,
    TYPED_BOX_FILE,
    VERSION,
    TypedBox,
    fit_typed_box,
    run_typed_box,
)

CAMERA = PinholeCamera(fx=400.0, fy=380.0, cx=322.0, cy=236.0, width=640, height=480)
RECT_FROM_LIDAR = np.array(
    [[0.0, -1.0, 0.0, 0.1], [0.0, 0.0, -1.0, 0.2], [1.0, 0.0, 0.0, -0.05], [0, 0, 0, 1]]
)
SIZES_M = {0: 0.3, 2: 0.75}  # two drone types, 2.5x apart


def boxes(class_ids, depth_m, rng):
    """Box vectors of drones of ``SIZES_M`` at ``depth_m`` (rect z) at random pixels, and their LiDAR positions:
    a pinhole images a drone of size s at depth z as f s / z pixels."""
    n = len(depth_m)
    f = np.sqrt(CAMERA.fx * CAMERA.fy)
    side_px = f * np.array([SIZES_M[c] for c in class_ids]) / depth_m
    uv = rng.uniform([100, 100], [540, 380], size=(n, 2))
    bbox = np.zeros((n, 8))
    bbox[:, 4:6] = uv / (CAMERA.width, CAMERA.height)
    bbox[:, 6], bbox[:, 7] = side_px / CAMERA.width, side_px / CAMERA.height
    rect = CAMERA.unproject(uv, depth_m)
    return bbox, transform_points(invert(RECT_FROM_LIDAR), rect)


def fitted(rng, n=200):
    ids = rng.choice([0, 2], size=n)
    bbox, target = boxes(ids, rng.uniform(5.0, 40.0, n), rng)
    lines = [BoxFit(CAMERA, RECT_FROM_LIDAR).fit(bbox[ids == c], target[ids == c]).coef for c in (0, 2)]
    generic = BoxFit(CAMERA, RECT_FROM_LIDAR).fit(bbox, target).coef
    return TypedBox((0, 2), np.stack(lines), generic), ids, bbox, target


def test_each_type_gets_its_own_line_and_the_mix_a_flat_one():
    rng = np.random.default_rng(0)
    box, ids, bbox, target = fitted(rng)
    np.testing.assert_allclose(box.coef[:, 1], -1.0, atol=1e-9)  # one size: z = f s / size_px exactly
    np.testing.assert_allclose(
        np.exp(box.coef[:, 0]), [np.sqrt(CAMERA.fx * CAMERA.fy) * SIZES_M[c] for c in (0, 2)]
    )
    assert box.generic[1] > -0.9  # two sizes mixed: a flatter compromise
    # trust 0: the answer is the type's box position, whatever the network said
    answer = box.answer(np.zeros_like(target), bbox, ids, CAMERA, RECT_FROM_LIDAR)
    np.testing.assert_allclose(answer, target, atol=1e-9)
    wrong = box.answer(np.zeros_like(target), bbox, 2 - ids, CAMERA, RECT_FROM_LIDAR)  # the other type
    depth = transform_points(RECT_FROM_LIDAR, wrong)[:, 2] / transform_points(RECT_FROM_LIDAR, target)[:, 2]
    np.testing.assert_allclose(depth, np.where(ids == 0, 2.5, 0.4), rtol=1e-9)


def test_an_unknown_class_gets_the_line_over_every_type():
    rng = np.random.default_rng(1)
    box, ids, bbox, _ = fitted(rng)
    unknown = box.rect_position(bbox, np.full(len(ids), -1), CAMERA)
    depth = np.exp(box.generic[0] + box.generic[1] * np.log(box_size_px(bbox, CAMERA)))
    np.testing.assert_allclose(unknown[:, 2], depth, rtol=1e-12)


def test_the_trust_is_the_least_squares_factor_clamped():
    rng = np.random.default_rng(2)
    box, ids, bbox, target = fitted(rng)
    biased = 2.0 * np.ones_like(target)  # a network answer 2 m off on every axis: the box (exact) wins
    assert box.fit_trust(target + biased, bbox, ids, target, CAMERA, RECT_FROM_LIDAR).trust == pytest.approx(
        np.zeros(3), abs=1e-9
    )
    # the box answering the other type, the network exact: trust 1 on every axis the two differ on
    other = TypedBox(box.classes, box.coef[::-1].copy(), box.generic)
    trust = other.fit_trust(target, bbox, ids, target, CAMERA, RECT_FROM_LIDAR).trust
    np.testing.assert_allclose(trust, 1.0, atol=1e-9)
    np.testing.assert_allclose(other.answer(target, bbox, ids, CAMERA, RECT_FROM_LIDAR), target, atol=1e-9)
    # halfway: the network halfway between the box and the truth on every axis
    rect_box = transform_points(invert(RECT_FROM_LIDAR), other.rect_position(bbox, ids, CAMERA))
    half = other.fit_trust(
        rect_box + 2 * (target - rect_box), bbox, ids, target, CAMERA, RECT_FROM_LIDAR
    ).trust
    np.testing.assert_allclose(half, 0.5, atol=1e-9)
    with pytest.raises(ValueError, match="no validation sample"):
        box.fit_trust(target[:0], bbox[:0], ids[:0], target[:0], CAMERA, RECT_FROM_LIDAR)


def test_each_view_s_trust_follows_its_line_s_variance():
    """With the line's variance per view, the trust is line_var / (line_var + network_var): fitted by least squares,
    it is the constant trust where every view's variance is the same, and it leans towards the network where the
    line is uncertain (the network right there, the line right where it is sure), which no constant trust does."""
    rng = np.random.default_rng(5)
    box, ids, bbox, target = fitted(rng)
    other = TypedBox(box.classes, box.coef[::-1].copy(), box.generic)  # a line off by the other type's size
    rect_box = transform_points(invert(RECT_FROM_LIDAR), other.rect_position(bbox, ids, CAMERA))
    network = rect_box + 4 * (target - rect_box)  # the truth a quarter of the way to the network
    flat = np.full(len(ids), 0.003)
    constant = other.fit_trust(network, bbox, ids, target, CAMERA, RECT_FROM_LIDAR).trust.copy()
    per_view = other.fit_trust(network, bbox, ids, target, CAMERA, RECT_FROM_LIDAR, line_var=flat)
    np.testing.assert_allclose(per_view.trust, constant)
    np.testing.assert_allclose(
        per_view.weights(flat, len(ids)), np.broadcast_to(constant, (len(ids), 3)), atol=1e-4
    )
    np.testing.assert_allclose(per_view.network_var, 0.003 * 3, rtol=1e-3)  # 0.25 = v / (v + 3 v)
    # half the views sure of their line (the truth on it), half unsure (the truth at the network)
    sure = np.arange(len(ids)) % 2 == 0
    truth = np.where(sure[:, None], rect_box, network)
    line_var = np.where(sure, 1e-6, 1e-2)
    fit = other.fit_trust(network, bbox, ids, truth, CAMERA, RECT_FROM_LIDAR, line_var=line_var)
    answer = fit.answer(network, bbox, ids, CAMERA, RECT_FROM_LIDAR, line_var=line_var)
    rms = np.sqrt(((answer - truth) ** 2).mean())
    constant_rms = np.sqrt(((fit.answer(network, bbox, ids, CAMERA, RECT_FROM_LIDAR) - truth) ** 2).mean())
    assert rms < 0.1 * constant_rms
    assert (
        fit.weights(line_var, len(ids))[sure].max() < 0.1 < 0.9 < fit.weights(line_var, len(ids))[~sure].min()
    )
    # the file keeps it; a file without it (or no variance given) answers with the constant trust
    back = TypedBox.from_dict(fit.to_dict(), "here")
    np.testing.assert_array_equal(back.network_var, fit.network_var)
    old = {k: v for k, v in fit.to_dict().items() if k != "network_var"}
    np.testing.assert_array_equal(TypedBox.from_dict(old, "here").weights(line_var, 2), [fit.trust] * 2)
    with pytest.raises(ValueError, match="here: network_var"):
        TypedBox.from_dict(fit.to_dict() | {"network_var": [0.1, -1.0, 0.2]}, "here")
    # a flight's line: sure between frames with a point, the whole prior where none informs it
    lines = TypedBox(box.classes, box.coef, box.generic, residuals=FlightResiduals(0.02, 0.05, 1.0, 0.01))
    t = np.arange(6) * 0.1
    groups, seen, ids6, ones = (
        np.array([0, 0, 0, 1, 1, 1]),
        np.array([1, 0, 1, 0, 0, 0], bool),
        np.zeros(6),
        np.ones(6),
    )
    _, var = lines.flight_line(groups, t, seen, ids6, ones, ones)
    assert var[1] < 0.25 * var[3] and var[3] == pytest.approx(0.02**2 + 0.05**2 + 0.01**2)
    assert box.flight_line(groups, t, seen, ids6, ones, ones)[1] is None


def test_a_view_s_sigma_along_its_ray_follows_its_blended_variance():
    """The answer's variance along the range is the line's and the network's blended, L V / (L + V); its sigma along
    the ray is the run's (calibrated on the views the trust was fitted on) times sqrt(blend / their median)."""
    rng = np.random.default_rng(8)
    box, ids, bbox, target = fitted(rng)
    network = target + rng.normal(0, 0.3, target.shape)
    line_var = rng.uniform(1e-4, 1e-2, len(ids))
    fit = box.fit_trust(network, bbox, ids, target, CAMERA, RECT_FROM_LIDAR, line_var=line_var)
    v = fit.network_var[2]
    np.testing.assert_allclose(fit.blended_var(line_var), line_var * v / (line_var + v))
    assert fit.reference_var == pytest.approx(np.median(line_var * v / (line_var + v)))
    scale = fit.radial_scale(line_var, len(ids))
    np.testing.assert_allclose(scale, np.sqrt(fit.blended_var(line_var) / fit.reference_var))
    assert np.median(scale) == pytest.approx(1.0, rel=1e-3) and np.all(
        np.diff(scale[np.argsort(line_var)]) >= 0
    )
    # the file keeps it; without it, or without a view's variance, the run's own sigma (a scale of 1)
    back = TypedBox.from_dict(fit.to_dict(), "here")
    np.testing.assert_array_equal(back.radial_scale(line_var, len(ids)), scale)
    old = {k: v for k, v in fit.to_dict().items() if k != "reference_var"}
    np.testing.assert_array_equal(TypedBox.from_dict(old, "here").radial_scale(line_var, len(ids)), 1.0)
    np.testing.assert_array_equal(fit.radial_scale(None, 3), [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="here: reference_var"):
        TypedBox.from_dict(fit.to_dict() | {"reference_var": 0.0}, "here")
    assert box.fit_trust(network, bbox, ids, target, CAMERA, RECT_FROM_LIDAR).reference_var is None


def test_fit_typed_box_on_a_cache_and_the_run_file(tiny_cache, tiny_run, tmp_path):
    from prinet.preprocess.cache import Cache
    from prinet.train.data import part_indices
    from prinet.train.records import read_run_record

    cache = Cache(tiny_cache)
    train = part_indices(cache, read_run_record(tiny_run).split, "train")
    box = fit_typed_box(cache, train, (0, 1, 2, 3, 7))  # class 7 has no training sample
    ids = cache.column("class_id")[train]
    for i, c in enumerate((0, 1, 2, 3)):
        rows = train[ids == c]
        expected = BoxFit(cache.rectified_left, cache.rect_from_lidar).fit(
            cache.column("bbox")[rows], cache.target[rows]
        )
        np.testing.assert_allclose(box.coef[i], expected.coef)
    np.testing.assert_array_equal(box.coef[4], box.generic)
    assert box.residuals is None or box.residuals.frame >= 0  # from the training flights' residuals
    # the run's file: read back as written; another class list, or a corrupt file, is an error naming it
    run = tmp_path / "run"
    run.mkdir()
    write_json(run / TYPED_BOX_FILE, {"format": FORMAT, "version": VERSION, **box.to_dict()})
    back = run_typed_box(run, (0, 1, 2, 3, 7), cache)
    np.testing.assert_array_equal(back.coef, box.coef)
    with pytest.raises(ValueError, match="the run's are"):
        run_typed_box(run, (0, 1), cache)
    write_json(run / TYPED_BOX_FILE, {"format": FORMAT, "version": VERSION, "classes": [0], "coef": [[1.0]]})
    with pytest.raises(ValueError, match=f"{TYPED_BOX_FILE}: not a typed box"):
        run_typed_box(run, (0,), cache)


def test_a_flights_frames_with_a_point_shift_its_line():
    """Two flights; the frames with a point sit at their line's depth times exp(delta): each other frame of the
    flight is shifted by delta n / (n + k) over its n other such frames (online: those up to it), 0 without one."""
    shrunk = FlightResiduals.shrinkage(2.0)  # the offset alone: its frames' sum over n + 2
    box = TypedBox((0, 2), np.array([[3.0, -0.9], [3.5, -0.9]]), np.array([3.2, -0.5]), residuals=shrunk)
    groups = np.array([0, 0, 0, 0, 1, 1, 1])
    seen = np.array([False, True, False, True, False, True, True])
    ids = np.array([0, 0, 0, 0, 2, 2, 2])
    t = np.array([0.0, 0.2, 0.4, 0.6, 0.0, 0.2, 0.4])
    size_px = np.array([10.0, 12.0, 8.0, 9.0, 20.0, 25.0, 30.0])
    delta = np.array([0.0, 0.05, 0.0, 0.05, 0.0, -0.03, -0.03])
    depth = np.exp(box.log_depth(size_px, ids) + delta)
    depth[~seen] = np.nan  # never read
    shift = box.flight_line(groups, t, seen, ids, size_px, depth)[0]
    np.testing.assert_allclose(shift, [0.1 / 4, 0.05 / 3, 0.1 / 4, 0.05 / 3, -0.06 / 4, -0.03 / 3, -0.03 / 3])
    online = box.flight_line(groups, t, seen, ids, size_px, depth, cumulative=True)[0]
    np.testing.assert_allclose(online, [0.0, 0.0, 0.05 / 3, 0.05 / 3, 0.0, 0.0, -0.03 / 3])
    assert not box.flight_line(groups, t, np.zeros(7, bool), ids, size_px, depth)[0].any()
    # a row decided as another type measures the same frames against that type's line
    other = ids.copy()
    other[2] = 2
    rows = [1, 3]
    expected = (np.log(depth[rows]) - box.log_depth(size_px[rows], np.full(2, 2))).sum() / (2 + 2.0)
    assert box.flight_line(groups, t, seen, other, size_px, depth)[0][2] == pytest.approx(expected)
    # a drifting residual: each row's shift is the process' prediction of its own line's residuals
    drift = TypedBox(box.classes, box.coef, box.generic, residuals=FlightResiduals(0.02, 0.05, 0.5, 0.01))
    resid_none = np.zeros((len(t), 0))  # no signal: the variance alone
    for cumulative in (False, True):
        got, var = drift.flight_line(groups, t, seen, other, size_px, depth, cumulative)
        for g in (0, 1):  # the same solve gives each flight's variance
            rows = groups == g
            _, expected_var = drift.residuals.conditional(t[rows], seen[rows], resid_none[rows], cumulative)
            np.testing.assert_allclose(var[rows], expected_var)
        for i in range(7):
            rows = np.flatnonzero(groups == groups[i])
            resid = np.where(
                seen, np.log(np.where(seen, depth, 1.0)) - box.log_depth(size_px, np.full(7, other[i])), 0
            )
            mean, _ = drift.residuals.conditional(t[rows], seen[rows], resid[rows, None], cumulative)
            expected = mean[:, 0]
            assert got[i] == pytest.approx(expected[rows == i][0], abs=1e-12)
    assert not np.allclose(drift.flight_line(groups, t, seen, ids, size_px, depth)[0], shift)
    old = TypedBox(box.classes, box.coef, box.generic)  # a file from before the shift
    assert not old.flight_line(groups, t, seen, ids, size_px, depth)[0].any()
    # the shift moves the answer along the ray, by exp(shift) in depth
    bbox = np.zeros((7, 8))
    bbox[:, 4:6], bbox[:, 6], bbox[:, 7] = 0.5, size_px / CAMERA.width, size_px / CAMERA.height
    z0 = box.rect_position(bbox, ids, CAMERA)[:, 2]
    np.testing.assert_allclose(box.rect_position(bbox, ids, CAMERA, shift)[:, 2], z0 * np.exp(shift))
    # the file keeps it; one without it reads as before; one from before the drift (flight_k) as the offset
    # alone; a negative or malformed one is refused, naming the file
    assert TypedBox.from_dict(box.to_dict(), "x.json").residuals == shrunk
    assert TypedBox.from_dict(old.to_dict(), "x.json").residuals is None
    assert TypedBox.from_dict(old.to_dict() | {"flight_k": 2.0}, "x.json").residuals == shrunk
    with pytest.raises(ValueError, match="x.json: flight_k"):
        TypedBox.from_dict(old.to_dict() | {"flight_k": -1.0}, "x.json")
    bad = box.to_dict()
    bad["residuals"] = bad["residuals"] | {"tau_s": 0.0}
    with pytest.raises(ValueError, match="x.json: residuals"):
        TypedBox.from_dict(bad, "x.json")
    with pytest.raises(ValueError, match="x.json: residuals"):
        TypedBox.from_dict(box.to_dict() | {"residuals": {"flight_sd": 1.0}}, "x.json")
