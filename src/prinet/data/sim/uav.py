"""Drone shapes for the simulator: MMAUD's drone types built from a body, arms, motors, rotor discs and a prism.

Body frame B: x forward, y left, z up, origin at the body centre. Overall sizes (length x width x height,
propellers excluded) follow MMAUD's table (MMAUD.md); the M30 is not in that table and uses DJI's published
unfolded size (470 x 585 x 215 mm). Rotor discs are drawn as thin cylinders with partial coverage (spinning
blades block only part of the disc). The ground truth is the centre of a survey prism on top of the body,
as in MMAUD (a Leica tracking prism, not the drone's centre).

Class ids: the MMAUD release has four classes (0..3: Mavic 3, M30, M300, Phantom 4) but does not publish
their order; the order here is this project's choice. ``mavic2`` and ``avata`` are extra types (ids 4, 5),
off by default.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prinet.data.sim import raycast
from prinet.data.sim.raycast import BOX, CYLINDER, ELLIPSOID, Primitives


@dataclass(frozen=True)
class DroneType:
    """Published dimensions and looks of one drone model. Sizes in metres; RCS in m^2 (MMAUD's table)."""

    name: str
    class_id: int
    size_m: tuple[float, float, float]  # length (x), width (y), height (z), propellers excluded
    prop_radius_m: float
    rcs_m2: float
    albedo: tuple[float, float, float]  # linear RGB of the shell
    reflectivity: float  # LiDAR reflectivity of the shell, 0..1
    landing_gear: bool


DRONE_TYPES: dict[str, DroneType] = {
    t.name: t
    for t in (
        DroneType("mavic3", 0, (0.348, 0.283, 0.108), 0.120, 0.098, (0.20, 0.20, 0.21), 0.25, False),
        DroneType("m30", 1, (0.470, 0.585, 0.215), 0.190, 0.25, (0.09, 0.09, 0.10), 0.15, True),
        DroneType("m300", 2, (0.810, 0.670, 0.430), 0.267, 0.5407, (0.10, 0.10, 0.11), 0.15, True),
        DroneType("phantom4", 3, (0.350, 0.350, 0.198), 0.120, 0.1225, (0.60, 0.60, 0.60), 0.55, True),
        DroneType("mavic2", 4, (0.322, 0.242, 0.084), 0.108, 0.077, (0.22, 0.22, 0.23), 0.25, False),
        DroneType("avata", 5, (0.180, 0.180, 0.080), 0.060, 0.0324, (0.15, 0.15, 0.16), 0.2, False),
    )
}

_ROTOR_COVERAGE = 0.35  # fraction of a spinning rotor disc that blocks a ray
_ROTOR_ALBEDO = (0.05, 0.05, 0.05)
_PRISM_RADIUS_M = 0.025


@dataclass(frozen=True)
class DroneModel:
    """The geometry of one drone in its body frame.

    ``solid``: opaque parts; ``rotors``: rotor discs (partial coverage); ``prism_body``: the ground-truth
    point; ``radius``: a sphere about the origin containing everything.
    Shapes: prism_body (3,).
    """

    drone_type: DroneType
    solid: Primitives
    rotors: Primitives
    prism_body: np.ndarray
    radius: float
    hull: np.ndarray  # points whose convex hull contains the drone (tight image boxes). Shapes: (K, 3) in B

    def hull_points(self) -> np.ndarray:
        """Points whose convex hull contains the drone. Shapes: (K, 3) in B."""
        return self.hull


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def build_drone(drone_type: DroneType) -> DroneModel:
    """Build the geometry of ``drone_type`` (deterministic: one shape per type)."""
    length, width, height = drone_type.size_m
    shell, refl = drone_type.albedo, drone_type.reflectivity
    span = max(length, width)
    motor_r = 0.045 * span
    arm_w = 0.05 * span
    # Motor centres: the arms reach the overall length/width (props overhang, as in the published sizes).
    mx, my = length / 2 - motor_r, width / 2 - motor_r
    gear_h = 0.45 * height if drone_type.landing_gear else 0.0
    body_h = height - gear_h  # body, arms, motors stack above the gear
    body_z = height / 2 - body_h / 2  # body centre height in B
    parts = [
        raycast.make(
            ELLIPSOID, (0.0, 0.0, body_z), (0.30 * length, 0.22 * width, 0.45 * body_h), shell, refl
        ),
    ]
    arm_z = body_z + 0.1 * body_h
    motor_h = 0.5 * body_h
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        ang = np.arctan2(sy * my, sx * mx)
        reach = np.hypot(mx, my)
        parts.append(
            raycast.make(
                BOX,
                (sx * mx / 2, sy * my / 2, arm_z),
                (reach / 2, arm_w / 2, 0.12 * body_h),
                shell,
                refl,
                rot=_rot_z(ang),
            )
        )
        parts.append(
            raycast.make(
                CYLINDER,
                (sx * mx, sy * my, arm_z + motor_h / 4),
                (motor_r, motor_r, motor_h / 2),
                shell,
                refl,
            )
        )
    if drone_type.landing_gear:
        for sy in (1, -1):
            parts.append(
                raycast.make(
                    BOX,
                    (0.0, sy * 0.3 * width, -height / 2 + gear_h / 2),
                    (0.3 * length, 0.012 * span, gear_h / 2),
                    shell,
                    refl,
                )
            )
    top = body_z + 0.5 * body_h
    prism_body = np.array([0.0, 0.0, top + _PRISM_RADIUS_M + 0.01])
    parts.append(raycast.make(ELLIPSOID, prism_body, (_PRISM_RADIUS_M,) * 3, (0.5, 0.5, 0.45), 0.9))
    rotor_z = arm_z + motor_h * 0.75 + 0.005
    rotors = [
        raycast.make(
            CYLINDER,
            (sx * mx, sy * my, rotor_z),
            (drone_type.prop_radius_m, drone_type.prop_radius_m, 0.004),
            _ROTOR_ALBEDO,
            0.1,
            coverage=_ROTOR_COVERAGE,
        )
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1))
    ]
    solid = raycast.concat(parts)
    rotor_set = raycast.concat(rotors)
    hull = raycast.concat([solid, rotor_set]).corners()
    radius = float(np.max(np.linalg.norm(hull, axis=1)))
    return DroneModel(drone_type, solid, rotor_set, prism_body, radius, hull)
