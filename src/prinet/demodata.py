"""The demo's data: many short ``quick`` flights with cameras at 10 Hz and labels at 5 Hz, and their quick-profile
cache, each step reused when a rerun finds it finished. ``prinet demo``, the experiments (without ``--cache``),
``bench/`` and the slow tests build their data here.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

log = logging.getLogger("prinet.demo")
#: Neighbouring frames 50 ms apart are near copies: for the same CPU time, more and shorter flights at 10 / 5 Hz
#: give the models more diverse positions and backgrounds than MMAUD's 30 / 20 Hz.
CAMERA_HZ, LABEL_HZ = 10.0, 5.0


def simulate_step(
    out: Path, sequences: int, duration_s: float, seed: int, workers: int, progress: bool
) -> Path:
    """``sequences`` quick flights of ``duration_s`` seconds at 10 / 5 Hz in ``out/data`` (reused when the same
    simulation is there; another one there is an error)."""
    import dataclasses

    import yaml
    from tqdm import tqdm

    from prinet.config import to_dict
    from prinet.data.sim.simulator import frames_per_sequence, load_scenario, simulate

    quick = load_scenario("quick")
    clocks = dataclasses.replace(quick.clocks, camera_hz=CAMERA_HZ, label_hz=LABEL_HZ)
    cfg = dataclasses.replace(quick, duration_s=duration_s, sequences=sequences, clocks=clocks)
    data = out / "data"
    done = data / "simulation.yaml"
    if done.is_file():
        stored = yaml.safe_load(done.read_text())
        if stored.get("scenario") == to_dict(cfg) and stored.get("seed") == seed:
            log.info("[1/6] simulate: reusing %s", data)
            return data
        raise ValueError(f"{data}: holds another simulation (scenario or seed differ); use another --out")
    log.info("[1/6] simulate: %d x %.0f s quick flights -> %s", sequences, duration_s, data)
    total = sequences * frames_per_sequence(cfg)
    with tqdm(total=total, desc="simulate", unit="file", file=sys.stderr, disable=not progress) as bar:
        simulate(cfg, data, sequences=sequences, seed=seed, workers=workers, progress=bar.update)
    return data


def preprocess_step(
    data: Path,
    out: Path,
    workers: int,
    progress: bool,
    config=None,
    suffix: str = "",
) -> Path:
    """The quick-profile cache of ``data`` in ``out/cache`` (samples whose depth view holds no LiDAR point kept,
    flagged, as by default); ``config`` (a ``CacheConfig``) replaces the profile's, into ``out/cache<suffix>``."""
    from prinet.config import config_hash
    from prinet.preprocess.build import build_cache
    from prinet.preprocess.cache import Cache
    from prinet.profiles import cache_profile

    cache = out / ("cache" + suffix)
    config = config or cache_profile("quick")
    if (cache / "manifest.json").is_file() and Cache(cache).manifest.get("config_hash") == config_hash(
        config
    ):
        log.info("[2/6] preprocess: reusing %s", cache)
        return cache
    log.info("[2/6] preprocess -> %s", cache)
    build_cache(data, cache, config, workers=workers, progress=progress)
    return cache
