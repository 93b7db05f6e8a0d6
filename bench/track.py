"""Tracker speed against filterpy, and accuracy on synthetic flights with image-only stretches and gaps.

Speed: microseconds per estimate of ``smooth()`` (gated filter + RTS + answers at 5 Hz queries) against
filterpy's ``KalmanFilter`` predict/update + ``rts_smoother``, and of ``OnlineTracker.update`` (returns an
answer each time) against filterpy's predict/update alone; same estimates and model (filterpy without a
gate), one flight, interleaved in one run. ``x_*``: how many times faster than filterpy.

Accuracy: ``Trajectory.generate`` flights (5-40 m, 1-8 m/s) seen at 10 Hz (+-10 ms jitter): LiDAR
stretches (sigma 0.1 m, true noise as stated), image-only stretches (stated sigma 2.5 m per axis; true
error a per-flight bias N(0, 1.5 m) plus N(0, 2.0 m) noise), gaps with no estimate (0.3-8 s) and 1 %
gross wrong detections (5-30 m off, stated sigma 0.1 m). Queries (labels) at 5 Hz on their own clock.
"per_frame" answers each query with the nearest estimate in time. RMSE of the 3D error, by the time from
the query to the nearest estimate, and by the regime of the nearest estimate; ``cover1`` is the fraction of
per-axis errors within 1 sigma (0.683 if calibrated); ``median_all`` is the median 3D error.

Run: .venv/bin/python bench/track.py [--flights 12] [--sweep]   (--sweep: the grids that chose the defaults,
on other seeds than the report)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, time_interleaved, write_results  # noqa: E402
from prinet.data.sim.trajectory import Trajectory, TrajectoryConfig  # noqa: E402
from prinet.track import OnlineTracker, TrackConfig, smooth  # noqa: E402
from prinet.track.model import initial_state, process_noise, transition  # noqa: E402

GAP_BINS = [(0.0, 0.1), (0.1, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, np.inf)]
LIDAR_SIGMA, IMAGE_SIGMA, IMAGE_BIAS, IMAGE_NOISE = 0.1, 2.5, 1.5, 2.0


@dataclasses.dataclass
class Flight:
    """Shapes: t (M,), pos/sigma (M, 3), lidar/outlier (M,) bool; query_t (N,), truth_q (N, 3)."""

    t: np.ndarray
    pos: np.ndarray
    sigma: np.ndarray
    lidar: np.ndarray
    outlier: np.ndarray
    query_t: np.ndarray
    truth_q: np.ndarray


def simulate_flight(seed: int, duration_s: float = 120.0) -> Flight:
    rng = np.random.default_rng(seed)
    traj = Trajectory.generate(TrajectoryConfig(range_m=(5.0, 40.0)), 0.0, duration_s, rng)
    t = np.arange(0.0, duration_s, 0.1) + rng.uniform(-0.01, 0.01, size=int(round(duration_s * 10)))
    t = t[(t > 0) & (t < duration_s)]
    keep = np.ones(t.size, bool)
    lidar = np.ones(t.size, bool)
    s = 0.0
    while s < duration_s:  # alternate LiDAR and image-only stretches, gaps inside either
        lidar_len, image_len = rng.exponential(6.0), rng.exponential(3.0)
        lidar[(t >= s + lidar_len) & (t < s + lidar_len + image_len)] = False
        if rng.random() < 0.5:
            g0 = s + rng.uniform(0.0, lidar_len + image_len)
            keep[(t >= g0) & (t < g0 + rng.choice([0.3, 1.0, 2.0, 4.0, 8.0]))] = False
        s += lidar_len + image_len
    t, lidar = t[keep], lidar[keep]
    truth = traj.position(t)
    bias = rng.normal(0.0, IMAGE_BIAS, size=3)
    err = np.where(
        lidar[:, None],
        rng.normal(0.0, LIDAR_SIGMA, size=truth.shape),
        bias + rng.normal(0.0, IMAGE_NOISE, size=truth.shape),
    )
    sigma = np.where(lidar[:, None], LIDAR_SIGMA, IMAGE_SIGMA) * np.ones((1, 3))
    outlier = rng.random(t.size) < 0.01
    direction = rng.normal(size=(t.size, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    err[outlier] = direction[outlier] * rng.uniform(5.0, 30.0, size=(outlier.sum(), 1))
    sigma[outlier] = LIDAR_SIGMA
    query_t = np.arange(0.037, duration_s, 0.2)
    return Flight(t, truth + err, sigma, lidar, outlier, query_t, traj.position(query_t))


def per_frame(f: Flight) -> np.ndarray:
    """The nearest estimate in time for each query. Shapes: -> (N, 3)."""
    right = np.clip(np.searchsorted(f.t, f.query_t), 1, f.t.size - 1)
    left = right - 1
    nearest = np.where(f.query_t - f.t[left] <= f.t[right] - f.query_t, left, right)
    return f.pos[nearest]


def query_context(f: Flight) -> tuple[np.ndarray, np.ndarray]:
    """Time to the nearest estimate and whether that estimate is LiDAR-like, per query."""
    right = np.clip(np.searchsorted(f.t, f.query_t), 1, f.t.size - 1)
    left = right - 1
    use_left = f.query_t - f.t[left] <= f.t[right] - f.query_t
    nearest = np.where(use_left, left, right)
    return np.abs(f.t[nearest] - f.query_t), f.lidar[nearest]


def evaluate(flights: list[Flight], configs: dict[str, TrackConfig | None]) -> dict:
    """RMSE (m) per method over all queries, per gap bin and per regime; coverage and gating counts."""
    errs: dict[str, list] = {k: [] for k in configs}
    cover: dict[str, list] = {k: [] for k in configs}
    gate = {k: {"outliers_rejected": 0, "good_rejected": 0} for k in configs}
    gaps, lidar = [], []
    n_out = n_good = 0
    for f in flights:
        g, li = query_context(f)
        gaps.append(g)
        lidar.append(li)
        n_out += int(f.outlier.sum())
        n_good += int((~f.outlier).sum())
        for name, cfg in configs.items():
            if cfg is None:
                pos, sig = per_frame(f), None
            else:
                ans = smooth(f.t, f.pos, f.sigma, f.query_t, cfg)
                pos, sig = ans.position, ans.sigma
                gate[name]["outliers_rejected"] += int(ans.rejected[f.outlier].sum())
                gate[name]["good_rejected"] += int(ans.rejected[~f.outlier].sum())
            errs[name].append(np.linalg.norm(pos - f.truth_q, axis=1))
            if sig is not None:
                cover[name].append(np.abs(pos - f.truth_q) <= sig)
    gaps_a, lidar_a = np.concatenate(gaps), np.concatenate(lidar)
    out: dict = {"n_queries": int(gaps_a.size), "n_outliers": n_out, "n_good": n_good, "methods": {}}
    for name in configs:
        e = np.concatenate(errs[name])
        dense = lidar_a & (gaps_a < 0.1)
        row = {
            "all": _rmse(e),
            "median_all": float(np.median(e)),
            "lidar": _rmse(e[lidar_a]),
            "lidar_dense": _rmse(e[dense]),
            "image": _rmse(e[~lidar_a]),
        }
        for lo, hi in GAP_BINS:
            row[f"gap_{lo:g}-{hi:g}s"] = _rmse(e[(gaps_a >= lo) & (gaps_a < hi)])
        if cover[name]:
            row["cover1"] = float(np.concatenate(cover[name]).mean())
            row.update(gate[name])
        out["methods"][name] = row
    out["queries_per_gap_bin"] = {
        f"gap_{lo:g}-{hi:g}s": int(((gaps_a >= lo) & (gaps_a < hi)).sum()) for lo, hi in GAP_BINS
    }
    return out


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def filterpy_smooth(f: Flight, cfg: TrackConfig, backward: bool = True):
    """filterpy KalmanFilter predict/update over every estimate (no gate), then (``backward``) its
    rts_smoother: the speed reference, on the tracker's model."""
    from filterpy.kalman import KalmanFilter
    from scipy.linalg import block_diag

    d = cfg.state_dim
    kf = KalmanFilter(dim_x=3 * d, dim_z=3)
    kf.H = np.zeros((3, 3 * d))
    kf.H[[0, 1, 2], [0, d, 2 * d]] = 1.0
    x0, P0 = initial_state(f.pos[0], f.sigma[0] ** 2, cfg)
    kf.x, kf.P = x0.reshape(-1, 1), block_diag(*P0)
    xs, Ps, Fs, Qs = [kf.x.copy()], [kf.P.copy()], [np.eye(3 * d)], [np.zeros((3 * d, 3 * d))]
    for k in range(1, f.t.size):
        dt = f.t[k] - f.t[k - 1]
        F1, Q1 = transition(dt, d), process_noise(dt, d, cfg.noise_density)
        F, Q = block_diag(F1, F1, F1), block_diag(Q1, Q1, Q1)
        kf.predict(F=F, Q=Q)
        kf.update(f.pos[k], R=np.diag(f.sigma[k] ** 2))
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
        Fs.append(F)
        Qs.append(Q)
    if backward:
        return kf.rts_smoother(np.array(xs), np.array(Ps), Fs=Fs, Qs=Qs)
    return xs, Ps


def online_run(f: Flight, cfg: TrackConfig) -> None:
    tracker = OnlineTracker(cfg)
    for k in range(f.t.size):
        tracker.update(f.t[k], f.pos[k], f.sigma[k])


def bench_speed(f: Flight) -> list[dict]:
    rows = []
    for motion in ("cv", "ca"):
        cfg = TrackConfig(motion=motion)
        t = time_interleaved(
            {
                "smooth": lambda c=cfg: smooth(f.t, f.pos, f.sigma, f.query_t, c),
                "online": lambda c=cfg: online_run(f, c),
                "filterpy_rts": lambda c=cfg: filterpy_smooth(f, c),
                "filterpy_kf": lambda c=cfg: filterpy_smooth(f, c, backward=False),
            },
            min_time_s=2.0,
            max_rounds=20,
        )
        m = f.t.size
        rows.append(
            {
                "motion": motion,
                "estimates": m,
                "smooth_us": t["smooth"] / m * 1e6,
                "filterpy_kf_rts_us": t["filterpy_rts"] / m * 1e6,
                "x_smooth": t["filterpy_rts"] / t["smooth"],
                "online_update_us": t["online"] / m * 1e6,
                "filterpy_kf_us": t["filterpy_kf"] / m * 1e6,
                "x_online": t["filterpy_kf"] / t["online"],
            }
        )
    return rows


def sweep(flights: list[Flight]) -> dict:
    """The grids behind the defaults (smoothed RMSE, m, over all queries)."""
    out: dict = {}
    for motion, grid in (("cv", [0.25, 0.5, 1.0, 2.0, 4.0]), ("ca", [0.25, 0.5, 1.0, 2.0, 4.0, 8.0])):
        res = evaluate(flights, {f"{a:g}": TrackConfig(motion=motion, accel_sigma=a) for a in grid})
        out[f"{motion}_accel_sigma"] = {
            k: {m: v[m] for m in ("all", "lidar_dense", "image", "cover1")} for k, v in res["methods"].items()
        }
        print(
            f"{motion}_accel_sigma ->",
            {
                k: (round(v["all"], 4), round(v["lidar_dense"], 4))
                for k, v in out[f"{motion}_accel_sigma"].items()
            },
        )
    grids = {
        "max_extrapolation_s": [0.25, 0.5, 1.0, 2.0, 4.0, 1e9],
        "init_velocity_sigma": [1.0, 2.0, 5.0, 10.0],
        "init_accel_sigma": [0.5, 1.0, 3.0, 10.0],
        "reinit_after": [2, 3, 5, 10],
        "max_gap_s": [1.0, 3.0, 10.0, 30.0],
        "reinit_merge": [False, True],
        "fuse_gap_ends": [False, True],
    }
    for field, grid in grids.items():
        for motion in ("cv", "ca"):
            if field == "init_accel_sigma" and motion == "cv":
                continue
            res = evaluate(flights, {f"{v:g}": TrackConfig(motion=motion, **{field: v}) for v in grid})
            key = f"{motion}_{field}"
            out[key] = {
                k: {m: v[m] for m in ("all", "lidar_dense", "image", "gap_2-4s", "gap_4-infs", "cover1")}
                for k, v in res["methods"].items()
            }
            print(key, "->", {k: round(v["all"], 4) for k, v in out[key].items()})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--flights", type=int, default=12)
    parser.add_argument("--sweep", action="store_true")
    args = parser.parse_args()
    start = time.perf_counter()
    if args.sweep:
        result = sweep([simulate_flight(seed) for seed in range(1000, 1000 + args.flights)])
        write_results("track_sweep", result)
        return
    flights = [simulate_flight(seed) for seed in range(args.flights)]
    speed = bench_speed(flights[0])
    print_table(speed, list(speed[0]))
    acc = evaluate(
        flights, {"per_frame": None, "cv": TrackConfig(motion="cv"), "ca": TrackConfig(motion="ca")}
    )
    cols = [
        "method",
        "all",
        "median_all",
        "lidar",
        "lidar_dense",
        "image",
        *[f"gap_{lo:g}-{hi:g}s" for lo, hi in GAP_BINS],
    ]
    print(
        f"\nRMSE m over {acc['n_queries']} queries of {args.flights} flights; per gap bin:",
        acc["queries_per_gap_bin"],
    )
    print_table([{"method": k, **v} for k, v in acc["methods"].items()], cols)
    gate_rows = [{"method": k, **v} for k, v in acc["methods"].items() if "cover1" in v]
    print(f"\noutliers: {acc['n_outliers']}, good estimates: {acc['n_good']}")
    print_table(gate_rows, ["method", "cover1", "outliers_rejected", "good_rejected"])
    wall = time.perf_counter() - start
    print(f"wall {wall:.1f} s")
    write_results("track", {"speed": speed, "accuracy": acc, "flights": args.flights, "wall_s": wall})


if __name__ == "__main__":
    main()
