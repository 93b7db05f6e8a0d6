"""prinet.data.sim: the simulator that writes synthetic flights in the MMAUD layout (``prinet simulate``).

``simulator`` (scenarios, the rig, one sequence per worker) builds on ``trajectory`` (smooth flight paths),
``uav`` and ``scene`` (primitive shapes), ``raycast`` (ray/primitive intersection), ``render`` (fisheye images)
and ``sensors`` (LiDAR scan patterns, radar); ``setup_cache`` keeps what every flight of a process computes alike
(pixel rays, LiDAR beams). Nothing outside this subpackage imports them except tests and the benchmark.
"""

from __future__ import annotations

from prinet.data.sim.simulator import (
    RigConfig,
    ScenarioConfig,
    frames_per_sequence,
    load_scenario,
    sequence_name,
    simulate,
    simulate_sequence,
)

__all__ = [
    "RigConfig",
    "ScenarioConfig",
    "frames_per_sequence",
    "load_scenario",
    "sequence_name",
    "simulate",
    "simulate_sequence",
]
