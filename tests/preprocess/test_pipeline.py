"""Preprocessing end to end on simulator output: alignment of every modality, skips, strictness, resume."""

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest

from prinet.data.mmaud import open_dataset
from prinet.data.sim.simulator import load_scenario, simulate
from prinet.geometry.camera import crop_affine
from prinet.geometry.se3 import transform_points
from prinet.preprocess import build
from prinet.preprocess.cache import Cache
from prinet.preprocess.detect import TruthDetectorConfig
from prinet.preprocess.roi import box_vector
from prinet.preprocess.sample import SampleProcessor
from prinet.profiles import cache_profile

SHARD = 24


def exact_config(**sample_overrides):
    cfg = cache_profile("quick")
    truth = TruthDetectorConfig(jitter=0.0, min_box_px=0.5)
    sample = dataclasses.replace(cfg.sample, **sample_overrides)
    detector = dataclasses.replace(cfg.detector, truth=truth)
    return dataclasses.replace(cfg, detector=detector, shard_size=SHARD, sample=sample)


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    scenario = dataclasses.replace(load_scenario("quick"), duration_s=5.0)
    simulate(scenario, root, sequences=2, seed=3)
    return root


@pytest.fixture(scope="module")
def cache(sim_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("cache")
    build.build_cache(sim_data, out, exact_config(), workers=1, progress=False)
    return Cache(out)


def test_manifest_counts_add_up(cache):
    counts = cache.manifest["counts"]
    assert counts["samples"] == len(cache) > 50
    assert counts["samples"] + sum(counts["skipped"].values()) == counts["paired_frames"]
    assert cache.manifest["fields"]["geo"] == {"shape": [5, 64, 64], "dtype": "float16"}
    assert sum(counts["per_sequence"].values()) == len(cache)
    assert np.isfinite(cache.target).all()


def test_box_vector_matches_the_simulator_box(cache, sim_data):
    ds = open_dataset(sim_data)
    by_time = {(s.sequence, round(s.t, 6)): s for seq in ds.sequences() for s in seq.samples()}
    rect = cache.rectified_left
    for i in range(0, len(cache), 7):
        rec = cache.record(i)
        sample = by_time[(cache.sequences[i], round(float(rec["t"]), 6))]
        true_left = sample.load_bbox()[0]
        np.testing.assert_allclose(rec["bbox"], box_vector(true_left, rect.hw), atol=1e-6)
        np.testing.assert_allclose(rec["box_px"][0], true_left, atol=1e-4)


def test_lidar_hits_on_the_drone_land_in_its_crop_at_the_predicted_depth(cache, sim_data):
    calib = open_dataset(sim_data).calib
    max_depth = cache.config["sample"]["geo"]["max_depth_m"]
    checked = 0
    for i in range(len(cache)):
        rec = cache.record(i)
        sparse = rec["geo"][4].astype(np.float32) * max_depth  # sparse_depth channel, metres
        hits = np.argwhere(sparse > 0)
        if rec["n_points"] == 0:  # kept, flagged: no LiDAR point in this view
            assert not len(hits)
            continue
        target_rect = transform_points(calib.left.rect_from_lidar, rec["target"][None].astype(np.float64))[0]
        # the depth the camera model predicts: the prism's z in the rectified frame, to within the drone's size
        assert abs(float(np.median(sparse[sparse > 0])) - target_rect[2]) < 1.0
        # ... at the pixels of the drone: its box mapped into the depth view (crop) coordinates
        aff = crop_affine(rec["view_px"].astype(np.float64), (64, 64))
        box = rec["box_px"][0].astype(np.float64)
        (c0, r0), (c1, r1) = aff @ [box[0], box[1], 1.0], aff @ [box[2], box[3], 1.0]
        margin = 1.5 + 0.25 * (c1 - c0)  # range noise, beam footprint
        inside = (hits[:, 1] >= c0 - margin) & (hits[:, 1] <= c1 + margin)
        inside &= (hits[:, 0] >= r0 - margin) & (hits[:, 0] <= r1 + margin)
        assert inside.mean() > 0.8, f"sample {i}: {inside.mean():.2f} of the hits inside the drone's box"
        checked += 1
    assert checked > 50


def test_both_crops_contain_the_drone(cache):
    darker = []
    for i in range(len(cache)):
        rec = cache.record(i)
        for side, name in ((0, "left"), (1, "right")):
            crop = cv2.cvtColor(np.ascontiguousarray(rec[name].transpose(1, 2, 0)), cv2.COLOR_RGB2GRAY)
            view = rec["view_px"] if side == 0 else _right_view(rec)
            aff = crop_affine(view.astype(np.float64), crop.shape)
            box = rec["box_px"][side].astype(np.float64)
            (c0, r0), (c1, r1) = aff @ [box[0], box[1], 1.0], aff @ [box[2], box[3], 1.0]
            mask = np.zeros(crop.shape, bool)
            mask[
                max(int(np.floor(r0)), 0) : int(np.ceil(r1)) + 1,
                max(int(np.floor(c0)), 0) : int(np.ceil(c1)) + 1,
            ] = True
            darker.append(crop[mask].mean() < crop[~mask].mean())
    assert np.mean(darker) > 0.9  # the drone is a dark blob against the sky (MMAUD.md)


def _right_view(rec):
    from prinet.preprocess.roi import crop_box

    cfg = cache_profile("quick").sample.roi
    return crop_box(rec["box_px"][1].astype(np.float64), cfg)


def test_full_depth_view(sim_data, tmp_path):
    cfg = exact_config(depth_view="full")
    ds = open_dataset(sim_data)
    proc = SampleProcessor(ds.calib, cfg.sample, cfg.detector)
    rec = next(r for s in ds.sequences()[0].samples()[:40] if not hasattr(r := proc.process(s), "reason"))
    rect = ds.calib.left.rectified
    np.testing.assert_allclose(rec.view_px, [-0.5, -0.5, rect.width - 0.5, rect.height - 0.5])
    u = rec.geo[1].astype(np.float32)
    assert u[0, 0] == pytest.approx(-1, abs=0.05) and u[0, -1] == pytest.approx(1, abs=0.05)


def corrupted_copy(sim_data, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(sim_data, root)
    seq = root / "train" / "seq0001"
    pngs = sorted((seq / "Image").glob("*.png"))
    for png in pngs[10:13]:
        png.write_bytes(png.read_bytes()[:100])  # truncated
    clouds = sorted((seq / "livox_avia").glob("*.npy"))
    for c in clouds[20:26]:
        pts = np.load(c)
        pts[: len(pts) // 2] = np.nan
        np.save(c, pts)
    for c in clouds[30:36]:
        np.save(c, np.zeros((24000, 3)))  # an all-zero (empty) cloud
    return root, set(pngs[10:13])


def test_bad_input_is_skipped_and_counted_or_fatal_under_strict(sim_data, tmp_path):
    root, broken = corrupted_copy(sim_data, tmp_path)
    paired_broken = sum(
        s.frames["Image"].path in broken for seq in open_dataset(root).sequences() for s in seq.samples()
    )
    assert paired_broken >= 1
    manifest = build.build_cache(root, tmp_path / "c", exact_config(), workers=1, progress=False)
    counts = manifest["counts"]
    assert counts["skipped"]["bad_file"] == paired_broken
    assert counts["skipped"]["no_points_in_roi"] == 0  # kept with an empty depth view, flagged
    assert counts["empty_views"] >= 6 and (Cache(tmp_path / "c").column("n_points") == 0).sum() >= 6
    assert counts["points_dropped"]["non_finite"] > 1000
    cache = Cache(tmp_path / "c")
    assert np.isfinite(cache.column("geo").astype(np.float32)).all()
    with pytest.raises(ValueError, match=r"train/seq0001 @ .*(bad_file|no_points_in_roi)"):
        build.build_cache(root, tmp_path / "strict", exact_config(), workers=1, strict=True, progress=False)


def test_interrupted_run_keeps_complete_shards_and_resumes(sim_data, tmp_path, monkeypatch):
    out = tmp_path / "c"
    calls = {"n": 0}
    real = SampleProcessor.process

    def crash_midway(self, sample):
        calls["n"] += 1
        if calls["n"] == SHARD * 2 + 5:
            raise KeyboardInterrupt
        return real(self, sample)

    monkeypatch.setattr(SampleProcessor, "process", crash_midway)
    with pytest.raises(KeyboardInterrupt):
        build.build_cache(sim_data, out, exact_config(), workers=1, progress=False)
    monkeypatch.setattr(SampleProcessor, "process", real)
    shards = sorted(p.name for p in (out / "shards").iterdir())
    assert len(shards) == 2 and all((out / "shards" / s / "meta.json").is_file() for s in shards)
    assert not (out / "manifest.json").exists()
    before = {s: (out / "shards" / s / "geo.npy").stat().st_mtime_ns for s in shards}
    manifest = build.build_cache(sim_data, out, exact_config(), workers=1, progress=False)
    assert {s: (out / "shards" / s / "geo.npy").stat().st_mtime_ns for s in shards} == before  # reused
    clean = build.build_cache(sim_data, tmp_path / "clean", exact_config(), workers=1, progress=False)
    assert manifest["counts"] == clean["counts"] and manifest["shards"] == clean["shards"]
    a, b = Cache(out), Cache(tmp_path / "clean")
    np.testing.assert_array_equal(a.column("geo"), b.column("geo"))


def test_parallel_equals_serial_and_other_configs_are_refused(sim_data, cache, tmp_path):
    out = tmp_path / "par"
    build.build_cache(sim_data, out, exact_config(), workers=2, progress=False)
    par = Cache(out)
    np.testing.assert_array_equal(par.column("left"), cache.column("left"))
    np.testing.assert_array_equal(par.target, cache.target)
    with pytest.raises(ValueError, match="cache was made with config hash"):
        build.build_cache(sim_data, out, cache_profile("quick"), workers=1, progress=False)
    assert json.loads((out / "manifest.json").read_text())["config_hash"] == par.manifest["config_hash"]


def test_missed_detections_are_skipped_and_counted(sim_data, tmp_path):
    base = exact_config()
    cfg = dataclasses.replace(
        base, detector=dataclasses.replace(base.detector, truth=TruthDetectorConfig(miss_prob=1.0))
    )
    with pytest.raises(ValueError, match="no_detection_left"):
        build.build_cache(sim_data, tmp_path / "strict", cfg, workers=1, strict=True, progress=False)
    # a cache of no sample is a failure naming the skip counts, and leaves nothing behind
    with pytest.raises(
        ValueError, match=r"no sample kept of (\d+) paired frames \(skipped: no_detection_left \1\)"
    ):
        build.build_cache(sim_data, tmp_path / "c", cfg, workers=1, progress=False)
    assert not (tmp_path / "c").exists()


def test_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    from prinet.cli import main

    assert main(["preprocess", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "c")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("prinet preprocess: error:") and "nowhere" in err[0]
