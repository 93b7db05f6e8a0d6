"""The typed run records load strictly: an unknown key, a missing key or another version is one clear error."""

import json
import shutil

import pytest

from prinet.config import to_dict
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import FormatError
from prinet.train import TrainConfig, evaluate_run, read_checkpoint, read_meta, read_run_record
from prinet.train.records import (
    RUN_VERSION,
    CheckpointMeta,
    EvalResult,
    RunRecord,
    checkpoint_meta,
    read_eval,
    write_eval,
)


@pytest.fixture
def run(tiny_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(tiny_run, copy)
    return copy


def _edit(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _as_version(run, version, train=(), model=(), split=()) -> RunRecord:
    """``run``'s config.json rewritten as a version-``version`` record (without the ``train``, ``model``-config
    and ``split`` keys that version lacked), read back."""

    def change(d):
        d["version"] = version
        for section, keys in ((d["train"], train), (d["model"]["config"], model), (d["split"], split)):
            for key in keys:
                del section[key]

    _edit(run / "config.json", change)
    return read_run_record(run)


def test_a_run_record_round_trips_and_reads_typed(run):
    record = read_run_record(run)
    assert isinstance(record, RunRecord) and record.model.name == "depth_only"
    assert record.split.fold == 0 and record.train.n_folds == 2 and record.cv is None
    assert record.model.config.variant == "depth_only" and record.data.channels == tuple(record.data.channels)
    assert to_dict(record) == {**json.loads((run / "config.json").read_text()), "cv": None}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(colour="red"), r"config.json: .*unknown key 'colour' for RunRecord"),
        (lambda d: d["model"].update(size=3), r"config.json: model: unknown key 'size' for ModelRecord"),
        (lambda d: d.pop("seed"), r"config.json: missing required key 'seed' for RunRecord"),
        (lambda d: d["data"].pop("cache_hash"), r"config.json: missing required key 'data.cache_hash'"),
        (lambda d: d["train"].update(lr_new="fast"), r"config.json: train.lr_new: expected a number"),
        (
            lambda d: d.update(version=13),
            r"config.json: expected format 'prinet-run' version 12, found format 'prinet-run' version 13",
        ),
        (
            lambda d: d.update(format="prinet-eval"),
            r"config.json: expected format 'prinet-run' version 12, found format 'prinet-eval'",
        ),
    ],
)
def test_run_record_errors_name_file_and_key(run, change, message):
    _edit(run / "config.json", change)
    with pytest.raises(FormatError, match=message) as info:
        read_run_record(run)
    assert len(str(info.value).splitlines()) == 1


def test_a_version_2_run_reads_without_point_dropout(run):
    """Version 2 predates training-time point dropout: its runs read with none, not with today's default."""

    train = _as_version(run, 2, train=("point_dropout", "fusion_point_dropout")).train
    assert train.point_dropout == train.fusion_point_dropout == 0.0 and train.target == "ray"
    assert TrainConfig().fusion_point_dropout > 0


def test_a_version_3_run_reads_as_a_sequence_split(run):
    """Version 3 predates frame splits: its runs split by sequence."""

    record = _as_version(
        run, 3, train=("split_by",), split=("by", "train_frames", "val_frames", "test_frames")
    )
    assert record.train.split_by == "sequence" and record.split.by == "sequence"
    assert record.split.test_frames == () and record.version == RUN_VERSION


def test_a_version_4_run_reads_with_its_copied_modules_fine_tuned(run):
    """Version 4 predates freeze_copied: its runs fine-tuned every copied module."""

    record = _as_version(run, 4, train=("freeze_copied",))
    assert record.train.freeze_copied is False and record.version == RUN_VERSION


def test_a_version_5_run_and_checkpoint_read_with_the_left_box_alone(run):
    """Version 5 predates stereo_box: its box MLP read the left box vector alone."""

    record = _as_version(run, 5, model=("stereo_box",))
    assert record.model.config.stereo_box is False and record.version == RUN_VERSION
    meta = json.loads(json.dumps(read_checkpoint(run / "best.ckpt")["prinet"]))  # a copy to edit
    del meta["model_config"]["stereo_box"]
    assert checkpoint_meta({**meta, "version": 5}, "x.ckpt").model_config.stereo_box is False


def test_a_version_9_run_and_checkpoint_read_without_classes(run):
    """Version 9 predates classification: no class head, no cross-entropy term."""

    record = _as_version(run, 9, train=("class_steps",), model=("classes",))
    assert record.model.config.classes == () and record.train.class_steps == 0
    assert record.version == RUN_VERSION
    meta = json.loads(json.dumps(read_checkpoint(run / "best.ckpt")["prinet"]))
    del meta["model_config"]["classes"], meta["train_config"]["class_steps"]
    old = checkpoint_meta({**meta, "version": 9}, "x.ckpt")
    assert old.model_config.classes == () and old.train_config.class_steps == 0


def test_a_version_10_run_and_checkpoint_read_without_the_fill(run):
    """Version 10 predates fill_black: its encoder read black pixels as they are."""

    record = _as_version(run, 10, model=("fill_black",))
    assert record.model.config.fill_black is False and record.version == RUN_VERSION
    meta = json.loads(json.dumps(read_checkpoint(run / "best.ckpt")["prinet"]))
    del meta["model_config"]["fill_black"]
    assert checkpoint_meta({**meta, "version": 10}, "x.ckpt").model_config.fill_black is False


def test_a_version_6_run_and_checkpoint_read_without_geo_stats(run):
    """Version 6 predates geo_stats (its depth encoder's fc read the ResNet feature alone) and
    fusion_max_steps (stage 2 took stage 1's default 400 steps)."""

    record = _as_version(run, 6, train=("fusion_max_steps",), model=("geo_stats", "depth_prior"))
    config = record.model.config
    assert not config.geo_stats and not config.depth_prior and config.stereo_box
    assert record.train.fusion_max_steps == 400 and record.version == RUN_VERSION
    meta = json.loads(json.dumps(read_checkpoint(run / "best.ckpt")["prinet"]))
    del meta["model_config"]["geo_stats"], meta["model_config"]["depth_prior"]
    old = checkpoint_meta({**meta, "version": 6}, "x.ckpt").model_config
    assert not old.geo_stats and not old.depth_prior


def test_a_run_of_another_version_is_refused_by_every_reader(run, tiny_cache):
    _edit(run / "config.json", lambda d: d.update(version=0))
    with pytest.raises(ValueError, match="version 12, found format 'prinet-run' version 0"):
        evaluate_run(run, tiny_cache)
    with pytest.raises(FormatError, match="not a prinet run directory"):
        read_run_record(run / "nothing")


def test_checkpoint_metadata_is_typed_and_strict(run):
    ckpt = read_checkpoint(run / "best.ckpt")
    meta = read_meta(ckpt, run / "best.ckpt")
    assert isinstance(meta, CheckpointMeta) and meta.model == "depth_only" and len(meta.target_mean) == 3
    assert checkpoint_meta(to_dict(meta), "x.ckpt") == meta
    with pytest.raises(FormatError, match=r"x.ckpt \(prinet metadata\): .*unknown key 'extra'"):
        checkpoint_meta({**to_dict(meta), "extra": 1}, "x.ckpt")
    with pytest.raises(FormatError, match=r"x.ckpt \(prinet metadata\): missing required key 'target_std'"):
        checkpoint_meta({k: v for k, v in to_dict(meta).items() if k != "target_std"}, "x.ckpt")
    with pytest.raises(
        FormatError, match="expected format 'prinet-checkpoint' version 12, found .* version 13"
    ):
        checkpoint_meta({**to_dict(meta), "version": 13}, "x.ckpt")


def test_eval_result_round_trips_and_is_strict(tmp_path):
    metrics = {"rmse_m": {"x": 1.0, "y": 2.0, "z": 3.0}, "rmse_mean_m": 2.0, "count": 4}
    result = EvalResult(
        "run",
        "prinet",
        "best.ckpt",
        "cache",
        "abc",
        "test",
        ("s1",),
        NoiseConfig(0.0, 1, 0.5, 3),
        metrics,
        metrics,
        1.0,
        folds=(metrics,),
        folds_summary={"rmse_mean_m": {"mean": 2.0, "std": 0.0, "n": 1}},
        selected_fold=0,
    )
    path = tmp_path / "eval.json"
    write_eval(path, result)
    assert read_eval(path) == result
    _edit(path, lambda d: d["noise"].update(sigma=1))
    with pytest.raises(FormatError, match=r"eval.json: noise: unknown key 'sigma' for NoiseConfig"):
        read_eval(path)
    _edit(path, lambda d: d.update(version=9))
    with pytest.raises(
        FormatError, match="eval.json: expected format 'prinet-eval' version 1, found .* version 9"
    ):
        read_eval(path)


GOLDEN = __import__("pathlib").Path(__file__).parent / "golden"


def test_records_written_before_the_typed_records_still_load(tmp_path):
    """Files written by the dict-based code (format version 1) load unchanged: the layout did not move."""
    shutil.copyfile(GOLDEN / "run_v1_config.json", tmp_path / "config.json")
    record = read_run_record(tmp_path)
    assert record.model.name == "depth_only" and record.split.n_folds == 2 and record.cv is None
    assert record.model.config.max_points == 128  # what the old quick model profile said
    meta = checkpoint_meta(json.loads((GOLDEN / "checkpoint_v1_meta.json").read_text()), "best.ckpt")
    assert meta.model == "depth_only" and meta.train_config.n_folds == 2
    # version 1 predates target spaces, AdamW and schedules: read with the recipe it trained with, not today's
    for train in (record.train, meta.train_config):
        assert (train.target, train.optimizer, train.schedule) == ("lidar", "adam", "constant")
        assert train.point_dropout == train.fusion_point_dropout == 0.0  # nor point dropout
    assert meta.target_space is None and record.optimizer.schedule == "constant"
    cv = read_eval(GOLDEN / "eval_v1_cv.json")
    assert cv.selected_fold == 0 and len(cv.folds) == 2 and cv.noise == NoiseConfig()


def test_a_version_7_run_reads_as_trained_on_its_empty_views(run):
    """Version 7 trained on every sample of its cache (no empty_views key): it reads empty_views True."""

    record = _as_version(run, 7, train=("empty_views",))
    assert record.train.empty_views is True and record.version == RUN_VERSION
    assert TrainConfig().empty_views is None  # version 9: the models that read an image


def test_a_version_8_run_reads_without_the_fallback_the_box_prior_and_occlusion(run):
    """Version 8 predates empty_fallback, box_prior and training-time occlusion: it reads them off."""

    record = _as_version(
        run, 8, train=("occlusion", "fusion_occlusion"), model=("empty_fallback", "box_prior")
    )
    assert not record.model.config.empty_fallback and not record.model.config.box_prior
    assert record.train.occlusion == record.train.fusion_occlusion == 0.0 and record.version == RUN_VERSION
