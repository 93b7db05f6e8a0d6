"""A run directory end to end on a tiny cache: contents, overwrite protection, exact resume, atomic checkpoints."""

import hashlib
import json
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from prinet.config import from_dict
from prinet.data.splits import RunSplit
from prinet.preprocess.cache import Cache
from prinet.train import TrainConfig, read_checkpoint, train_run
from prinet.train.checkpoint import load_model
from prinet.train.data import part_indices
from tests.fixtures.synthetic_cache import make_synthetic_cache

TINY = TrainConfig(n_folds=2, batch_size=4, max_epochs=1, log_every_n_steps=1)


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_run_directory_holds_config_checkpoints_metrics_and_normalisation(tiny_cache, tmp_path):
    run = tmp_path / "run"
    summary = train_run(run, tiny_cache, "depth_only", train=TINY, progress=False)
    assert summary["finished"] and summary["global_step"] == 2 and summary["best_epoch"] == 0
    names = {p.name for p in run.iterdir()}
    assert {
        "config.json",
        "normalisation.json",
        "best.ckpt",
        "last.ckpt",
        "metrics.csv",
        "summary.json",
    } <= names
    assert not [n for n in names if n.endswith(".tmp")]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"]["name"] == "depth_only" and cfg["train"]["batch_size"] == 4 and cfg["seed"] == 0
    assert cfg["data"]["cache_hash"] == Cache(tiny_cache).manifest["config_hash"]
    assert (
        cfg["optimizer"]["groups"]["new"]["lr"] == TINY.lr_new and "encoder" not in cfg["optimizer"]["groups"]
    )
    assert cfg["optimizer"]["name"] == "AdamW" and cfg["optimizer"]["schedule"] == "onecycle"
    assert set(cfg["versions"]) >= {"torch", "lightning", "prinet", "python"} and "git" in cfg
    # normalisation = statistics of exactly the training sequences' targets, in the ray space (default): the
    # synthetic boxes are centred on the UAV, so the offsets from the box ray are 0 and z is the depth
    cache = Cache(tiny_cache)
    train_idx = part_indices(cache, from_dict(RunSplit, cfg["split"]), "train")
    norm = json.loads((run / "normalisation.json").read_text())
    depth_m = cache.target[train_idx, 2].astype(np.float64)  # the synthetic LiDAR frame is the rect frame
    assert norm["target_space"]["kind"] == "ray"
    np.testing.assert_allclose(norm["mean_m"], [0.0, 0.0, depth_m.mean()], atol=1e-4)
    np.testing.assert_allclose(norm["std_m"], [depth_m.std()] * 3, rtol=1e-6)
    loaded = load_model(run / "best.ckpt")  # weights_only=True inside
    torch.testing.assert_close(loaded.target_mean, torch.tensor(norm["mean_m"], dtype=torch.float32))
    rows = (run / "metrics.csv").read_text().splitlines()
    assert "train_loss_step" in rows[0] and "val_rmse_z_m" in rows[0] and len(rows) >= 3


def test_existing_run_is_not_overwritten_without_force(tiny_cache, tmp_path):
    run = tmp_path / "run"
    train_run(run, tiny_cache, "depth_only", train=TINY, progress=False)
    before = {p.name: _sha(p) for p in run.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match="already holds a training run.*--resume.*--force"):
        train_run(run, tiny_cache, "depth_only", train=TINY, progress=False)
    assert {p.name: _sha(p) for p in run.iterdir() if p.is_file()} == before
    again = train_run(
        run, tiny_cache, "depth_only", train=TINY, resume=True, progress=False
    )  # finished: reused
    assert again == json.loads((run / "summary.json").read_text())
    assert {p.name: _sha(p) for p in run.iterdir() if p.is_file()} == before
    with pytest.raises(ValueError, match="cannot resume.*train config keys \\['lr_new'\\]"):
        train_run(
            run,
            tiny_cache,
            "depth_only",
            train=TrainConfig(**{**TINY.__dict__, "lr_new": 3e-3}),
            resume=True,
            progress=False,
        )
    (run / "notes.txt").write_text("mine")
    train_run(
        run,
        tiny_cache,
        "depth_only",
        train=TrainConfig(**{**TINY.__dict__, "seed": 3}),
        force=True,
        progress=False,
    )
    assert json.loads((run / "config.json").read_text())["seed"] == 3
    assert (run / "notes.txt").read_text() == "mine"  # --force deletes run artefacts only


class Crash(RuntimeError):
    pass


def _crash_callback(epoch):
    """A callback that kills training at the start of ``epoch``."""

    class _Crash(pl.Callback):
        def on_train_epoch_start(self, trainer, pl_module):
            if trainer.current_epoch == epoch:
                raise Crash(f"killed at epoch {epoch}")

    return _Crash()


def test_resume_continues_exactly_and_a_kill_during_a_write_keeps_the_old_checkpoint(
    tiny_cache, tmp_path, monkeypatch
):
    cfg = TrainConfig(**{**TINY.__dict__, "max_epochs": 2})
    ref = train_run(tmp_path / "ref", tiny_cache, "image_only", train=cfg, progress=False)
    run = tmp_path / "run"
    with pytest.raises(Crash):
        train_run(run, tiny_cache, "image_only", train=cfg, progress=False, callbacks=[_crash_callback(1)])
    assert not (run / "summary.json").exists() and (run / "last.ckpt").is_file()
    good = _sha(run / "last.ckpt")

    import lightning.fabric.plugins.io.torch_io as torch_io

    def torn_write(checkpoint, filepath):  # the process dies half-way through writing the file
        data = __import__("io").BytesIO()
        torch.save(checkpoint, data)
        with open(filepath, "wb") as f:
            f.write(data.getvalue()[: len(data.getvalue()) // 2])
        raise Crash("killed during a checkpoint write")

    monkeypatch.setattr(torch_io, "_atomic_save", torn_write)
    with pytest.raises(Crash):
        train_run(run, tiny_cache, "image_only", train=cfg, resume=True, progress=False)
    monkeypatch.undo()
    assert _sha(run / "last.ckpt") == good  # the previous checkpoint is intact and loads
    read_checkpoint(run / "last.ckpt")
    (torn,) = run.glob(".*.ckpt.tmp")  # best.ckpt's, written before last.ckpt's where the loss improved
    with pytest.raises(ValueError, match="truncated or corrupt"):
        read_checkpoint(torn)

    resumed = train_run(run, tiny_cache, "image_only", train=cfg, resume=True, progress=False)
    assert resumed["resumed"] and resumed["global_step"] == ref["global_step"] == 4
    a, b = load_model(tmp_path / "ref" / "last.ckpt").model, load_model(run / "last.ckpt").model
    for (name, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(x, y, rtol=0, atol=0, msg=name)  # bit-identical to the uninterrupted run
    assert resumed["best_val_loss"] == pytest.approx(ref["best_val_loss"], rel=1e-6)


def half_empty_cache(root: Path) -> Path:
    """The tiny synthetic cache with every other sample's depth view emptied (no LiDAR point)."""
    make_synthetic_cache(root, n_sequences=3, per_sequence=8, seed=1)
    for shard in (root / "shards").iterdir():
        n = np.load(shard / "n_points.npy")
        n[::2] = 0
        np.save(shard / "n_points.npy", n)
    return root


def test_by_default_only_the_models_that_read_an_image_train_on_empty_views(tmp_path):
    root = half_empty_cache(tmp_path / "cache")
    cache = Cache(root)
    counts, norms, split = {}, {}, None
    for model in ("image_only", "depth_only"):
        run = tmp_path / model
        train_run(run, root, model, train=TrainConfig(n_folds=2, batch_size=4, max_steps=1), progress=False)
        config = json.loads((run / "config.json").read_text())
        counts[model] = config["data"]["counts"]["train"]
        norms[model] = json.loads((run / "normalisation.json").read_text())
        split = from_dict(RunSplit, config["split"])
    train_idx = part_indices(cache, split, "train")
    empty = cache.column("n_points")[train_idx] == 0
    assert 0 < empty.sum() < len(train_idx)
    assert counts == {"image_only": len(train_idx), "depth_only": int((~empty).sum())}
    # one standardisation for the split, so that stage 2 reads both heads in its own units
    assert norms["image_only"] == norms["depth_only"] and norms["depth_only"]["samples"] == len(train_idx)


def test_the_switch_s_residual_trust_is_fitted_after_training_into_the_best_checkpoint(tmp_path):
    root = half_empty_cache(tmp_path / "cache")
    summary = train_run(
        tmp_path / "run",
        root,
        "prinet",
        train=TrainConfig(n_folds=2, batch_size=4, max_steps=1, class_steps=0),
        progress=False,
    )
    trust = summary["residual_trust"]
    assert len(trust) == 3 and all(0.0 <= t <= 1.0 for t in trust)
    assert load_model(tmp_path / "run" / "best.ckpt").model.regressor.trust.tolist() == pytest.approx(trust)
    assert load_model(tmp_path / "run" / "last.ckpt").model.regressor.trust.tolist() == [1.0, 1.0, 1.0]
