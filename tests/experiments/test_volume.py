"""data-volume (Fig. 5): exact arithmetic for x^n and z, wire bytes equal to the codec's messages, file-counted
stages equal to the files' sizes, a figure drawn from the JSON alone, and bad input named in one line."""

import json
import os
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from prinet.data.mmaud import open_dataset
from prinet.data.sim.simulator import load_scenario, simulate
from prinet.data.splits import RunSplit
from prinet.deploy.codec import decode_request, encode_request
from prinet.experiments import volume
from prinet.experiments.volume import measure_volume
from prinet.plots import plot_data_volume
from prinet.preprocess.build import build_cache
from prinet.preprocess.cache import Cache
from prinet.profiles import cache_profile
from tests.fixtures.cli import SCENARIO


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("volume_sim")
    (root / "tiny.yaml").write_text(SCENARIO)
    simulate(load_scenario(root / "tiny.yaml"), root / "data", seed=11)
    return root / "data"


@pytest.fixture(scope="module")
def cache(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("volume_cache") / "cache"
    build_cache(data, out, cache_profile("quick"), workers=1, progress=False)
    return Cache(out)


@pytest.fixture(scope="module")
def test_idx(cache):
    """The samples of the last sequence, less its first two (a subset, so counting all files would fail)."""
    last = sorted(set(cache.sequences))[-1]
    return np.flatnonzero(cache.sequences == last)[2:]


def stage(metrics, name):
    return next(s for s in metrics["stages"] if s["name"] == name)


def reduction(metrics, src, dst):
    return next(r for r in metrics["reductions"] if r["from"] == src and r["to"] == dst)


@pytest.mark.parametrize("k", [8, 16, 32, 64])
def test_latent_and_fused_feature_bytes_are_exact(k, data, cache, test_idx):
    m = measure_volume(data, cache.root, k=k, test=test_idx)
    n = len(test_idx)
    assert m["frames"] == n and m["k"] == k
    z, x_n = stage(m, "z"), stage(m, "x_n")
    assert (z["bytes_per_frame"], z["bytes_total"], z["shape"], z["dtype"]) == (
        k * 4,
        k * 4 * n,
        [k],
        "float32",
    )
    assert (x_n["bytes_per_frame"], x_n["bytes_total"], x_n["shape"]) == (2 * 128 * 4, 2 * 128 * 4 * n, [256])
    assert reduction(m, ["x_n"], ["z"])["fraction"] == 1 - k * 4 / (2 * 128 * 4)
    if k == 32:
        assert reduction(m, ["x_n"], ["z"])["fraction"] == 0.875  # the paper's 87.5 %, computed
        assert reduction(m, ["x_n"], ["z"])["fold"] == 8.0


def test_wire_bytes_are_the_lengths_of_real_requests(data, cache, test_idx):
    k = 16
    m = measure_volume(data, cache.root, k=k, test=test_idx)
    rng = np.random.default_rng(5)  # other values than the module's stand-in: sizes do not depend on them
    rec = cache.read(test_idx, ("bbox", "t"))
    for dtype in ("f32", "f16", "i8"):
        lengths = []
        for i in range(len(test_idx)):
            z = rng.standard_normal(k).astype(np.float32) * 3
            msg = encode_request(i, rec["t"][i], z, rng.standard_normal(3), rec["bbox"][i, 4:6], dtype)
            assert decode_request(msg, k).z.shape == (k,)
            lengths.append(len(msg))
        wire = stage(m, f"wire_{dtype}")
        assert wire["how"] == "measured" and wire["bytes_total"] == sum(lengths)
        assert wire["bytes_per_frame"] == pytest.approx(sum(lengths) / len(lengths), rel=1e-12)
    # the payload itself: k values of 4, 2 and 1 bytes
    assert stage(m, "wire_f32")["bytes_total"] - stage(m, "wire_f16")["bytes_total"] == 2 * k * len(test_idx)


def test_file_stages_are_the_sizes_of_the_test_frames_files(data, cache, test_idx):
    m = measure_volume(data, cache.root, k=32, test=test_idx)
    ds = open_dataset(data)
    by_key = {(s.sequence, s.t): s for seq in ds.sequences() for s in seq.samples()}
    images = [by_key[(cache.sequences[i], float(cache.t[i]))].frames["Image"].path for i in test_idx]
    clouds = [by_key[(cache.sequences[i], float(cache.t[i]))].frames["livox_avia"].path for i in test_idx]
    assert len(set(images)) == len(test_idx)
    assert stage(m, "raw_images")["bytes_total"] == sum(os.path.getsize(p) for p in images)
    assert stage(m, "raw_clouds")["bytes_total"] == sum(os.path.getsize(p) for p in clouds)
    h, w2, c = cv2.imread(str(images[0])).shape
    assert stage(m, "images_decoded")["bytes_total"] == h * w2 * c * len(test_idx)
    assert stage(m, "images_decoded")["shape"] == [h, w2, c]
    rec = cache.record(int(test_idx[0]))
    assert stage(m, "crops")["bytes_per_frame"] == rec["left"].nbytes + rec["right"].nbytes == 2 * 3 * 64 * 64
    assert stage(m, "geo_stored")["bytes_per_frame"] == rec["geo"].nbytes == 5 * 64 * 64 * 2
    assert stage(m, "geo_f32")["bytes_per_frame"] == rec["geo"].astype(np.float32).nbytes
    raw = reduction(m, ["raw_images", "raw_clouds"], ["z"])
    total = stage(m, "raw_images")["bytes_total"] + stage(m, "raw_clouds")["bytes_total"]
    assert raw["fold"] == total / (32 * 4 * len(test_idx))


def test_split_and_run_choose_the_test_frames_and_k(data, cache, test_idx, monkeypatch):
    seqs = sorted(set(cache.sequences))
    split = RunSplit((seqs[0],), (), (seqs[-1],), 0, 2, 0.2, 0)
    m = measure_volume(None, cache.root, test=split)  # the data folder from the manifest's source
    assert m["frames"] == int((cache.sequences == seqs[-1]).sum()) and m["test"]["sequences"] == [seqs[-1]]
    assert m["k"] == 32 and m["run"] is None
    run = SimpleNamespace(
        model=SimpleNamespace(name="prinet", config=SimpleNamespace(latent_dim=16)), split=split
    )
    monkeypatch.setattr("prinet.train.records.read_run_record", lambda path: run)
    m = measure_volume(data, cache.root, run_dir="some/run")
    assert m["k"] == 16 and m["model"] == "prinet" and m["frames"] == int((cache.sequences == seqs[-1]).sum())
    with pytest.raises(ValueError, match="k: 8 given, but the run some/run was trained with latent_dim 16"):
        measure_volume(data, cache.root, run_dir="some/run", k=8)
    run.model.name = "image_only"
    with pytest.raises(ValueError, match="a image_only run has no bottleneck latent z"):
        measure_volume(data, cache.root, run_dir="some/run")


def test_bad_input_is_named(data, cache, test_idx, tmp_path, exp_cache):
    with pytest.raises(ValueError, match="the cache was built from synthetic, which is not a folder here"):
        measure_volume(None, exp_cache, test=[0])  # a cache whose raw files are not where its manifest says
    with pytest.raises(ValueError, match=r"test: cache index out of range"):
        measure_volume(data, cache.root, test=[0, 10**6])
    with pytest.raises(ValueError, match=r"test: expected \(N,\) integer sample indices"):
        measure_volume(data, cache.root, test=[0.5])
    with pytest.raises(ValueError, match="k: expected >= 1, found 0"):
        measure_volume(data, cache.root, k=0, test=test_idx)
    with pytest.raises(ValueError, match="labelled sequences; a test split plus 5 folds needs"):
        measure_volume(data, cache.root)  # the default 8:2 split needs more flights than 2
    other = tmp_path / "other"
    simulate(load_scenario(data.parent / "tiny.yaml"), other, sequences=2, seed=99)
    with pytest.raises(ValueError, match=r"no paired frame of .* give the dataset the cache was built from"):
        measure_volume(other, cache.root, test=test_idx)


def test_png_header_is_checked(tmp_path):
    bad = tmp_path / "x.png"
    bad.write_bytes(b"not a png at all, no header here")
    with pytest.raises(ValueError, match="x.png: not a PNG file"):
        volume.png_shape(bad)


def test_figure_is_drawn_from_the_json_alone(data, cache, test_idx, tmp_path):
    metrics = measure_volume(data, cache.root, k=32, test=test_idx)
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(metrics, allow_nan=False))
    png = tmp_path / "volume.png"
    plot_data_volume(json.loads(path.read_text()), png)
    head = png.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and int.from_bytes(head[16:20], "big") > 600
    assert not list(tmp_path.glob(".*.tmp"))


def test_request_bytes_follow_the_sequence_numbers_width():
    """msgpack widens seq at 128 and 256; wire version 2 sends it modulo 2^16, so 65536 costs a fixint again."""
    seqs = np.array([0, 127, 128, 255, 256, 65535, 65536])
    t, box = np.full(len(seqs), 1.7e9), np.zeros((len(seqs), 2))
    sizes = volume.request_bytes(32, "f16", seqs, t, box)
    z = np.ones(32, np.float32)
    want = [len(encode_request(int(s), 1.7e9, z, np.ones(3), np.zeros(2), "f16")) for s in seqs]
    assert sizes.tolist() == want
    assert (np.array(want) - want[0]).tolist() == [0, 0, 1, 1, 2, 2, 0]  # fixint, uint8, uint16, wrapped
