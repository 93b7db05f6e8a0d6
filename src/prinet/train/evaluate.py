"""Evaluation of a run on its own held-out sequences: predictions in metres -> the metrics of ``prinet evaluate``.

The test part is the run's stored split (its :class:`~prinet.train.records.RunRecord`), never recomputed, so an evaluation sees exactly
the sequences its training never saw. Optional test-time interference (``NoiseConfig``: image occlusion
squares and LiDAR signal loss, paper section V-D) is seeded per sample. Next to the model's metrics the
result carries those of the predict-the-training-mean baseline (the ceiling) and of the geometric baselines
(the floor the inputs allow, :mod:`prinet.train.baselines`) on the same samples, under the same interference.
A run with a class head adds its class metrics, and those of what ``predict`` decides with the run's size
classifier, beside the class baselines' (:func:`evaluate_classes`; :mod:`prinet.train.classify`,
:mod:`prinet.train.size_class`). The positions scored are those its client answers (:func:`run_answers`): a
PRI-Net with a switch and classes answers a view left without a LiDAR point with its flight's box line
(:mod:`prinet.train.typed_box`), the flight's class decided as ``predict`` decides it.
For a cross-validation run every fold's model is evaluated too (mean ± std over folds; each fold's network
alone).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from prinet.geometry.se3 import transform_points
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import CacheDataset, NoiseConfig, collate_batches
from prinet.track import classes as track_classes
from prinet.train.baselines import BASELINES, FALLBACK_REASONS, box_size_px, evaluate_baselines
from prinet.train.checkpoint import LoadedModel, load_model
from prinet.train.classify import class_metrics, majority_class, per_sequence, sequence_metrics
from prinet.train.crop_class import crop_cues, run_crop_classifier
from prinet.train.data import NO_NOISE, check_classes, part_indices
from prinet.train.hardware import check_device
from prinet.train.metrics import DEFAULT_RANGE_EDGES_M, localization_metrics, mean_std
from prinet.train.prior import EMPTIED
from prinet.train.records import EvalResult, read_run_record
from prinet.train.size_class import angular_size, fit_size_classifier, log_size_at, unpublished
from prinet.train.typed_box import TypedBox, run_typed_box
from prinet.train.uncertainty import coverage, run_sigma_table

log = logging.getLogger(__name__)


def predict_m(
    loaded: LoadedModel,
    cache: Cache,
    indices: np.ndarray,
    noise: NoiseConfig = NO_NOISE,
    batch_size: int = 64,
    device: str = "cpu",
    progress: bool = False,
) -> np.ndarray:
    """Positions predicted for cache samples ``indices`` (eval mode: no dropout, VIB z = μ). Shapes: -> (N, 3) m."""
    return predict_outputs(loaded, cache, indices, noise, batch_size, device, progress)[0]


def predict_outputs(
    loaded: LoadedModel,
    cache: Cache,
    indices: np.ndarray,
    noise: NoiseConfig = NO_NOISE,
    batch_size: int = 64,
    device: str = "cpu",
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (N, 3) m predicted for cache samples ``indices`` and, for a model with a class head, the class
    probabilities (N, C) in the order of ``loaded.config.classes`` (``None`` without one)."""
    model = loaded.model.to(device).eval()
    loader = DataLoader(
        CacheDataset(cache, indices, noise=noise), batch_size=batch_size, collate_fn=collate_batches
    )
    pos, probs = [], []
    with torch.inference_mode():
        for batch in tqdm(loader, desc=f"evaluate {loaded.name}", disable=not progress, leave=False):
            batch = batch.to(device)
            latent = model.encode(batch)
            pos.append(loaded.target_space.decode(model.regress(latent), batch.bbox).cpu().numpy())
            if model.class_head is not None:
                probs.append(torch.softmax(model.classify(latent), dim=1).cpu().numpy())
    n_classes = len(loaded.config.classes)
    out_pos = np.concatenate(pos).astype(np.float64) if pos else np.zeros((0, 3))
    if model.class_head is None:
        return out_pos, None
    return out_pos, np.concatenate(probs).astype(np.float64) if probs else np.zeros((0, n_classes))


def eval_tag(split: str, noise: NoiseConfig) -> str:
    """File stem of an evaluation: ``test``, or ``test_mask20_ratio0.1`` with interference."""
    if not noise.active:
        return split
    tag = f"{split}_mask{noise.mask_size_px:g}_ratio{noise.mask_ratio:g}"
    return (
        tag
        + (f"_n{noise.n_masks}" if noise.n_masks != 1 else "")
        + (f"_seed{noise.seed}" if noise.seed else "")
    )


def evaluate_run(
    run: str | Path,
    cache: str | Path | None = None,
    noise: NoiseConfig = NO_NOISE,
    split: str = "test",
    edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M,
    batch_size: int = 64,
    device: str = "cpu",
    progress: bool = False,
) -> EvalResult:
    """Evaluate ``run``'s ``best.ckpt`` on the ``split`` part (``test``/``val``/``train``) of its stored split.

    ``cache`` defaults to the cache the run was trained on. Returns an :class:`EvalResult`: ``metrics``
    (per-axis RMSE, mean, 3D RMSE, median/p95 error, range bins, count), ``baseline_train_mean`` (the
    same for predicting the training mean), ``baselines`` (the geometric floor: ``lidar_cluster`` with its
    fallback counts, ``box_fit``; :mod:`prinet.train.baselines`), ``rmse_mean_vs_floor`` (the model's mean RMSE
    over ``lidar_cluster``'s), ``no_points`` / ``with_points`` (all of it on the samples left without a LiDAR
    point, and on the others), ``uncertainty`` (the fractions of errors within 1 and 2 of the run's calibrated
    sigma), ``noise``, ``classification`` for a run with a class head (the model's per-frame, per-track and
    per-sequence class metrics and the ``majority`` and ``size`` baselines',
    :func:`evaluate_classes`), and for a CV run ``folds`` and ``folds_summary``.
    """
    from prinet.train.fit import resolve_model_config

    check_device(device)
    run = Path(run)
    record = read_run_record(run)
    cache_root = Path(cache) if cache is not None else Path(record.data.cache)
    cache_obj = Cache(cache_root)
    resolve_model_config(cache_obj, record.model.config)  # other crop/depth sizes or channels: an error
    classes = record.model.config.classes
    check_classes(classes, cache_obj, f"run {run}")
    if cache_obj.manifest.get("config_hash") != record.data.cache_hash:
        log.warning(
            "%s: cache hash %s differs from the run's training cache %s",
            cache_root,
            cache_obj.manifest.get("config_hash"),
            record.data.cache_hash,
        )
    run_split = record.split
    indices = part_indices(cache_obj, run_split, split)
    if len(indices) == 0:
        raise ValueError(f"{cache_root}: the run's {split} sequences hold no labelled samples")
    target = cache_obj.target[indices].astype(np.float64)
    train_indices = part_indices(cache_obj, run_split, "train")
    train_mean = cache_obj.target[train_indices].astype(np.float64).mean(axis=0)
    baseline = localization_metrics(np.broadcast_to(train_mean, target.shape), target, edges_m)
    geometric, geometric_pred = evaluate_baselines(cache_obj, train_indices, indices, noise, edges_m)

    def one(ckpt: Path) -> tuple[dict, np.ndarray, np.ndarray | None]:
        pred, probs = predict_outputs(
            load_model(ckpt), cache_obj, indices, noise, batch_size, device, progress
        )
        return localization_metrics(pred, target, edges_m), pred, probs

    # Where fusion should pay off: samples whose depth view holds no LiDAR point (kept by a cache built with
    # require_points: false, or emptied by --mask-ratio); lidar_cluster falls back to box_fit on all of them.
    empty = geometric_pred["n_points"] == 0
    answers = run_answers(
        run,
        load_model(run / "best.ckpt"),
        cache_obj,
        train_indices,
        indices,
        empty,
        noise,
        batch_size,
        device,
        progress,
    )
    pred, probs, appearance, typed_box = answers.position, answers.probs, answers.appearance, None
    if answers.box is not None:
        typed_box = {"answered": int(empty.sum()), **answers.box.to_dict()}
        if empty.any():
            typed_box["network_no_points"] = localization_metrics(
                answers.network[empty], target[empty], edges_m
            )
    metrics = localization_metrics(pred, target, edges_m)
    no_points, with_points = _part(empty, pred, target, geometric_pred, edges_m), None
    if empty.any():
        with_points = _part(~empty, pred, target, geometric_pred, edges_m)
    table = run_sigma_table(run, cache_root)
    uncertainty = {"all": coverage(pred, target, table(pred, empty))}
    for part, mask in (("with_points", ~empty), ("no_points", empty)):
        if mask.any():
            uncertainty[part] = coverage(pred[mask], target[mask], table(pred[mask], empty[mask]))
    classification = None
    if classes:
        lidar_pos, reason = geometric_pred["lidar_cluster"], geometric_pred["reason"]
        classification = evaluate_classes(
            cache_obj,
            classes,
            train_indices,
            indices,
            probs,
            pred,
            lidar_pos,
            reason,
            edges_m,
            appearance,
            answers.cues,
            answers.cue_weights,
        )
    result = EvalResult(
        run=str(run.resolve()),
        model=record.model.name,
        checkpoint=str((run / "best.ckpt").resolve()),
        cache=str(cache_root.resolve()),
        cache_hash=cache_obj.manifest.get("config_hash"),
        split=split,
        sequences=tuple(run_split.sequences(split)),
        noise=noise,
        metrics=metrics,
        baseline_train_mean=baseline,
        rmse_mean_vs_baseline=metrics["rmse_mean_m"] / baseline["rmse_mean_m"],
        baselines=geometric,
        rmse_mean_vs_floor=metrics["rmse_mean_m"] / geometric["lidar_cluster"]["metrics"]["rmse_mean_m"],
        no_points=no_points,
        with_points=with_points,
        uncertainty=uncertainty,
        classification=classification,
        typed_box=typed_box,
    )
    cv = record.cv
    if cv:
        folds = [one(run / "folds" / str(i) / "best.ckpt")[0] for i in range(cv.n_folds)]
        keys = {
            "rmse_x_m": lambda m: m["rmse_m"]["x"],
            "rmse_y_m": lambda m: m["rmse_m"]["y"],
            "rmse_z_m": lambda m: m["rmse_m"]["z"],
            "rmse_mean_m": lambda m: m["rmse_mean_m"],
            "rmse_3d_m": lambda m: m["rmse_3d_m"],
            "error_median_m": lambda m: m["error_median_m"],
            "error_p95_m": lambda m: m["error_p95_m"],
        }
        summary = {k: mean_std([f(m) for m in folds]) for k, f in keys.items()}
        result = replace(result, folds=tuple(folds), folds_summary=summary, selected_fold=cv.selected)
    return result


@dataclass(frozen=True)
class RunAnswers:
    """What the client of a run answers for a set of samples (:func:`run_answers`): ``position`` (N, 3) m; the
    model's own answer ``network`` (N, 3) m, which it differs from only on the empty views that ``box`` (the
    run's :class:`~prinet.train.typed_box.TypedBox`; ``None`` where the run does not answer so) answered; the
    class head's ``probs`` (N, C) and the crop classifier's ``appearance`` (an
    :class:`~prinet.track.classes.Appearance`) (``None`` without them), and each
    of its cues alone, at weight 1 (``cues``: ``crop`` the network on the crops, ``shade`` their shade where it
    has one; :func:`~prinet.train.crop_class.crop_cues`) with the weight each has in ``appearance``
    (``cue_weights``)."""

    position: np.ndarray
    network: np.ndarray
    probs: np.ndarray | None
    appearance: track_classes.Appearance | None
    box: TypedBox | None
    cues: dict = field(default_factory=dict)
    cue_weights: dict = field(default_factory=dict)


def run_answers(
    run: Path,
    loaded: LoadedModel,
    cache: Cache,
    train_indices: np.ndarray,
    indices: np.ndarray,
    empty: np.ndarray,
    noise: NoiseConfig = NO_NOISE,
    batch_size: int = 64,
    device: str = "cpu",
    progress: bool = False,
) -> RunAnswers:
    """The :class:`RunAnswers` of ``run`` (its model ``loaded``) for samples ``indices`` of ``cache`` under
    ``noise``, whose depth views are ``empty`` (N,) under it: the model's positions and probabilities, the crop
    classifier's, and where the run answers by type (:func:`answers_by_type`) its empty views answered by
    their flight's box line (:func:`typed_answers`)."""
    pred, probs = predict_outputs(loaded, cache, indices, noise, batch_size, device, progress)
    classes = loaded.config.classes
    crop = run_crop_classifier(run, classes) if classes else None
    cues, weights, appearance = {}, {}, None
    if crop is not None:
        appearance, cues = crop_cues(crop, cache, indices, noise)
        weights = {"crop": 1.0 / float(crop.temperature)}
        if crop.shade is not None:
            weights["shade"] = crop.shade.weight
    box, position = None, pred
    if answers_by_type(loaded) and probs is not None:
        box = run_typed_box(run, classes, cache, device)
        position = typed_answers(box, cache, train_indices, indices, pred, probs, empty, appearance)
    return RunAnswers(position, pred, probs, appearance, box, cues, weights)


def image_only_answers(
    loaded: LoadedModel, cache: Cache, train_indices: np.ndarray, indices: np.ndarray, natural: RunAnswers,
    empty: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Samples ``indices`` answered as the client answers a view without a LiDAR point, every depth view emptied:
    the model's image-only answer, by its flight's box line where the run answers so, the flight's class decided
    as deployed from the views as they are (``natural``: the run's answers of them, :func:`run_answers`; ``empty``
    (N,): those without a point of their own). Shapes: -> (N, 3)."""
    pred, _ = predict_outputs(loaded, cache, indices, EMPTIED)
    if natural.box is None:
        return pred
    return typed_answers(
        natural.box, cache, train_indices, indices, natural.network, natural.probs, empty, natural.appearance,
        image_only=pred,
    )  # fmt: skip


def answers_by_type(loaded: LoadedModel) -> bool:
    """Whether the run of ``loaded`` answers its empty views with its flight's box line
    (:mod:`prinet.train.typed_box`): a switch (``ModelConfig.empty_fallback``) with classes."""
    return bool(getattr(loaded.model, "fallback", False) and loaded.config.classes)


def deployed_classes(
    cache: Cache,
    classes: tuple[int, ...],
    train_indices: np.ndarray,
    indices: np.ndarray,
    bbox: np.ndarray,
    probs: np.ndarray,
    pred_lidar: np.ndarray,
    seen: np.ndarray,
    appearance: track_classes.Appearance | np.ndarray | None = None,
) -> np.ndarray:
    """Each sample's flight class as ``predict`` decides it (``--track smooth``): the size its boxes ``bbox``
    show at the model's depth ``pred_lidar`` over the flight's ``seen`` samples (a LiDAR point left), the class
    head's ``probs`` elsewhere, times the crop classifier's ``appearance`` (:func:`prinet.track.classes.offline`).

    Shapes: indices, seen (N,); bbox (N, 8); probs (N, C) in the order of ``classes``, appearance of N; pred_lidar
    (N, 3) -> (N,) ids
    """
    seqs = cache.sequences[indices].astype(str)
    order = np.lexsort((cache.t[indices], seqs))  # time order within each sequence
    sizes: tuple = (None, None)  # classes without a published size: the class head (and the crops) decide
    if not unpublished(classes):
        angle = angular_size(bbox, cache.rectified_left)
        log_size = log_size_at(angle, pred_lidar, cache.rect_from_lidar)[order]
        sizes = (log_size, fit_size_classifier(cache, train_indices, classes).posterior)
    crop = None if appearance is None else appearance[order]
    probs, seen = np.asarray(probs, np.float64)[order], np.asarray(seen)[order]
    index, _ = track_classes.offline(probs, seqs[order], seen, *sizes, crop)
    out = np.empty(len(indices), np.int64)
    out[order] = np.asarray(classes, np.int64)[index]
    return out


def typed_answers(
    box: TypedBox,
    cache: Cache,
    train_indices: np.ndarray,
    indices: np.ndarray,
    pred_lidar: np.ndarray,
    probs: np.ndarray,
    empty: np.ndarray,
    appearance: track_classes.Appearance | np.ndarray | None = None,
    image_only: np.ndarray | None = None,
) -> np.ndarray:
    """A run's positions ``pred_lidar`` of samples ``indices`` with those of its ``empty`` views (no LiDAR point
    left) answered by their flight's box line (``box``, the run's :func:`~prinet.train.typed_box.run_typed_box`),
    the flight's class decided as :func:`deployed_classes` does, the line shifted by what the flight's views with
    a point measured (:meth:`~prinet.train.typed_box.TypedBox.flight_line`). With ``image_only`` (N, 3), the
    network's answers with every depth view emptied, every view is answered so, from those (the classes and
    shifts still from ``pred_lidar``'s views with a point). Shapes: (N, 3) -> (N, 3)."""
    out = np.array(pred_lidar, np.float64)
    rows = empty if image_only is None else np.ones(len(out), bool)
    if not rows.any():
        return out
    bbox = cache.read(indices, ("bbox",))["bbox"]
    flight = deployed_classes(
        cache, box.classes, train_indices, indices, bbox, probs, out, ~empty, appearance
    )
    camera, rect_from_lidar = cache.rectified_left, cache.rect_from_lidar
    depth = transform_points(rect_from_lidar, out)[:, 2]
    seqs, t = cache.sequences[indices], cache.t[indices]
    shift, line_var = box.flight_line(seqs, t, ~empty, flight, box_size_px(bbox, camera), depth)
    network = out if image_only is None else np.asarray(image_only, np.float64)
    out[rows] = box.answer(
        network[rows], bbox[rows], flight[rows], camera, rect_from_lidar, shift[rows],
        None if line_var is None else line_var[rows],
    )  # fmt: skip
    return out


def evaluate_classes(
    cache: Cache,
    classes: tuple[int, ...],
    train_indices: np.ndarray,
    indices: np.ndarray,
    probs: np.ndarray,
    pred_lidar: np.ndarray,
    lidar_cluster_lidar: np.ndarray,
    reason: np.ndarray,
    edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M,
    appearance: track_classes.Appearance | np.ndarray | None = None,
    cues: dict | None = None,
    cue_weights: dict | None = None,
) -> dict | None:
    """The ``classification`` entry of an evaluation of samples ``indices``; None when none carries a class id.

    ``classes`` and :func:`~prinet.train.classify.sequence_metrics` of the class head's ``probs`` (sequences
    from the cache, range the true range, the samples with a LiDAR point left under this evaluation's
    interference trusted); ``deployed``, the same of what ``predict`` and ``edge`` decide (the run's size
    classifier on the size its boxes show at the model's depth ``pred_lidar``, on the trusted samples; the head
    elsewhere; times the run's crop classifier's probabilities ``appearance``, where it has one); each of the
    crop classifier's ``cues`` alone (``crop``: its network on the crops, ``shade``: their shade; where given, at
    weight 1; their weights in ``appearance``, ``cue_weights``, as ``weight``);
    and ``baselines``: ``majority`` and ``size`` (a :class:`~prinet.train.size_class.SizeClassifier` alone, on the
    depth of the ``lidar_cluster`` positions ``lidar_cluster_lidar``; where it fell back to ``box_fit``,
    ``reason`` >= 0, the depth came from the box size itself, so the size classifier answers the majority class
    and ``no_depth`` counts those evaluated samples),
    each a :func:`~prinet.train.classify.class_metrics` on the same samples; ``size`` also holds its flight
    decision (``predict_sequences``) as ``track_offline`` and ``sequences``.

    Shapes: indices (N,); probs (N, C) in the order of ``classes``, appearance of N; pred_lidar,
    lidar_cluster_lidar (N, 3) LiDAR frame; reason (N,) the fallback index of
    :func:`~prinet.train.baselines.predict_baselines`.
    """
    class_id = cache.column("class_id").astype(np.int64)
    true = class_id[indices]
    if not (true >= 0).any():
        return None
    target = cache.target[indices].astype(np.float64)
    range_m = np.linalg.norm(target, axis=1)
    seqs = cache.sequences[indices].astype(str)
    order = np.lexsort((cache.t[indices], seqs))  # time order within each sequence, for the online decision
    seen = np.asarray(reason) != FALLBACK_REASONS.index("no_points")  # a point left under this interference
    size = fit_size_classifier(cache, train_indices, classes)
    angle = angular_size(cache.read(indices, ("bbox",))["bbox"], cache.rectified_left)
    common = (true[order], probs[order], seqs[order], classes, range_m[order], edges_m, seen[order])
    model = sequence_metrics(*common)
    deployed_size = log_size_at(angle, pred_lidar, cache.rect_from_lidar)[order]
    crop = None if appearance is None else appearance[order]
    deployed = sequence_metrics(*common, deployed_size, size.posterior, crop)
    no_depth = np.asarray(reason) >= 0
    measured = np.exp(
        np.where(no_depth, np.nan, log_size_at(angle, lidar_cluster_lidar, cache.rect_from_lidar))
    )
    flight = size.predict_sequences(measured, seqs)
    majority = majority_class(class_id[train_indices], len(indices))
    baselines = {
        "majority": class_metrics(true, majority, classes, range_m, edges_m),
        "size": class_metrics(true, size.predict(measured), classes, range_m, edges_m)
        | {
            "no_depth": int(no_depth.sum()),
            "params": size.to_dict(),
            "track_offline": class_metrics(true, flight, classes, range_m, edges_m),
            "sequences": per_sequence(true, flight, seqs, classes),
        },
    }
    out = {"classes": list(classes), **model, "deployed": deployed, "baselines": baselines}
    for name, cue in (cues or {}).items():
        cue = np.asarray(cue, np.float64)[order]
        out[name] = sequence_metrics(true[order], cue, seqs[order], classes, range_m[order], edges_m)
        out[name]["weight"] = (cue_weights or {}).get(name)
    return out


def _part(mask: np.ndarray, pred, target, geometric_pred: dict, edges_m) -> dict:
    """The count, and the model's and the baselines' metrics, on the samples of ``mask``."""
    out: dict = {"count": int(mask.sum())}
    if mask.any():
        out["model"] = localization_metrics(pred[mask], target[mask], edges_m)
        for name in BASELINES:
            out[name] = localization_metrics(geometric_pred[name][mask], target[mask], edges_m)
    return out
