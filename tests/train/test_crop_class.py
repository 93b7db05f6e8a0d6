"""The crop classifier: it learns a shape, says nothing where the crops carry nothing, round-trips its file, refuses
a bad one, and multiplies the track's class decision."""

import dataclasses

import numpy as np
import pytest
import torch

from prinet.models.crop_class import CropClassifier
from prinet.models.encoders import fill_black
from prinet.models.shade import shade_cues
from prinet.preprocess.cache import Cache
from prinet.profiles import cache_profile
from prinet.storage import FormatError
from prinet.track import classes as track_classes
from prinet.train.crop_class import (
    CROP_CLASSIFIER_FILE,
    WEIGHTS,
    crop_cues,
    crop_probs,
    crop_stage,
    fit_crop_classifier,
    read_crop_classifier,
    run_crop_classifier,
    save_crop_classifier,
    size_log_posterior,
)
from prinet.train.size_class import angular_size
from tests.fixtures.synthetic_cache import class_shape, make_synthetic_cache

CLASSES = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def shape_cache(tmp_path_factory):
    """8 sequences x 16 samples whose 32 x 32 crops show their class's shape (class ``i % 4``)."""
    quick = cache_profile("quick")
    sample = dataclasses.replace(quick.sample, roi=dataclasses.replace(quick.sample.roi, crop_hw=(32, 32)))
    root = make_synthetic_cache(
        tmp_path_factory.mktemp("shapes"),
        n_sequences=8,
        per_sequence=16,
        seed=3,
        config=dataclasses.replace(quick, sample=sample),
        shapes=True,
    )
    return Cache(root)


def _parts(cache: Cache) -> dict[str, np.ndarray]:
    seq = cache.sequences.astype(str)
    names = sorted(set(seq.tolist()))
    return {
        "train": np.flatnonzero(np.isin(seq, names[:5])),
        "val": np.flatnonzero(np.isin(seq, names[5:6])),
        "test": np.flatnonzero(np.isin(seq, names[6:])),
    }


def test_the_shapes_survive_every_flip_and_quarter_turn():
    for c in CLASSES:
        mark = class_shape(c, 64, 64)
        assert mark.any()
        for turned in (np.rot90(mark), mark[:, ::-1], mark[::-1]):
            np.testing.assert_array_equal(turned, mark)
    assert len({class_shape(c, 64, 64).tobytes() for c in CLASSES}) == 4


def test_the_classifier_learns_the_shapes_and_round_trips_its_file(shape_cache, tmp_path):
    parts = _parts(shape_cache)
    net, fit = fit_crop_classifier(shape_cache, parts["train"], parts["val"], CLASSES, epochs=40, seed=0)
    assert fit["train_samples"] == 80 and fit["val_samples"] == 16
    assert len(fit["val_accuracy_by_epoch"]) == 40 and fit["val_accuracy"] >= 0.9
    assert np.isclose(WEIGHTS, fit["weight"], rtol=1e-6).any() and fit["weight"] > 0
    probs = crop_probs(net, shape_cache, parts["test"])
    true = shape_cache.column("class_id")[parts["test"]]
    assert probs.shape == (32, 4)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-6)
    assert (np.asarray(CLASSES)[probs.argmax(axis=1)] == true).mean() >= 0.9
    path = tmp_path / CROP_CLASSIFIER_FILE
    save_crop_classifier(path, net, fit)
    again = read_crop_classifier(path)
    np.testing.assert_array_equal(crop_probs(again, shape_cache, parts["test"]), probs)
    assert float(again.temperature) == pytest.approx(1 / fit["weight"])
    # the two weights are the grid's most likely product with the size's posterior, on the validation frames
    assert again.shade is not None and again.shade.weight == fit["shade_weight"]
    np.testing.assert_array_equal(again.shade.coef, net.shade.coef)
    again.temperature.fill_(1.0)
    rows = shape_cache.read(parts["val"], ("left", "right", "bbox"))
    left, right = (torch.from_numpy(rows[v]).float() / 255 for v in ("left", "right"))
    with torch.no_grad():
        logits = again(left, right)
    angle = angular_size(rows["bbox"].astype(np.float64), shape_cache.rectified_left)
    shade = torch.from_numpy(
        again.shade.log_likelihood(*shade_cues(left.numpy(), right.numpy(), angle))
    ).float()
    labels = torch.from_numpy(shape_cache.column("class_id")[parts["val"]].astype(np.int64))
    base = size_log_posterior(shape_cache, parts["train"], parts["val"], CLASSES)
    assert base.shape == (16, 4) and (base <= 0).all()
    loss = lambda v, w: float(torch.nn.functional.cross_entropy(base + v * shade + w * logits, labels))  # noqa: E731
    losses = np.array([[loss(v, w) for w in WEIGHTS] for v in WEIGHTS])
    i, j = np.unravel_index(int(np.argmin(losses)), losses.shape)
    assert np.isclose(WEIGHTS[j], fit["weight"], rtol=1e-6) and WEIGHTS[i] == pytest.approx(
        fit["shade_weight"]
    )
    # the crops' probabilities alone and the shade's alone multiply into the classifier's
    again.temperature.fill_(1 / fit["weight"])
    crops = crop_probs(again, shape_cache, parts["test"], parts=("crops",))
    alone = crop_probs(again, shape_cache, parts["test"], parts=("shade",))
    both = crops * alone / (crops * alone).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(both, probs, rtol=1e-9)
    # in one pass: the classifier's probabilities, and each cue's own reading at weight 1, whatever its weight
    appearance, cues = crop_cues(again, shape_cache, parts["test"])
    np.testing.assert_allclose(appearance.probs, crops, rtol=1e-12)
    one = appearance.probs * np.exp(appearance.shade_log())  # each frame's own shade, at its weight
    np.testing.assert_allclose(one / one.sum(axis=1, keepdims=True), probs, rtol=1e-9)
    assert list(cues) == ["crop", "shade"]
    again.temperature.fill_(1.0)
    again.shade.weight = 1.0
    at_one = {
        "crop": crop_probs(again, shape_cache, parts["test"], parts=("crops",)),
        "shade": crop_probs(again, shape_cache, parts["test"], parts=("shade",)),
    }
    for name in cues:
        np.testing.assert_allclose(cues[name], at_one[name], rtol=1e-9)
        assert not np.allclose(cues[name], 0.25)
    # both weighed 0 beside the size: they say nothing to the decision, and still read what they read
    again.temperature.fill_(float("inf"))
    again.shade.weight = 0.0
    appearance, cues = crop_cues(again, shape_cache, parts["test"])
    np.testing.assert_allclose(appearance.probs, 0.25)
    np.testing.assert_array_equal(appearance.shade_log(), 0.0)
    np.testing.assert_array_equal(appearance.shade_log(running=True), 0.0)
    for name in cues:
        np.testing.assert_allclose(cues[name], at_one[name], rtol=1e-9)


def test_a_version_1_file_reads_without_a_shade(shape_cache, tmp_path):
    net = CropClassifier(CLASSES)
    path = tmp_path / CROP_CLASSIFIER_FILE
    blob = {"format": "prinet-crop-classifier", "version": 1, "classes": list(CLASSES), "fit": {}}
    torch.save({**blob, "state_dict": net.state_dict()}, path)
    old = read_crop_classifier(path)
    assert old.shade is None
    parts = _parts(shape_cache)
    np.testing.assert_array_equal(
        crop_probs(old, shape_cache, parts["test"]),
        crop_probs(old, shape_cache, parts["test"], parts=("crops",)),
    )
    np.testing.assert_allclose(crop_probs(old, shape_cache, parts["test"], parts=("shade",)), 0.25)
    with pytest.raises(ValueError, match="parts must be among"):
        old.probs(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8), [0.01], ("colour",))


def test_the_fit_ends_with_the_plain_training_crops_batch_statistics(shape_cache):
    """The first batch norm's running mean and variance are those of its input over the un-augmented training
    crops, not a moving average of the last augmented batches; the fit is the same twice."""
    parts = _parts(shape_cache)
    net, fit = fit_crop_classifier(shape_cache, parts["train"], parts["val"], CLASSES, epochs=3, seed=0)
    left, right = (
        torch.from_numpy(shape_cache.read(parts["train"], (v,))[v]).float() / 255 for v in ("left", "right")
    )
    with torch.no_grad():
        x = torch.cat([fill_black(left), fill_black(right)], dim=1)
        a = net.features[0][0](x).double()  # (N, 16, H, W) the first convolution's output
    norm = net.features[0][1]
    n = a.numel() / a.shape[1]
    np.testing.assert_allclose(norm.running_mean.double(), a.mean(dim=(0, 2, 3)), rtol=1e-4, atol=1e-6)
    unbiased = a.var(dim=(0, 2, 3), unbiased=False) * n / (n - 1)
    np.testing.assert_allclose(norm.running_var.double(), unbiased, rtol=1e-4, atol=1e-6)
    assert norm.momentum == 0.1 and not net.training
    again, _ = fit_crop_classifier(shape_cache, parts["train"], parts["val"], CLASSES, epochs=3, seed=0)
    for key, value in net.state_dict().items():
        torch.testing.assert_close(again.state_dict()[key], value, rtol=0, atol=0)


def test_crops_that_carry_no_class_give_near_uniform_probabilities(tmp_path):
    """The plain synthetic crops do not depend on the class (i % 4): their fitted weight flattens them. Two
    training flights and four validation flights (on one flight of 8 frames the weight follows chance)."""
    cache = Cache(make_synthetic_cache(tmp_path, n_sequences=6, per_sequence=8, seed=1))
    net, fit = fit_crop_classifier(cache, np.arange(16), np.arange(16, 48), CLASSES, epochs=40, seed=0)
    probs = crop_probs(net, cache, np.arange(len(cache)))
    assert fit["weight"] < 0.1 and probs.max() < 0.4, (fit, probs.max())


def test_a_bad_file_is_named(tmp_path):
    net = CropClassifier(CLASSES)
    path = tmp_path / CROP_CLASSIFIER_FILE
    save_crop_classifier(path, net, {})
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(
        FormatError, match="crop_classifier.pt: unreadable crop classifier, truncated or corrupt"
    ):
        read_crop_classifier(path)
    torch.save({"format": "something-else"}, path)
    with pytest.raises(FormatError, match="not a prinet-crop-classifier file"):
        read_crop_classifier(path)
    save_crop_classifier(path, CropClassifier((0, 1)), {})
    with pytest.raises(FormatError, match=r"classes \[0, 1\], the run's are \[0, 1, 2, 3\]"):
        run_crop_classifier(tmp_path, CLASSES)
    assert run_crop_classifier(tmp_path / "nothing", CLASSES) is None
    with pytest.raises(ValueError, match=r"expected left and right crops \(B, 3, H, W\) of one shape"):
        net(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 9))


def test_a_stage_copies_its_source_and_fits_none_without_classes(shape_cache, tmp_path):
    parts = _parts(shape_cache)
    source, out = tmp_path / "source", tmp_path / "out"
    source.mkdir(), out.mkdir()
    fit = crop_stage(source, shape_cache, parts, CLASSES, epochs=2, seed=0)
    assert len(fit["val_accuracy_by_epoch"]) == 2 and (source / CROP_CLASSIFIER_FILE).is_file()
    assert crop_stage(out, shape_cache, parts, CLASSES, epochs=2, seed=0, source=source) == {
        "copied_from": str(source)
    }
    assert (out / CROP_CLASSIFIER_FILE).read_bytes() == (source / CROP_CLASSIFIER_FILE).read_bytes()
    assert crop_stage(tmp_path, shape_cache, parts, (), epochs=2, seed=0) is None
    assert crop_stage(tmp_path, shape_cache, parts, CLASSES, epochs=0, seed=0) is None
    assert not (tmp_path / CROP_CLASSIFIER_FILE).exists()


def test_the_crops_multiply_the_track_decision():
    probs = np.array([[0.6, 0.4], [0.55, 0.45], [0.7, 0.3]])
    appearance = np.array([[0.2, 0.8], [0.3, 0.7], [0.5, 0.5]])
    groups = np.zeros(3, np.int64)
    # per frame: the product, renormalised
    product = probs * appearance
    product /= product.sum(axis=1, keepdims=True)
    index, prob = track_classes.per_frame(probs, appearance=appearance)
    np.testing.assert_array_equal(index, product.argmax(axis=1))
    np.testing.assert_allclose(prob, product.max(axis=1), rtol=1e-12)
    assert index.tolist() == [1, 1, 0] and track_classes.per_frame(probs)[0].tolist() == [0, 0, 0]
    # online: the running mean of probs times the geometric mean of the crops up to each frame
    n = np.arange(1, 4)[:, None]
    running = (np.cumsum(probs, axis=0) / n) * np.exp(np.cumsum(np.log(appearance), axis=0) / n)
    running /= running.sum(axis=1, keepdims=True)
    index, prob = track_classes.online(probs, groups, appearance=appearance)
    np.testing.assert_allclose(prob, running.max(axis=1), rtol=1e-12)
    np.testing.assert_array_equal(index, running.argmax(axis=1))
    offline = track_classes.offline(probs, groups, appearance=appearance)
    assert offline[0].tolist() == [index[-1]] * 3
    # with a size: its posterior, times the crops
    posterior = lambda mean, k: np.tile([0.9, 0.1], (len(mean), 1))  # noqa: E731
    sized = track_classes.per_frame(probs, None, np.log([0.5, 0.5, 0.5]), posterior, appearance)
    expect = np.array([0.9, 0.1]) * appearance
    np.testing.assert_allclose(sized[1], (expect / expect.sum(axis=1, keepdims=True)).max(axis=1), rtol=1e-12)
    with pytest.raises(ValueError, match=r"expected appearance \(3, 2\), found \(3, 3\)"):
        track_classes.per_frame(probs, appearance=np.full((3, 3), 1 / 3))


def test_the_shade_counts_over_a_flight_by_its_mean_cues():
    """With shade cues, a flight's appearance is the crops' geometric mean times the shade's evidence of the
    frames' mean cues (an unknown frame, NaN, left out of the mean and saying nothing of itself)."""
    probs = np.array([[0.6, 0.4], [0.55, 0.45], [0.7, 0.3], [0.5, 0.5]])
    crops = np.array([[0.2, 0.8], [0.3, 0.7], [0.5, 0.5], [0.6, 0.4]])
    cues = np.array([[1.0, 0.0], [np.nan, 0.0], [3.0, 2.0], [0.5, 1.0]])
    calls = []

    def evidence(mean, n):  # a stand-in: class 1's log evidence grows with the mean's first cue, times n
        calls.append((mean.copy(), n.copy()))
        return np.column_stack([np.zeros(len(mean)), mean[:, 0] * n])

    looks = track_classes.Appearance(crops, cues, evidence)
    groups = np.zeros(4, np.int64)
    # per frame: its own cues at n = 1, nothing where unknown
    own = probs * crops * np.exp(np.column_stack([np.zeros(4), [1.0, 0.0, 3.0, 0.5]]))
    own /= own.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(
        track_classes.per_frame(probs, appearance=looks)[1], own.max(axis=1), rtol=1e-12
    )
    # online: the known frames' running mean (frame 2 unknown: the mean of frame 1 alone, n 1)
    mean, n = np.array([1.0, 1.0, 2.0, 1.5]), np.array([1, 1, 2, 3])
    count = np.arange(1, 5)[:, None]
    running = np.cumsum(probs, axis=0) / count * np.exp(np.cumsum(np.log(crops), axis=0) / count)
    running *= np.exp(np.column_stack([np.zeros(4), mean * n]))
    running /= running.sum(axis=1, keepdims=True)
    calls.clear()
    index, prob = track_classes.online(probs, groups, appearance=looks)
    np.testing.assert_allclose(prob, running.max(axis=1), rtol=1e-12)
    np.testing.assert_array_equal(index, running.argmax(axis=1))
    np.testing.assert_array_equal(calls[0][1], n)
    # the frames' own cues as probabilities alone would have been the geometric mean: a different answer
    alone = np.cumsum(np.log(crops) + np.column_stack([np.zeros(4), [1.0, 0.0, 3.0, 0.5]]), axis=0) / count
    geometric = np.cumsum(probs, axis=0) / count * np.exp(alone)
    assert not np.allclose(geometric / geometric.sum(axis=1, keepdims=True), running)
    assert track_classes.offline(probs, groups, appearance=looks)[0].tolist() == [index[-1]] * 4
    # a flight of other frames: its rows only
    assert track_classes.Appearance(crops, cues, evidence)[np.array([0, 2])].shade.tolist() == [
        [1, 0],
        [3, 2],
    ]
    with pytest.raises(ValueError, match=r"expected shade cues \(4, D\) with their evidence, found \(3, 2\)"):
        track_classes.online(probs, groups, appearance=track_classes.Appearance(crops, cues[:3], evidence))
    with pytest.raises(ValueError, match="with their evidence"):
        track_classes.online(probs, groups, appearance=track_classes.Appearance(crops, cues))


def test_the_layer_sizes():
    """Four conv blocks 6-16-32-64-64 (3x3 with bias, batch norm) and a linear layer to C: 61 556 at C = 4."""
    net = CropClassifier(CLASSES)
    widths = (6, 16, 32, 64, 64)
    convs = sum(
        i * o * 9 + o + 2 * o for i, o in zip(widths, widths[1:])
    )  # weights, bias, BN scale and shift
    assert sum(p.numel() for p in net.parameters()) == convs + 64 * 4 + 4 == 61556
    assert net(torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)).shape == (2, 4)
    with pytest.raises(ValueError, match="at least 2 classes"):
        CropClassifier((3,))
