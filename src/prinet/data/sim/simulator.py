"""Synthetic MMAUD: drone flights seen by the ground station's stereo fisheyes, LiDARs and radar.

``simulate(config, out)`` writes the challenge layout (``<out>/<split>/seqNNNN/{Image,livox_avia,...}``)
plus ``calib.yaml``, ``bbox/<ts>.npy`` (drone boxes in rectified pixels, only for images in which the drone
is inside both rectified views and not hidden by the scene) and ``simulation.yaml`` (the scenario, the seed
and what each sequence holds). The reader (:mod:`prinet.data.mmaud`) reads it like real data.

Physics: the drone (:mod:`~prinet.data.sim.uav`) flies a smooth random trajectory
(:mod:`~prinet.data.sim.trajectory`); cameras render it through ``MeiCamera`` (:mod:`~prinet.data.sim.render`);
LiDARs cast their scan patterns' beams against it and the scene (:mod:`~prinet.data.sim.sensors`); every
stream has its own clock (nominal rate, jitter, dropped frames). Each sequence draws from its own
``SeedSequence([seed, index])``, so output is bit-for-bit reproducible for a seed, whatever the number of
worker processes, and sequence k is the same whether 3 or 30 sequences are written. A sequence streams to
disk frame by frame; every file is written atomically.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from prinet import config as config_mod
from prinet.data import files
from prinet.data.calib import Calib, CameraCalib, default_rectified, write_calib
from prinet.data.frames import BBOX, CLASS, IMAGE, LABEL
from prinet.data.results import ResultRow, write_results_csv
from prinet.data.sim.render import CameraSim, ImageConfig
from prinet.data.sim.scene import Scene, SceneConfig
from prinet.data.sim.sensors import LidarConfig, LidarSim, RadarConfig, radar_frame
from prinet.data.sim.setup_cache import BEAM_BUDGET_BYTES, SetupCache
from prinet.data.sim.trajectory import Trajectory, TrajectoryConfig
from prinet.data.sim.uav import DRONE_TYPES, build_drone
from prinet.geometry.camera import MeiCamera
from prinet.geometry.se3 import invert, pose_from_rotvec
from prinet.interrupt import ignore_sigint, starting_workers
from prinet.resources import check_memory, worker_count

log = logging.getLogger(__name__)
SCENARIO_DIR = config_mod.PACKAGE_CONFIGS / "scenarios"


@dataclass(frozen=True)
class RigConfig:
    """The stereo camera rig: MMAUD's lenses (optionally at a lower resolution) and their mounting in L.

    Both cameras share the orientation ``rotvec_rad`` (lidar_from_cam rotation; zero: camera axes = L's
    axes, optical axis up); their centres sit ``baseline_m`` apart along the camera x axis about
    ``centre_m``, left at -x. No official extrinsics exist: these are nominal values.
    """

    lens_scale: float = 1.0
    baseline_m: float = 0.178
    centre_m: tuple[float, float, float] = (0.0, 0.2, -0.1)
    rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rectified_fov_deg: float = 120.0

    def __post_init__(self) -> None:
        if not 0.0 < self.lens_scale < float("inf"):
            raise ValueError(
                f"RigConfig.lens_scale: expected a number > 0 (1.0: MMAUD's 1280 x 960), found {self.lens_scale}"
            )
        if not 0.0 < self.rectified_fov_deg < 180.0:
            raise ValueError(
                f"RigConfig.rectified_fov_deg: expected a value in (0, 180), found {self.rectified_fov_deg}"
            )

    def cameras(self) -> dict[str, CameraCalib]:
        lenses = {"left": MeiCamera.mmaud_left(), "right": MeiCamera.mmaud_right()}
        rot = pose_from_rotvec(self.rotvec_rad)[:3, :3]
        out = {}
        for side, sign in (("left", -1.0), ("right", 1.0)):
            lens = lenses[side] if self.lens_scale == 1.0 else lenses[side].scaled(self.lens_scale)
            centre = np.asarray(self.centre_m) + rot[:, 0] * (sign * self.baseline_m / 2)
            lidar_from_cam = pose_from_rotvec(self.rotvec_rad, centre)
            out[side] = CameraCalib(
                lens, invert(lidar_from_cam), default_rectified(lens, self.rectified_fov_deg)
            )
        return out


@dataclass(frozen=True)
class ClockConfig:
    """Stream rates and timing noise (LiDAR and radar rates come from their own configs)."""

    camera_hz: float = 30.0
    label_hz: float = 20.0
    camera_jitter_ms: float = 1.5
    label_jitter_ms: float = 4.0
    drop_probability: float = 0.01
    start_time_s: float = 1706255000.0
    sequence_gap_s: float = 600.0


def _mid360() -> LidarConfig:
    return LidarConfig(
        name="lidar_360",
        pattern="lidar_360",
        translation_m=(0.0, 0.0, -0.15),
        rotvec_rad=(0.0, 0.0, 0.0),
        min_range_m=0.1,
        max_range_m=200.0,
        half_return_range_m=100.0,
        beam_divergence_deg=0.2,
    )


@dataclass(frozen=True)
class ScenarioConfig:
    """Everything a simulation run needs; YAML files in ``configs/scenarios/`` load into it strictly."""

    name: str = "custom"
    description: str = ""
    sequences: int = 4
    duration_s: float = 20.0
    split: str = "train"
    naming: Literal["seq0001", "seq1"] = "seq0001"
    drones: tuple[str, ...] = ("mavic3", "m30", "m300", "phantom4")
    label_noise_m: float = 0.003
    label_1x3_fraction: float = 0.0
    withhold_labels: bool = False  # like the val/test release: labels go to <root>/<split>_labels.csv instead
    rig: RigConfig = field(default_factory=RigConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    lidars: tuple[LidarConfig, ...] = field(default_factory=lambda: (LidarConfig(), _mid360()))
    radar: RadarConfig = field(default_factory=RadarConfig)
    clocks: ClockConfig = field(default_factory=ClockConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self) -> None:
        unknown = [d for d in self.drones if d not in DRONE_TYPES]
        if unknown or not self.drones:
            raise ValueError(
                f"ScenarioConfig.drones: unknown drone {unknown[:1]} (known: {', '.join(DRONE_TYPES)})"
            )
        if self.duration_s <= 0 or self.sequences < 1:
            raise ValueError(
                f"ScenarioConfig: need duration_s > 0 and sequences >= 1, found {self.duration_s}, {self.sequences}"
            )
        names = [lc.name for lc in self.lidars]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"ScenarioConfig.lidars: expected distinct LiDAR names, found {names}")

    def calib(self) -> Calib:
        cams = self.rig.cameras()
        lidars = {lc.name: lc.lidar_from_sensor for lc in self.lidars}
        note = (
            f"simulated rig (scenario {self.name!r}): MMAUD intrinsics x{self.rig.lens_scale:g}; "
            "extrinsics are the scenario's nominal values, NOT official (none are published)"
        )
        return Calib(
            cams["left"], cams["right"], lidars, self.radar.name if self.radar.enabled else None, note
        )


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str | Path) -> ScenarioConfig:
    """A scenario by name (``quick``, ``mmaud_like`` ...) or from a YAML file, loaded strictly."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ValueError(f"--scenario {path}: no such file")
        return config_mod.load_yaml(ScenarioConfig, path)
    if str(name_or_path) not in available_scenarios():
        raise ValueError(
            f"--scenario {name_or_path}: unknown scenario (available: {', '.join(available_scenarios())})"
        )
    return config_mod.load_yaml(ScenarioConfig, SCENARIO_DIR / f"{name_or_path}.yaml")


def stream_times(
    t_start: float,
    duration_s: float,
    rate_hz: float,
    jitter_ms: float,
    drop_p: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Frame stamps (integer microseconds, increasing) of one clock and their frame indices.

    Nominal period 1/rate_hz from a random phase, Gaussian jitter, frames dropped with ``drop_p``.
    Shapes: -> t_us (K,) int64, index (K,) int64.
    """
    n = int(np.floor(duration_s * rate_hz))
    k = np.arange(n)
    t = t_start + rng.uniform(0, 1.0 / rate_hz) + k / rate_hz + rng.normal(0, jitter_ms * 1e-3, n)
    keep = (rng.random(n) >= drop_p) & (t >= t_start) & (t < t_start + duration_s)
    t_us = np.round(t[keep] * 1e6).astype(np.int64)
    idx = k[keep]
    order = np.argsort(t_us, kind="stable")
    t_us, idx = t_us[order], idx[order]
    uniq = np.concatenate([[True], np.diff(t_us) > 0])
    return t_us[uniq], idx[uniq]


def sequence_name(cfg: ScenarioConfig, index: int) -> str:
    return f"seq{index + 1:04d}" if cfg.naming == "seq0001" else f"seq{index + 1}"


def simulate_sequence(
    cfg: ScenarioConfig,
    index: int,
    seed: int,
    root: str | Path,
    progress: Callable[[int], None] | None = None,
    cache: SetupCache | None = None,
) -> dict:
    """Write sequence ``index`` of a run with ``seed`` under ``root/<split>/``; returns its summary.

    ``cache`` keeps the rig's pixel rays and LiDAR beams for the process's next sequences (the files are the
    same with or without it). The sequence is written into a hidden ``.<name>.partial`` folder (ignored by
    the reader) that replaces ``<name>`` when complete, so a crash leaves no half sequence and a rerun never
    mixes two runs' files.
    With ``withhold_labels`` the summary carries the labels as ``withheld_labels`` (rows for the CSV).
    """
    import cv2

    cv2.setNumThreads(1)
    ss = np.random.SeedSequence([int(seed), int(index)])
    rngs = [np.random.default_rng(s) for s in ss.spawn(8 + len(cfg.lidars))]
    rng_scene, rng_traj, rng_clock, rng_left, rng_right, rng_label, rng_radar, rng_pick = rngs[:8]
    name = sequence_name(cfg, index)
    final_dir = Path(root) / cfg.split / name
    seq_dir = final_dir.with_name(f".{name}.partial")
    if seq_dir.exists():
        shutil.rmtree(seq_dir)
    drone = build_drone(DRONE_TYPES[cfg.drones[int(rng_pick.integers(len(cfg.drones)))]])
    c = cfg.clocks
    t_start = round((c.start_time_s + index * c.sequence_gap_s + rng_clock.uniform(0, 5)) * 1e6) / 1e6
    scene = Scene(cfg.scene, rng_scene)
    traj = Trajectory.generate(cfg.trajectory, t_start, cfg.duration_s, rng_traj)
    folders = [IMAGE, BBOX, *(lc.name for lc in cfg.lidars)] + ([cfg.radar.name] if cfg.radar.enabled else [])
    folders += [] if cfg.withhold_labels else [LABEL, CLASS]
    for folder in folders:
        (seq_dir / folder).mkdir(parents=True, exist_ok=True)
    counts = dict.fromkeys(folders, 0)
    tick = progress or (lambda n: None)
    calib = cfg.calib()
    cams = [
        CameraSim(cam, scene, cfg.image, rng, cache.pixel_rays(cam) if cache else None)
        for cam, rng in ((calib.left, rng_left), (calib.right, rng_right))
    ]
    _write_images(cfg, seq_dir, cams, drone, traj, t_start, rng_clock, counts, tick)
    for lc, rng in zip(cfg.lidars, rngs[8:]):
        sim = LidarSim(lc, scene, cache.beams(lc) if cache else None)
        times, frame_idx = stream_times(
            t_start, cfg.duration_s, sim.pattern.rate_hz, lc.jitter_ms, c.drop_probability, rng
        )
        for t_us, k in zip(times, frame_idx):
            scan = sim.scan(int(k), t_us / 1e6, drone, traj, rng)
            files.write_npy(seq_dir / lc.name / f"{files.format_timestamp(int(t_us))}.npy", scan.points)
            counts[lc.name] += 1
            tick(1)
    if cfg.radar.enabled:
        r = cfg.radar
        for t_us in stream_times(
            t_start, cfg.duration_s, r.rate_hz, r.jitter_ms, c.drop_probability, rng_radar
        )[0]:
            pts = radar_frame(r, scene, drone, traj.position(t_us / 1e6), rng_radar)
            files.write_npy(seq_dir / r.name / f"{files.format_timestamp(int(t_us))}.npy", pts)
            counts[r.name] += 1
            tick(1)
    withheld = _write_labels(cfg, seq_dir, name, drone, traj, t_start, rng_label, counts, tick)
    if final_dir.exists():
        shutil.rmtree(final_dir)
    os.replace(seq_dir, final_dir)
    summary = {
        "name": name,
        "split": cfg.split,
        "drone": drone.drone_type.name,
        "class_id": drone.drone_type.class_id,
        "t_start": t_start,
        "t_end": t_start + cfg.duration_s,
        "max_speed_mps": round(traj.max_speed, 3),
        "frames": counts,
    }
    if cfg.withhold_labels:
        summary["withheld_labels"] = withheld
    return summary


def _write_images(cfg, seq_dir, cams, drone, traj, t_start, rng, counts, tick) -> None:
    c = cfg.clocks
    for t_us in stream_times(
        t_start, cfg.duration_s, c.camera_hz, c.camera_jitter_ms, c.drop_probability, rng
    )[0]:
        t = t_us / 1e6
        pos, rot = traj.position(t), traj.attitude(t)
        left, right = (cam.expose(cam.radiance(drone, pos, rot), t) for cam in cams)
        stamp = files.format_timestamp(int(t_us))
        files.write_image_pair(seq_dir / IMAGE / f"{stamp}.png", left, right, cfg.image.png_compression)
        boxes = [cam.rect_box(drone, pos, rot) for cam in cams]
        if boxes[0] is not None and boxes[1] is not None:
            files.write_npy(seq_dir / BBOX / f"{stamp}.npy", np.stack(boxes))
            counts[BBOX] += 1
        counts[IMAGE] += 1
        tick(1)


def _write_labels(cfg, seq_dir, name, drone, traj, t_start, rng, counts, tick) -> list:
    c = cfg.clocks
    label_t, _ = stream_times(t_start, cfg.duration_s, c.label_hz, c.label_jitter_ms, c.drop_probability, rng)
    prism = traj.prism(label_t / 1e6, drone.prism_body) + rng.normal(0, cfg.label_noise_m, (len(label_t), 3))
    as_row = rng.random(len(label_t)) < cfg.label_1x3_fraction
    class_id = drone.drone_type.class_id
    if cfg.withhold_labels:
        return [
            ResultRow(name, t_us / 1e6, tuple(float(v) for v in p), class_id)
            for t_us, p in zip(label_t, prism)
        ]
    for t_us, p, row in zip(label_t, prism, as_row):
        stamp = files.format_timestamp(int(t_us))
        files.write_npy(seq_dir / LABEL / f"{stamp}.npy", p.reshape(1, 3) if row else p)
        files.write_npy(seq_dir / CLASS / f"{stamp}.npy", np.array([class_id], np.int64))
        counts[LABEL] += 1
        counts[CLASS] += 1
        tick(1)
    return []


def frames_per_sequence(cfg: ScenarioConfig) -> int:
    """Nominal number of files a sequence writes (images and their boxes, clouds, labels, classes)."""
    rates = (
        2 * cfg.clocks.camera_hz
        + 2 * cfg.clocks.label_hz
        + sum(lc.scan_pattern().rate_hz for lc in cfg.lidars)
    )
    rates += cfg.radar.rate_hz if cfg.radar.enabled else 0.0
    return int(cfg.duration_s * rates)


# One per worker process (set by _start_worker), so a worker's sequences share the rig's arrays.
_WORKER_CACHE: SetupCache | None = None


def _start_worker() -> None:
    global _WORKER_CACHE
    ignore_sigint()
    _WORKER_CACHE = SetupCache()


def _run_one(args: tuple) -> dict:
    return simulate_sequence(*args, cache=_WORKER_CACHE)


# Measured peak memory of one simulating process: a base, plus per pixel of a view (render buffers of both
# cameras) and per pixel and frame of the noise bank (both cameras, 3 float32 channels); plus, computed, what
# its SetupCache keeps: the beams' budget and both cameras' pixel rays (float64 ray + index + angle + mask).
_BASE_BYTES, _BYTES_PER_PX, _BANK_BYTES_PER_PX = 128 * 2**20, 320, 24
_CACHE_BYTES, _CACHE_BYTES_PER_PX = BEAM_BUDGET_BYTES, 2 * (24 + 8 + 8 + 1)


def check_scenario_memory(cfg: ScenarioConfig, workers: int) -> None:
    """Refuse a scenario whose rendering would not fit in this machine's memory (``workers`` processes)."""
    lens = cfg.rig.cameras()["left"].camera
    w, h = lens.width, lens.height
    per_px = _BYTES_PER_PX + _CACHE_BYTES_PER_PX + _BANK_BYTES_PER_PX * cfg.image.noise_bank_frames
    check_memory(
        workers * (_BASE_BYTES + _CACHE_BYTES + per_px * w * h),
        f"rig.lens_scale {cfg.rig.lens_scale:g} ({w} x {h} px views, {workers} process(es))",
        "lower rig.lens_scale (1.0 is MMAUD's 1280 x 960), image.noise_bank_frames or --workers",
    )


def _simulate_all(jobs: list[tuple], workers: int, progress: Callable[[int], None] | None) -> list[dict]:
    if workers == 1:
        cache = SetupCache()
        return [simulate_sequence(*job, progress=progress, cache=cache) for job in jobs]
    import multiprocessing as mp

    summaries = []
    # a Pool, not a ProcessPoolExecutor: on an error or a signal its workers are stopped at once (terminate)
    # instead of the executor's shutdown waiting for every running sequence to finish
    with starting_workers():
        pool = mp.get_context("spawn").Pool(workers, initializer=_start_worker)
    try:
        for summary in pool.imap(_run_one, jobs):
            summaries.append(summary)
            if progress is not None:
                progress(sum(summary["frames"].values()))
    finally:
        pool.terminate()
        pool.join()
    return summaries


def simulate(
    cfg: ScenarioConfig,
    out: str | Path,
    sequences: int | None = None,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Write ``sequences`` (default: the scenario's) sequences under ``out``; returns the run summary.

    ``workers`` > 1 simulates sequences in parallel processes (same output). ``progress(n)`` is called as
    files are written (per file with one worker, per finished sequence otherwise).
    """
    out = Path(out)
    n = cfg.sequences if sequences is None else int(sequences)
    if n < 1:
        raise ValueError(f"--sequences: expected at least 1, found {n}")
    workers = min(worker_count(workers), n)
    check_scenario_memory(cfg, workers)
    out.mkdir(parents=True, exist_ok=True)
    write_calib(out / "calib.yaml", cfg.calib())
    jobs = [(cfg, i, seed, out) for i in range(n)]
    try:
        summaries = _simulate_all(jobs, workers, progress)
    except BaseException:  # an error or a signal: finished sequences stay, partial ones go
        for i in range(n):
            shutil.rmtree(out / cfg.split / f".{sequence_name(cfg, i)}.partial", ignore_errors=True)
        raise
    withheld = [row for s in summaries for row in s.pop("withheld_labels", [])]
    if cfg.withhold_labels:
        write_results_csv(out / f"{cfg.split}_labels.csv", withheld)
    run = {
        "scenario": config_mod.to_dict(cfg),
        "seed": int(seed),
        "sequences": summaries,
        "writer": f"prinet {_version()}",
    }
    import yaml

    files.write_text(out / "simulation.yaml", yaml.safe_dump(run, sort_keys=False, width=120))
    log.info("wrote %d sequences to %s", n, out)
    return run


def _version() -> str:
    from prinet import __version__

    return __version__


__all__ = [
    "ClockConfig",
    "RigConfig",
    "ScenarioConfig",
    "available_scenarios",
    "load_scenario",
    "simulate",
    "simulate_sequence",
    "stream_times",
]
