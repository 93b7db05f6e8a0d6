"""prinet.data.sim: the simulator that writes synthetic flights in the MMAUD layout (``prinet simulate``).

``simulator`` (scenarios, the rig, one sequence per worker) builds on ``trajectory`` (smooth flight paths),
``uav`` and ``scene`` (primitive shapes), ``raycast`` (ray/primitive intersection), ``render`` (fisheye images)
and ``sensors`` (LiDAR scan patterns, radar). Nothing outside this subpackage imports them except tests.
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
