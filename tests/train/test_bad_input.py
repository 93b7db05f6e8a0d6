"""Bad input: one clear error each, and nothing written (or overwritten) because of it."""

import shutil

import numpy as np
import pytest

from prinet.cli import main
from prinet.geometry.camera import PinholeCamera
from prinet.preprocess.cache import cache_manifest, write_manifest
from prinet.profiles import cache_profile, model_profile
from prinet.train import TrainConfig, evaluate_run, train_run

TINY = TrainConfig(n_folds=2, batch_size=4, max_epochs=1)


def test_unknown_model_name(tiny_cache, tmp_path):
    with pytest.raises(ValueError, match=r"unknown model 'prinett' \(known: .*prinet.*\)"):
        train_run(tmp_path / "run", tiny_cache, "prinett", train=TINY, progress=False)
    assert not (tmp_path / "run").exists()


def test_empty_cache(tmp_path):
    root = tmp_path / "empty"
    root.mkdir()
    config = cache_profile("quick")
    write_manifest(
        root,
        cache_manifest(
            config, PinholeCamera.from_fov(120.0, 320, 240), np.eye(4), [], {"samples": 0}, "x", {}
        ),
    )
    with pytest.raises(ValueError, match="holds no samples"):
        train_run(tmp_path / "run", root, "image_only", train=TINY, progress=False)
    with pytest.raises(ValueError, match="not a prinet cache"):
        train_run(tmp_path / "run", tmp_path / "nothing_here", "image_only", train=TINY, progress=False)
    assert not (tmp_path / "run").exists()


def test_channel_and_size_mismatch(tiny_cache, tmp_path):
    with pytest.raises(ValueError, match=r"5 geometric channels.*expects 3 \(ModelConfig.geo_channels\)"):
        train_run(
            tmp_path / "run",
            tiny_cache,
            "depth_only",
            model_profile("quick", geo_channels=3),
            TINY,
            progress=False,
        )
    with pytest.raises(ValueError, match=r"crop_hw \(64, 64\), the model expects \(224, 224\)"):
        train_run(tmp_path / "run", tiny_cache, "image_only", model_profile("paper"), TINY, progress=False)
    assert not (tmp_path / "run").exists()


def test_truncated_checkpoints(tiny_cache, tiny_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    data = (run / "best.ckpt").read_bytes()
    (run / "best.ckpt").write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match=r"best.ckpt: unreadable checkpoint, truncated or corrupt"):
        evaluate_run(run)
    with pytest.raises(ValueError, match=r"best.ckpt: unreadable checkpoint, truncated or corrupt"):
        train_run(
            tmp_path / "fusion", tiny_cache, "prinet", train=TINY, init_from={"depth": run}, progress=False
        )
    assert not (tmp_path / "fusion").exists()
    (run / "summary.json").unlink()  # as if killed: resume reads last.ckpt
    last = (run / "last.ckpt").read_bytes()
    (run / "last.ckpt").write_bytes(last[:1000])
    before = sorted(p.name for p in run.iterdir())
    with pytest.raises(ValueError, match=r"last.ckpt: unreadable checkpoint, truncated or corrupt"):
        train_run(run, tiny_cache, "depth_only", train=TINY, resume=True, progress=False)
    assert sorted(p.name for p in run.iterdir()) == before


def test_init_from_a_run_without_the_encoder(tiny_cache, tiny_run, tmp_path):
    with pytest.raises(ValueError, match=r"--init-from image=.*lacks .* keys"):
        train_run(
            tmp_path / "f", tiny_cache, "prinet", train=TINY, init_from={"image": tiny_run}, progress=False
        )
    with pytest.raises(ValueError, match="unknown role"):
        train_run(
            tmp_path / "f", tiny_cache, "prinet", train=TINY, init_from={"lidar": tiny_run}, progress=False
        )


def test_cli_reports_one_line_and_exit_code_1(tiny_cache, tmp_path, capsys):
    code = main(
        ["train", "--cache", str(tiny_cache), "--model", "nope", "--out", str(tmp_path / "r"), "--folds", "2"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "unknown model 'nope'" in err[0]
    code = main(["evaluate", "--run", str(tmp_path / "missing")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "not a prinet run directory" in err[0]
