"""Every labelled instant of a trained run's test flights: the frames alone against the tracks (offline smoothing,
online filter; constant velocity, constant acceleration), by gap to the nearest frame, by sigma strategy; the
per-frame sigma's calibration (each frame's answer as the client gives it, against its sigma); the tracker's cost
per frame against the edge's.

The frames go through the model once (``run_predict``, every paired frame, the no-point ones too); each answer is
scored against every label as ``prinet score`` does (an unanswered label takes the nearest answer). Beside the
default (the run's calibrated sigma table): ``points only`` tracks only the frames with a LiDAR point (what the
library answered before no-point frames went through the model), ``no bearing`` leaves the no-point frames the track
does not take in out of the answers at their instants (what it answered before their bearing was fused), ``one sigma`` gives every frame the with-point
sigma (the track trusts an image-only frame as much as a LiDAR one), ``learned sigma`` takes the sigma of a small
heteroscedastic head (an MLP over the latent z, the empty flag and the estimate's range) trained with the Gaussian
negative log-likelihood on the validation flights' errors of the frozen model, the alternative to the calibrated
table. ``near LiDAR`` are the labels within 1 s of a frame with points; ``at LiDAR frames`` the labels a frame with
points answered. With ``--split val`` (to choose settings without looking at the test flights) the learned head is
left out: it trains on those flights.

Run: .venv/bin/python bench/instants.py --run RUN --data DATA [--split test] [--name instants]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, write_results  # noqa: E402
from prinet.data.mmaud import open_dataset  # noqa: E402
from prinet.deploy.client_answers import client_cues, frame_answers  # noqa: E402
from prinet.deploy.edge import per_axis_rmse, run_predict  # noqa: E402
from prinet.deploy.engine import server_engine  # noqa: E402
from prinet.deploy.instants import LIDAR_REACH_S, answer_instants, nearest, same_instant  # noqa: E402
from prinet.deploy.pipeline import open_pipeline  # noqa: E402
from prinet.score import labels_of_dataset, score_results  # noqa: E402
from prinet.track import TrackConfig  # noqa: E402
from prinet.train.uncertainty import coverage  # noqa: E402


def _per_axis_mean(err: list) -> float | None:
    rmse = per_axis_rmse(np.concatenate(err).reshape(-1, 3)) if err else None
    return rmse["mean"] if rmse else None


def _lidar_parts(answers, frames, labels) -> dict:
    """RMSE over the labels within 1 s of a frame with points, and at those frames (answer and frame)."""
    near, at_ans, at_frame = [], [], []
    names = np.asarray(answers.sequence, object)
    for name, lab in labels.items():
        t_pts = np.sort([f.t for f in frames if f.sequence == name and not f.empty])
        mine = np.flatnonzero(names == name)
        if not len(t_pts) or not len(mine):
            continue
        mine = mine[np.argsort(answers.t[mine], kind="stable")]
        j = same_instant(answers.t[mine], lab.t)
        ok = j >= 0
        a, truth = mine[j[ok]], lab.position[ok]
        err = answers.position[a] - truth
        close = np.abs(t_pts[nearest(t_pts, lab.t[ok])] - lab.t[ok]) <= 1.0
        at = (
            (answers.source[a] == "frame") & ~answers.empty[a] & np.isfinite(answers.frame_position[a]).all(1)
        )
        near.append(err[close])
        at_ans.append(err[at])
        at_frame.append(answers.frame_position[a][at] - truth[at])
    return {
        "near_lidar_rmse_mean_m": _per_axis_mean(near),
        "near_lidar_labels": int(sum(len(e) for e in near)),
        "at_lidar_frames_rmse_mean_m": _per_axis_mean(at_ans),
        "at_lidar_frames_per_frame_rmse_mean_m": _per_axis_mean(at_frame),
    }


def _features(result) -> np.ndarray:
    z = np.stack([f.z for f in result.frames]).astype(np.float32)
    rng = np.linalg.norm(result.positions, axis=1, keepdims=True) / 40.0
    return np.concatenate([z, result.empty[:, None].astype(np.float32), rng.astype(np.float32)], axis=1)


def learned_sigma(val, test, steps: int = 1500, seed: int = 0) -> np.ndarray:
    """Per-axis sigma of the test frames from an MLP trained by Gaussian NLL on the validation frames' errors."""
    import torch

    torch.manual_seed(seed)
    x_val = torch.from_numpy(_features(val))
    labelled = np.isfinite(val.targets).all(axis=1)
    err = torch.from_numpy((val.positions - val.targets)[labelled]).float()
    x_val = x_val[torch.from_numpy(labelled)]
    mu, sd = x_val.mean(0), x_val.std(0).clamp_min(1e-3)
    head = torch.nn.Sequential(torch.nn.Linear(x_val.shape[1], 32), torch.nn.ReLU(), torch.nn.Linear(32, 3))
    opt = torch.optim.Adam(head.parameters(), lr=3e-3, weight_decay=1e-4)
    for _ in range(steps):
        log_var = head((x_val - mu) / sd)
        loss = 0.5 * (log_var + err**2 / log_var.exp()).mean()  # Gaussian NLL, up to a constant
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return head((torch.from_numpy(_features(test)) - mu) / sd).mul(0.5).exp().double().numpy()


@dataclass
class _Estimate:
    sequence: str
    t: float
    empty: bool


def baseline_cases(run: str, split: str) -> list:
    """``lidar_cluster`` and ``box_fit`` on the run's cache, with their own sigma tables (calibrated on the
    validation flights like the model's), per frame and tracked offline, as cases for :func:`main`."""
    from prinet.preprocess.cache import Cache
    from prinet.preprocess.dataset import NoiseConfig
    from prinet.train.baselines import fit_baselines, predict_baselines
    from prinet.train.data import part_indices
    from prinet.train.records import read_run_record
    from prinet.train.uncertainty import calibrate_sigma

    record = read_run_record(run)
    cache = Cache(record.data.cache)
    parts = {k: part_indices(cache, record.split, k) for k in ("train", "val", split)}
    fitted = fit_baselines(cache, parts["train"])
    pred = {k: predict_baselines(fitted, cache, parts[k], NoiseConfig()) for k in ("val", split)}
    target_val = cache.target[parts["val"]].astype(np.float64)
    mean = cache.target[parts["train"]].astype(np.float64).mean(0)
    names = [str(key).rsplit("/", 1)[-1] for key in cache.sequences[parts[split]]]
    empty = pred[split]["n_points"] == 0
    frames = [_Estimate(n, float(t), bool(e)) for n, t, e in zip(names, cache.t[parts[split]], empty)]
    cases = []
    for name in ("lidar_cluster", "box_fit"):
        table = calibrate_sigma(pred["val"][name], target_val, pred["val"]["n_points"] == 0, mean)
        est = pred[split][name].astype(np.float64)
        sig = table(est, empty)
        cases += [(f"{name}, per-frame", "none", "cv", frames, est, sig, {})]
        cases += [(f"{name}, offline cv", "smooth", "cv", frames, est, sig, {})]
        cases += [(f"{name}, online cv", "causal", "cv", frames, est, sig, {})]
    return cases


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--name", default="instants", help="bench/results/<name>.json")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)  # as `prinet predict` (two spin-waiting threads on a busy CPU: 9x slower)
    deployment, pipeline, queries = open_pipeline(args.run, args.data, part=args.split)
    t0 = time.perf_counter()
    result = run_predict(pipeline, queries.samples, server_engine(deployment))
    edge_s_per_frame = (time.perf_counter() - t0) / max(len(result.frames), 1)
    labels = labels_of_dataset(open_dataset(args.data), list(queries.times))
    table = deployment.sigma
    prior = (np.asarray(table.prior_m), np.asarray(table.prior_sigma_m))
    frames, pos, sig = result.frames, result.positions, result.sigma
    empty = result.empty
    points_sigma = table(pos, np.zeros(len(pos), bool))
    keep = [i for i, f in enumerate(frames) if not f.empty]
    cases = [("per-frame", "none", "cv", frames, pos, sig, {})]
    for motion in ("cv", "ca"):
        cases += [(f"online {motion}", "causal", motion, frames, pos, sig, {})]
        cases += [(f"offline {motion}", "smooth", motion, frames, pos, sig, {})]
    for gap in (1.0, 10.0):
        cases += [(f"offline cv, max_gap_s {gap:g}", "smooth", "cv", frames, pos, sig, {"max_gap_s": gap})]
    for reach in (0.0, 0.5, 1.0, 2.0, 5.0):
        cases += [
            (f"offline cv, reach {reach:g} s", "smooth", "cv", frames, pos, sig, {"lidar_reach_s": reach})
        ]
        cases += [
            (f"online cv, reach {reach:g} s", "causal", "cv", frames, pos, sig, {"lidar_reach_s": reach})
        ]
    for mode, name in (("smooth", "offline"), ("causal", "online")):
        cases += [
            (f"{name} cv, points only", mode, "cv", [frames[i] for i in keep], pos[keep], sig[keep], {})
        ]
        cases += [(f"{name} cv, no bearing", mode, "cv", frames, pos, sig, {"bearing": None})]
    cases += [("offline cv, one sigma", "smooth", "cv", frames, pos, points_sigma, {})]
    sigmas = {"calibrated": sig}
    if args.split != "val":  # the learned head trains on the validation flights
        _, _, val_queries = open_pipeline(args.run, args.data, part="val")
        val = run_predict(pipeline, val_queries.samples, server_engine(deployment))
        sigmas["learned"] = learned_sigma(val, result)
        cases += [("offline cv, learned sigma", "smooth", "cv", frames, pos, sigmas["learned"], {})]
    cases += baseline_cases(args.run, args.split)
    rows, out = [], {}
    cues = client_cues(result, deployment)  # the run's classes and its box line per type, for its own frames
    for name, mode, motion, fr, p_, s_, changes in cases:
        reach = changes.pop("lidar_reach_s", LIDAR_REACH_S)
        mine = cues if fr is frames else {}
        if "bearing" in changes:
            mine = mine | {"bearing": changes.pop("bearing")}
        config = TrackConfig(motion=motion, **changes)
        t1 = time.perf_counter()
        answers = answer_instants(fr, p_, s_, queries.times, mode, config, prior, reach, **mine)
        track_s = time.perf_counter() - t1
        score = score_results(answers.rows(), labels, answers)
        m = score["all_labels"]
        entry = {
            "coverage": score["coverage"],
            "rmse_m": m["rmse_m"],
            "rmse_mean_m": m["rmse_mean_m"],
            "by_gap_s": score.get("by_gap_s"),
            "sources": answers.counts(),
            "us_per_frame": 1e6 * track_s / max(len(fr), 1),
            **_lidar_parts(answers, frames, labels),
        }
        out[name] = entry
        gaps = {f"gap {b['lo_s']:g}+": b.get("rmse_mean_m") for b in entry["by_gap_s"] or []}
        rows.append(
            {"answer": name, "answered %": 100 * entry["coverage"], "mean": m["rmse_mean_m"]}
            | {a: m["rmse_m"][a] for a in "xyz"}
            | {
                "near LiDAR": entry["near_lidar_rmse_mean_m"],
                "at LiDAR frames": entry["at_lidar_frames_rmse_mean_m"],
            }
            | gaps
            | {"us/frame": entry["us_per_frame"]}
        )
    labelled = np.isfinite(result.targets).all(axis=1)
    parts = (("all", np.ones(len(pos), bool)), ("with_points", ~empty), ("no_points", empty))
    # each frame as the client answers it (an empty view: its box line)
    answered = frame_answers(result, cues)
    cal = {
        f"{how} {part}": coverage(
            answered[labelled & mask], result.targets[labelled & mask], s_[labelled & mask]
        )
        for how, s_ in sigmas.items()
        for part, mask in parts
    }
    print(f"{len(frames)} frames ({int(empty.sum())} without a LiDAR point) of {len(labels)} test flights, "
          f"{sum(len(v.t) for v in labels.values())} labels; edge {1e3 * edge_s_per_frame:.1f} ms/frame")  # fmt: skip
    print_table(rows, list(rows[0]))
    for part, c in cal.items():
        print(
            f"sigma calibration, {part} [{c['count']}]: within 1 sigma "
            + " ".join(f"{a} {c['within_1sigma'][a]:.2f}" for a in "xyz")
            + ", within 2 sigma "
            + " ".join(f"{a} {c['within_2sigma'][a]:.2f}" for a in "xyz")
        )
    write_results(
        args.name,
        {
            "args": vars(args),
            "frames": len(frames),
            "empty_frames": int(empty.sum()),
            "edge_ms_per_frame": 1e3 * edge_s_per_frame,
            "answers": out,
            "calibration": cal,
            "sigma_table": table.to_dict(),
        },
    )


if __name__ == "__main__":
    main()
