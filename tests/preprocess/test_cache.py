import json

import numpy as np
import pytest
import torch

from prinet.preprocess.cache import Cache, check_compatible, write_shard
from prinet.preprocess.dataset import CacheDataset, NoiseConfig, Occlusion, PointDropout, collate_batches
from prinet.profiles import cache_profile
from tests.fixtures.synthetic_cache import make_synthetic_cache, synthetic_records


def test_round_trip_and_memory_map(tmp_path):
    make_synthetic_cache(tmp_path, n_sequences=3, per_sequence=7)
    cache = Cache(tmp_path)
    assert len(cache) == 21 and list(np.unique(cache.sequences)) == [
        "train/seq0000",
        "train/seq0001",
        "train/seq0002",
    ]
    assert cache.target.shape == (21, 3) and cache.channels == ("depth", "u", "v", "hit", "sparse_depth")
    rec = cache.record(8)
    assert (
        rec["left"].dtype == np.uint8 and rec["geo"].dtype == np.float16 and rec["geo"].shape == (5, 64, 64)
    )
    assert isinstance(cache._shards[0]["geo"], np.memmap)
    np.testing.assert_array_equal(rec["target"], cache.target[8])
    # a subset of fields reads the same values as the whole record, across shards and in the asked order
    idx = np.array([20, 3, 8])
    some = cache.read(idx, ("points", "target"))
    whole = cache.read(idx)
    assert list(some) == ["points", "target"]
    for name in some:
        np.testing.assert_array_equal(some[name], whole[name])
    with pytest.raises(ValueError, match="no field 'depth'"):
        cache.read(idx, ("depth",))


def test_dataset_yields_batches_in_order(tmp_path):
    make_synthetic_cache(tmp_path, n_sequences=2, per_sequence=5)
    cache = Cache(tmp_path)
    ds = CacheDataset(cache, indices=np.array([7, 1, 4]))
    loader = torch.utils.data.DataLoader(ds, batch_size=3, collate_fn=collate_batches)
    batch = next(iter(loader))
    assert batch.left.shape == (3, 3, 64, 64) and batch.left.dtype == torch.float32
    assert 0.0 <= batch.left.min() and batch.left.max() <= 1.0
    np.testing.assert_array_equal(batch.target.numpy(), cache.target[[7, 1, 4]])
    assert batch.n_points.dtype == torch.int64 and batch.geo.dtype == torch.float32


def test_noise_is_seeded_and_changes_inputs(tmp_path):
    make_synthetic_cache(tmp_path, n_sequences=1, per_sequence=4)
    cache = Cache(tmp_path)
    clean = CacheDataset(cache).__getitems__([0, 1, 2, 3])
    noise = NoiseConfig(mask_size_px=40, mask_ratio=0.5, seed=1)
    a = CacheDataset(cache, noise=noise).__getitems__([0, 1, 2, 3])
    b = CacheDataset(cache, noise=noise).__getitems__([3, 2, 1, 0])
    torch.testing.assert_close(a.left, b.left.flip(0))  # per-sample seeding, not per call order
    torch.testing.assert_close(a.geo, b.geo.flip(0))
    occluded = (a.left == 0).all(dim=1).sum(dim=(1, 2))
    assert (occluded >= (40 * 64 // 224) ** 2 * 0.9).all()  # a 11-px square at 64 px
    assert not torch.equal(a.geo, clean.geo)
    assert a.geo[:, 3].sum() <= clean.geo[:, 3].sum()  # fewer points -> fewer hit pixels
    zero = CacheDataset(cache, noise=NoiseConfig(mask_ratio=0.0)).__getitems__([0, 1])
    torch.testing.assert_close(zero.geo, clean.geo[:2])


def test_resplat_with_all_points_reproduces_cached_geo(tmp_path):
    """Depth signal loss re-renders from the cached points; with none dropped it equals the cached tensor."""
    make_synthetic_cache(tmp_path, n_sequences=1, per_sequence=3)
    cache = Cache(tmp_path)
    ds = CacheDataset(cache, noise=NoiseConfig(mask_ratio=1e-12, seed=0))
    torch.testing.assert_close(
        ds.__getitems__([0, 1, 2]).geo, CacheDataset(cache).__getitems__([0, 1, 2]).geo
    )


def test_point_dropout_depends_on_seed_epoch_and_sample_only(tmp_path):
    """Training-time signal loss: thinned views differ per epoch, are reproducible, and drop points for good."""
    make_synthetic_cache(tmp_path, n_sequences=2, per_sequence=10)
    cache = Cache(tmp_path)
    clean = CacheDataset(cache).__getitems__(list(range(20)))
    ds = CacheDataset(cache, dropout=PointDropout(fraction=1.0, seed=5))
    e0 = ds.__getitems__([(i, 0) for i in range(20)])
    again = CacheDataset(cache, dropout=PointDropout(fraction=1.0, seed=5)).__getitems__(
        [(i, 0) for i in reversed(range(20))]
    )
    torch.testing.assert_close(e0.geo, again.geo.flip(0))  # per sample, not per call order
    e1 = ds.__getitems__([(i, 1) for i in range(20)])
    assert not torch.equal(e0.n_points, e1.n_points)  # a fresh draw each epoch
    assert (e0.n_points <= clean.n_points).all() and (e0.n_points < clean.n_points).any()
    empty = e0.n_points == 0
    assert empty.any(), "a fifth of the thinned samples lose every point"
    assert (e0.geo[empty][:, [0, 3, 4]] == 0).all() and (e0.points[empty] == 0).all()  # depth, hit, sparse
    # the kept points are a subset of the cached ones
    partial = (e0.n_points > 0) & (e0.n_points < clean.n_points)
    assert partial.any()
    row = int(torch.argmax(partial.int()))
    kept = e0.points[row, : e0.n_points[row]]
    assert (kept[:, None] == clean.points[row, : clean.n_points[row]][None]).all(-1).any(1).all()
    none = CacheDataset(cache, dropout=PointDropout(fraction=0.0)).__getitems__([(i, 3) for i in range(20)])
    torch.testing.assert_close(none.geo, clean.geo)
    with pytest.raises(ValueError, match="PointDropout.fraction"):
        PointDropout(fraction=1.5)


def test_training_occlusion_is_the_evaluation_square_drawn_per_sample_and_epoch(tmp_path):
    make_synthetic_cache(tmp_path, n_sequences=2, per_sequence=10)
    cache = Cache(tmp_path)
    clean = CacheDataset(cache).__getitems__(list(range(20)))
    assert clean.index is not None
    ds = CacheDataset(cache, occlusion=Occlusion(fraction=1.0, seed=5))
    e0 = ds.__getitems__([(i, 0) for i in range(20)])
    again = ds.__getitems__([(i, 0) for i in reversed(range(20))])
    torch.testing.assert_close(e0.left, again.left.flip(0))  # per sample, not per call order
    assert e0.index is None  # crops no longer as cached: no reuse of a frozen encoder's output
    blacked = ((e0.left == 0) & (clean.left != 0)).flatten(1).any(1)
    assert blacked.float().mean() > 0.5  # U(0, 40) px at 224 px: most squares cover a pixel at 64 px
    changed = e0.left != clean.left
    assert (e0.left[changed] == 0).all()  # only blacked out, nothing else touched
    torch.testing.assert_close(e0.geo, clean.geo)  # the depth view is left alone
    e1 = ds.__getitems__([(i, 1) for i in range(20)])
    assert not torch.equal(e0.left, e1.left)  # a fresh draw each epoch
    # the squares are the evaluation's: the same side and rng give the same square
    rng = np.random.default_rng([5, 0, 3, 1])
    side = Occlusion(fraction=1.0, seed=5).side_px(rng)
    fields = cache.read(np.array([3]))
    CacheDataset._occlude(0, fields, rng, side, 1)
    torch.testing.assert_close(torch.from_numpy(fields["left"][0]).float() / 255, e0.left[3])
    none = CacheDataset(cache, occlusion=Occlusion(fraction=0.0)).__getitems__([(i, 3) for i in range(20)])
    torch.testing.assert_close(none.left, clean.left)
    with pytest.raises(ValueError, match="Occlusion"):
        Occlusion(fraction=-0.1)


def test_refuses_foreign_or_broken_caches(tmp_path):
    with pytest.raises(ValueError, match="not a prinet cache"):
        Cache(tmp_path)
    make_synthetic_cache(tmp_path, n_sequences=1, per_sequence=2)
    with pytest.raises(ValueError, match="cache was made with config hash"):
        check_compatible(tmp_path, cache_profile("paper"))
    check_compatible(tmp_path, cache_profile("quick"))
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["version"] = 99
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="expected format 'prinet-cache' version 1"):
        Cache(tmp_path)


def test_truncated_field_is_named(tmp_path):
    make_synthetic_cache(tmp_path, n_sequences=1, per_sequence=3)
    path = next((tmp_path / "shards").iterdir()) / "geo.npy"
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(
        ValueError, match=r"geo\.npy: shard train__seq0000__00000, field geo: truncated: 200 bytes"
    ):
        Cache(tmp_path)


def test_shard_write_is_atomic(tmp_path, monkeypatch):
    config = cache_profile("quick")
    records = synthetic_records(3, config, np.random.default_rng(0))
    calls = {"n": 0}
    real_save = np.save

    def failing_save(path, arr):
        calls["n"] += 1
        if calls["n"] == 4:
            raise OSError("disk full")
        real_save(path, arr)

    monkeypatch.setattr(np, "save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        write_shard(tmp_path, "s__00000", records, {"config_hash": "x"}, config.sample)
    assert not (tmp_path / "shards" / "s__00000").exists()  # nothing half-written under the final name
    monkeypatch.setattr(np, "save", real_save)
    write_shard(tmp_path, "s__00000", records, {"config_hash": "x"}, config.sample)
    assert (tmp_path / "shards" / "s__00000" / "meta.json").is_file()
