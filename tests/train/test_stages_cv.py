"""Two-stage training (encoders copied, fine-tuned at lr_encoder) and grouped cross-validation."""

import json

import pytest
import torch

from prinet.train import TrainConfig, evaluate_run, stage1_roles, train_cv, train_stages
from prinet.train.checkpoint import load_model
from prinet.train.stages import fusion_train

TINY = TrainConfig(n_folds=2, batch_size=4, max_epochs=1)


def test_stage1_roles_per_variant():
    assert stage1_roles("prinet") == ("image", "depth") and stage1_roles("simple_concat") == (
        "image",
        "depth",
    )
    assert stage1_roles("prinet_pointnet") == ("image",)
    assert stage1_roles("image_only") == () and stage1_roles("depth_only") == ()


def test_stage_two_takes_the_fusion_point_dropout_and_step_budget():
    cfg = TrainConfig(max_steps=3, fusion_max_steps=7, point_dropout=0.1, fusion_point_dropout=0.4)
    fused = fusion_train(cfg)
    assert (fused.max_steps, fused.point_dropout) == (7, 0.4)
    assert fusion_train(fused) == fused  # applied twice, the same stage 2
    with pytest.raises(ValueError, match="TrainConfig.fusion_max_steps: expected -1 .* found 0"):
        TrainConfig(fusion_max_steps=0)


def test_two_stage_copies_encoders_and_fine_tunes_them_slowly(tiny_cache, tmp_path):
    run = tmp_path / "prinet"
    cfg = TrainConfig(**{**TINY.__dict__, "lr_new": 1e-3, "lr_encoder": 1e-6, "freeze_copied": False})
    summary = train_stages(run, tiny_cache, "prinet", train=cfg, progress=False)
    assert summary["finished"] and summary["global_step"] == 2
    for variant in ("image_only", "depth_only"):
        assert json.loads((run / "stage1" / variant / "summary.json").read_text())["finished"]
    config = json.loads((run / "config.json").read_text())
    sources = config["init"]["sources"]
    assert sources["image"]["checkpoint"].endswith("stage1/image_only/best.ckpt")
    assert sources["depth"]["model"] == "depth_only"
    assert config["train"]["max_steps"] == cfg.fusion_max_steps  # stage 2's own step budget
    stage1 = json.loads((run / "stage1" / "depth_only" / "config.json").read_text())["train"]
    assert stage1["max_steps"] == cfg.max_steps != cfg.fusion_max_steps
    fused = load_model(run / "last.ckpt").model
    groups = config["optimizer"]["groups"]
    encoder_params = sum(
        p.numel() for n, p in fused.named_parameters() if n.startswith(("image_encoder.", "depth_encoder."))
    )
    assert groups["encoder"] == {
        "lr": 1e-6,
        "tensors": groups["encoder"]["tensors"],
        "parameters": encoder_params,
    }
    assert groups["new"]["lr"] == 1e-3
    # 2 Adam steps move a parameter by about 2 lr: encoders barely (1e-6), new modules visibly (1e-3)
    image = load_model(run / "stage1" / "image_only" / "best.ckpt").model.state_dict()
    depth = load_model(run / "stage1" / "depth_only" / "best.ckpt").model.state_dict()
    params = dict(fused.named_parameters())
    enc_shift = max(
        (params[k] - v).abs().max().item()
        for src in (image, depth)
        for k, v in src.items()
        if k in params and k.startswith(("image_encoder.", "depth_encoder."))
    )
    head_shift = max(  # the depth head: the image head's correction may be trusted 0 by stage 2 (no gradient)
        (params[k] - v).abs().max().item()
        for k, v in depth.items()
        if k.startswith("depth_head.") and k in params
    )
    # the box prior's buffers (line, anchor and trust) come with the head, as stage 1 fitted them: its trust on
    # every validation sample, which the switch keeps for its image part
    buffers = dict(fused.named_buffers())
    prior = [k for k in image if k.startswith("image_head.prior.")]
    assert len(prior) == 8 and all(torch.equal(buffers[k], image[k]) for k in prior)
    assert bool(buffers["image_head.prior.ranged"])  # the default ray space: box_fit is the anchor
    stage1_summary = json.loads((run / "stage1" / "image_only" / "summary.json").read_text())
    assert image["image_head.prior.trust"].tolist() == pytest.approx(stage1_summary["image_trust"])
    assert summary["image_trust"] == pytest.approx(stage1_summary["image_trust"])
    assert 0 < enc_shift <= 3e-6 and head_shift > 5e-4
    # the switch's residual trust is fitted on every validation view, emptied, into the best checkpoint
    residual_trust = summary["residual_trust"]
    assert len(residual_trust) == 3 and all(0.0 <= t <= 1.0 for t in residual_trust)
    assert load_model(run / "best.ckpt").model.regressor.trust.tolist() == pytest.approx(residual_trust)
    # the crop classifier is fitted once, by the image stage, and copied (Depth Only reads no crop)
    crop = (run / "stage1" / "image_only" / "crop_classifier.pt").read_bytes()
    assert (run / "crop_classifier.pt").read_bytes() == crop
    assert summary["crop_classifier"] == {"copied_from": str(run / "stage1" / "image_only")}
    assert stage1_summary["crop_classifier"]["train_samples"] > 0
    assert not (run / "stage1" / "depth_only" / "crop_classifier.pt").exists()
    # rerunning reuses every finished stage; without --resume an existing run is refused
    assert train_stages(run, tiny_cache, "prinet", train=cfg, resume=True, progress=False) == summary
    with pytest.raises(ValueError, match="already holds a training run"):
        train_stages(run, tiny_cache, "prinet", train=cfg, progress=False)


def test_freeze_copied_keeps_the_stage1_branches_exactly(tiny_cache, tmp_path):
    """freeze_copied: weights and batch-norm statistics of the copied branches stay stage 1's; the rest trains."""
    run = tmp_path / "prinet"
    assert TINY.freeze_copied  # the default
    train_stages(run, tiny_cache, "prinet", train=TINY, progress=False)
    fused = load_model(run / "last.ckpt").model.state_dict()
    copied = 0
    for variant in ("image_only", "depth_only"):
        for key, value in load_model(run / "stage1" / variant / "best.ckpt").model.state_dict().items():
            if key in fused and not key.startswith("class_head."):  # each run fits its own
                assert torch.equal(fused[key], value), key
                copied += "running_mean" in key
    assert copied > 0  # batch-norm statistics were compared, not only weights
    groups = json.loads((run / "config.json").read_text())["optimizer"]["groups"]
    branches = ("image_encoder.", "image_head.", "depth_encoder.", "depth_head.")
    model = load_model(run / "last.ckpt").model
    assert list(groups) == ["new"] and groups["new"]["parameters"] == sum(
        p.numel() for n, p in model.named_parameters() if not n.startswith(branches)
    )
    # The stage-1 runs copied nothing, so they are reused without it; the fusion run is not the same run.
    with pytest.raises(ValueError, match=r"prinet: cannot resume.*\['freeze_copied'\]"):
        fine_tuned = TrainConfig(**{**TINY.__dict__, "freeze_copied": False})
        train_stages(run, tiny_cache, "prinet", train=fine_tuned, resume=True, progress=False)


def test_cross_validation_trains_every_fold_and_picks_the_best(tiny_cache, tmp_path):
    run = tmp_path / "cv"
    summary = train_cv(run, tiny_cache, "depth_only", train=TINY, progress=False)
    folds = [json.loads((run / "folds" / str(i) / "summary.json").read_text()) for i in range(2)]
    losses = [f["best_val_loss"] for f in folds]
    assert summary["selected_fold"] == losses.index(min(losses)) and summary["n_folds"] == 2
    val = summary["val_summary"]["val_loss"]
    assert val["mean"] == pytest.approx(sum(losses) / 2) and val["n"] == 2
    vals = [json.loads((run / "folds" / str(i) / "config.json").read_text())["split"] for i in range(2)]
    assert vals[0]["test"] == vals[1]["test"] and not set(vals[0]["val"]) & set(vals[1]["val"])
    chosen = run / "folds" / str(summary["selected_fold"]) / "best.ckpt"
    assert (run / "best.ckpt").read_bytes() == chosen.read_bytes()
    assert (run / "best.ckpt").samefile(chosen)  # one file on disk, linked
    # each finished fold keeps its best.ckpt (a stage-2 fold starts from it), not its last.ckpt (only for resuming)
    assert all((run / "folds" / str(i) / "best.ckpt").is_file() for i in range(2))
    assert not list((run / "folds").rglob("last.ckpt"))
    result = evaluate_run(run)
    per_fold = [evaluate_run(run / "folds" / str(i)).metrics["rmse_mean_m"] for i in range(2)]
    assert result.folds_summary["rmse_mean_m"]["mean"] == pytest.approx(sum(per_fold) / 2)
    assert result.metrics["rmse_mean_m"] == pytest.approx(per_fold[summary["selected_fold"]])
    assert (
        train_cv(run, tiny_cache, "depth_only", train=TINY, resume=True, progress=False)["selected_fold"]
        == (summary["selected_fold"])
    )
    assert torch.equal(load_model(run / "best.ckpt").target_mean, load_model(chosen).target_mean)
