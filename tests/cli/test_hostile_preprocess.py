"""`prinet preprocess` given bad input: one line naming the option, key or file; no cache left behind. A rerun
verifies the shards it reuses; the cache reader names a damaged shard and field."""

import dataclasses
import shutil
import warnings

import cv2
import numpy as np
import pytest
import yaml

from prinet.cli import main
from prinet.config import to_dict
from prinet.preprocess.build import build_cache
from prinet.preprocess.cache import Cache
from prinet.profiles import cache_profile
from tests.fixtures.cli import Case, check_case


def damaged(change):
    """A prepare step: copy the session's first flight to ``{tmp}/data`` and apply ``change(root)``."""

    def prepare(tmp, ctx):
        copy_first_flight(ctx["sim_data"], tmp / "data")
        change(tmp / "data")

    return prepare


def copy_first_flight(src, dst):
    shutil.copytree(src / "train" / "seq0001", dst / "train" / "seq0001")
    shutil.copy(src / "calib.yaml", dst / "calib.yaml")


def config_file(text: str):
    def prepare(tmp, ctx):
        (tmp / "c.yaml").write_text(text)

    return prepare


def each(root, folder, change, pick=slice(None)):
    for path in sorted(root.glob(f"train/*/{folder}/*"))[pick]:
        change(path)


def nan_cloud(path):
    arr = np.load(path)
    np.save(path, np.full_like(arr, np.nan))


def complex_cloud(path):
    np.save(path, np.load(path).astype(np.complex64))


def far_label(path):
    np.save(path, np.array([1e9, 0.0, 0.0]))


def small_png(path):
    cv2.imwrite(str(path), np.zeros((50, 60, 3), np.uint8))


def junk_out(tmp, ctx):
    (tmp / "out").mkdir()
    (tmp / "out" / "notes.txt").write_text("mine")


ARGS = ("preprocess", "--data", "{sim_data}", "--out", "{tmp}/out", "--no-progress", "--workers", "1")
DAMAGED = ("preprocess", "--data", "{tmp}/data", "--out", "{tmp}/out", "--no-progress", "--workers", "1")
NO_CACHE = ("out/manifest.json", "out/shards")
CASES = [
    Case(
        "workers 0",
        ("preprocess", "--data", "{sim_data}", "--out", "{tmp}/out", "--workers", "0"),
        2,
        "argument --workers",
        ("out",),
    ),
    Case(
        "workers -1",
        ("preprocess", "--data", "{sim_data}", "--out", "{tmp}/out", "--workers", "-1"),
        2,
        "argument --workers",
        ("out",),
    ),
    Case(
        "foreign out folder",
        ARGS,
        1,
        "not empty and not a prinet cache (holds notes.txt)",
        NO_CACHE,
        junk_out,
    ),
    Case(
        "bad detector",
        (*ARGS, "--detector", "yolo"),
        1,
        "--detector: expected 'truth' or 'onnx:PATH', found 'yolo'",
        ("out",),
    ),
    Case(
        "crop_hw 20000",
        (*ARGS, "--config", "{tmp}/c.yaml"),
        1,
        "sample.roi.crop_hw [20000, 20000], sample.depth_hw [224, 224] with shard_size 256 (1 worker(s)) needs about",
        ("out",),
        config_file("sample:\n  roi:\n    crop_hw: [20000, 20000]\n"),
    ),
    Case(
        "crop_hw 0",
        (*ARGS, "--config", "{tmp}/c.yaml"),
        1,
        "c.yaml: sample.roi: RoiConfig.crop_hw: expected (H, W) >= 1, found (0, 64)",
        ("out",),
        config_file("sample:\n  roi:\n    crop_hw: [0, 64]\n"),
    ),
    Case(
        "malformed config",
        (*ARGS, "--config", "{tmp}/c.yaml"),
        1,
        "c.yaml: not valid YAML (",
        ("out",),
        config_file("sample: {roi: [\n"),
    ),
    Case(
        "binary calib.yaml",
        DAMAGED,
        1,
        "data/calib.yaml: not a text (YAML) file",
        ("out",),
        damaged(lambda root: (root / "calib.yaml").write_bytes(bytes(range(256)) * 8)),
    ),
    Case(
        "no bbox folders for the truth detector",
        (*DAMAGED, "--detector", "truth"),
        1,
        "(the truth detector reads the simulator's bbox/ folders; real data needs --detector onnx:PATH)",
        ("out",),
        damaged(lambda root: [shutil.rmtree(p) for p in root.glob("train/*/bbox")]),
    ),
    Case(
        "all clouds NaN",
        DAMAGED,
        1,
        "samples kept have an empty depth view (points dropped: non_finite ",
        ("out",),
        damaged(lambda root: each(root, "livox_avia", nan_cloud)),
    ),
    Case(
        "wrong-size PNG, strict",
        (*DAMAGED, "--strict"),
        1,
        "png: view size 30x50 differs from calib.yaml's 320x240",
        NO_CACHE,
        damaged(lambda root: each(root, "Image", small_png)),
    ),
    Case(
        "complex cloud, strict",
        (*DAMAGED, "--strict"),
        1,
        "expected a point cloud of shape (N, 3), found complex64",
        NO_CACHE,
        damaged(lambda root: each(root, "livox_avia", complex_cloud)),
    ),
    Case(
        "label 1e9 m, strict",
        (*DAMAGED, "--strict"),
        1,
        "label [1000000000.0, 0.0, 0.0] lies beyond 10000 m of the LiDAR",
        NO_CACHE,
        damaged(lambda root: each(root, "ground_truth", far_label)),
    ),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_preprocess(case, sim_data, tmp_path, capsys):
    check_case(case, tmp_path, capsys, sim_data=sim_data)


def test_wrong_size_pngs_are_skipped_counted_and_named(sim_data, tmp_path, caplog):
    copy_first_flight(sim_data, tmp_path / "data")
    bad = sorted((tmp_path / "data" / "train" / "seq0001" / "Image").glob("*.png"))[::2]
    for path in bad:
        small_png(path)
    manifest = build_cache(
        tmp_path / "data", tmp_path / "out", cache_profile("quick"), workers=1, progress=False
    )
    counts = manifest["counts"]
    assert counts["skipped"]["bad_file"] > 0 and counts["samples"] > 0
    assert counts["samples"] + sum(counts["skipped"].values()) == counts["paired_frames"]
    named = [line.split(": ")[1] for line in caplog.text.splitlines() if "view size 30x50 differs" in line]
    assert len(named) == counts["skipped"]["bad_file"] and set(named) <= {str(p) for p in bad}


def test_rerun_rebuilds_a_truncated_shard(sim_data, sim_cache, tmp_path, capsys):
    cache = tmp_path / "cache"
    shutil.copytree(sim_cache, cache)
    shard = Cache(sim_cache).manifest["shards"][1]["name"]
    left = cache / "shards" / shard / "left.npy"
    whole = left.read_bytes()
    left.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(ValueError, match=rf"shard {shard}, field left: truncated: {len(whole) // 2} bytes"):
        Cache(cache)
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump(to_dict(dataclasses.replace(cache_profile("quick"), shard_size=16))))
    argv = [
        "preprocess",
        "--data",
        str(sim_data),
        "--out",
        str(cache),
        "--config",
        str(config),
        "--workers",
        "1",
    ]
    assert main([*argv, "--no-progress"]) == 0
    assert left.read_bytes() == whole  # rebuilt bit for bit; the other shards were reused
    assert len(Cache(cache)) == len(Cache(sim_cache))


def test_infinite_cloud_rows_raise_no_warning(sim_data, tmp_path):
    copy_first_flight(sim_data, tmp_path / "data")

    def inf_rows(path):
        arr = np.load(path)
        arr[::3, 0], arr[1::3, 2] = np.inf, -np.inf
        np.save(path, arr)

    each(tmp_path / "data", "livox_avia", inf_rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        manifest = build_cache(
            tmp_path / "data", tmp_path / "out", cache_profile("quick"), workers=1, progress=False
        )
    assert manifest["counts"]["samples"] > 0 and manifest["counts"]["points_dropped"]["non_finite"] > 0


def test_more_workers_than_cores_are_lowered(sim_data, tmp_path, caplog, monkeypatch):
    monkeypatch.setattr("prinet.resources.cpu_count", lambda: 1)  # one core: a pool would be a runaway
    copy_first_flight(sim_data, tmp_path / "data")
    manifest = build_cache(
        tmp_path / "data", tmp_path / "out", cache_profile("quick"), workers=99, progress=False
    )
    assert manifest["counts"]["samples"] > 0
    assert "--workers 99: this machine has 1 core(s); using 1 process(es)" in caplog.text
