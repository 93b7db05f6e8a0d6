"""Physics of the simulator, checked against the camera model, the geometry and the noise model."""

import dataclasses

import cv2
import numpy as np
import pytest

from prinet.data.sim import raycast
from prinet.data.sim.render import CameraSim, ImageConfig
from prinet.data.sim.scene import Scene, SceneConfig
from prinet.data.sim.sensors import DRONE, SCENE, LidarConfig, LidarSim, beam_directions
from prinet.data.sim.simulator import RigConfig, _mid360
from prinet.data.sim.trajectory import Trajectory, TrajectoryConfig
from prinet.data.sim.uav import DRONE_TYPES, build_drone

T0 = 1706255000.0
EMPTY = SceneConfig(
    n_buildings=(0, 0), n_trees=(0, 0), cloud_cover=(0.0, 0.0), sun_elevation_deg=(30.0, 30.0)
)


@pytest.fixture(scope="module")
def rig():
    scene = Scene(EMPTY, np.random.default_rng(0))
    cams = RigConfig(lens_scale=0.25).cameras()
    left = CameraSim(cams["left"], scene, ImageConfig(), np.random.default_rng(1))
    right = CameraSim(cams["right"], scene, ImageConfig(), np.random.default_rng(2))
    return scene, left, right


def _rectified_darkening(cam, drone, pos, rot):
    """How much darker each rectified pixel is with the drone than without (noise-free radiance)."""
    mx, my = cam.cam.rectify_maps(cam.calib.rectified, cam.calib.rect_from_cam)
    with_drone = cv2.remap(cam.radiance(drone, pos, rot), mx, my, cv2.INTER_LINEAR)
    without = cv2.remap(cam.radiance(None), mx, my, cv2.INTER_LINEAR)
    return np.clip((without - with_drone).mean(axis=2) / np.maximum(without.mean(axis=2), 1e-6), 0, None)


@pytest.mark.parametrize(
    "name, pos, yaw",
    [
        ("m300", (1.0, 0.5, 5.0), 0.3),
        ("mavic3", (-3.0, 2.0, 9.0), 2.0),
        ("phantom4", (6.0, -4.0, 12.0), -1.0),
    ],
)
def test_rendered_drone_lies_inside_its_rectified_box(rig, name, pos, yaw):
    _, left, right = rig
    drone = build_drone(DRONE_TYPES[name])
    traj = Trajectory.hover(pos, yaw, T0, 1.0)
    p, rot = traj.position(T0), traj.attitude(T0)
    for cam in (left, right):
        box = cam.rect_box(drone, p, rot)
        dark = _rectified_darkening(cam, drone, p, rot) > 1e-3
        vs, us = np.nonzero(dark)
        assert us.size > 10
        # Bilinear rectification spreads a partly covered raw pixel over its neighbours: one raw pixel,
        # expressed in rectified pixels at the box (the maps' local scale), plus half a pixel.
        mx, my = cam.cam.rectify_maps(cam.calib.rectified, cam.calib.rect_from_cam)
        cu, cv = int((box[0] + box[2]) / 2), int((box[1] + box[3]) / 2)
        raw_per_rect = min(abs(mx[cv, cu + 1] - mx[cv, cu]), abs(my[cv + 1, cu] - my[cv, cu]))
        tol = 1.0 / raw_per_rect + 0.5
        assert 1.0 <= tol < 2.5
        assert us.min() >= box[0] - tol and us.max() <= box[2] + tol
        assert vs.min() >= box[1] - tol and vs.max() <= box[3] + tol
        # and the box is tight: the drone fills it to within a pixel on every side
        assert us.min() <= box[0] + 1.0 and us.max() >= box[2] - 1.0
        assert vs.min() <= box[1] + 1.0 and vs.max() >= box[3] - 1.0
        # the 3D hull projects inside the box by construction
        hull = drone.hull_points() @ rot.T + p
        uv, ok = cam.calib.rectified.project(
            hull @ cam.calib.rect_from_lidar[:3, :3].T + cam.calib.rect_from_lidar[:3, 3]
        )
        assert ok.all() and np.all(uv >= box[:2] - 1e-9) and np.all(uv <= box[2:] + 1e-9)


def test_no_box_when_out_of_the_rectified_view(rig):
    _, left, _ = rig
    drone = build_drone(DRONE_TYPES["m300"])
    assert left.rect_box(drone, np.array([30.0, 0.0, 5.0]), np.eye(3)) is None  # 80 deg off axis, beyond 60
    assert left.rect_box(drone, np.array([0.0, 0.0, -5.0]), np.eye(3)) is None  # below the camera


def test_disparity_and_apparent_size_follow_range(rig):
    _, left, right = rig
    drone = build_drone(DRONE_TYPES["phantom4"])
    f = left.calib.rectified.fx
    areas = []
    for z in (4.0, 8.0, 16.0):
        pos = np.array([1.0, 0.5, z])
        cents = []
        for cam in (left, right):
            dark = _rectified_darkening(cam, drone, pos, np.eye(3))
            vv, uu = np.mgrid[0 : dark.shape[0], 0 : dark.shape[1]]
            cents.append(((dark * uu).sum() / dark.sum(), (dark * vv).sum() / dark.sum()))
            depth = (cam.calib.rect_from_lidar @ np.r_[pos, 1.0])[2]
            if cam is left:
                areas.append(dark.sum() * depth**2)
        disparity = cents[0][0] - cents[1][0]
        assert disparity == pytest.approx(f * 0.178 / depth, rel=0.1)  # d = f B / Z
        assert cents[0][1] == pytest.approx(cents[1][1], abs=0.3)  # same row: rectified, parallel cameras
    areas = np.array(areas)
    assert np.all(np.abs(areas / areas.mean() - 1) < 0.1)  # area ~ 1 / Z^2


def test_stereo_rays_triangulate_to_the_drone(rig):
    """Raw fisheye centroids, unprojected through MeiCamera and intersected, give back the drone's range."""
    _, left, right = rig
    drone = build_drone(DRONE_TYPES["avata"])  # small: its silhouette centroid is its centre's projection
    pos = np.array([0.8, -0.6, 8.0])
    rays = []
    for cam in (left, right):
        (u0, u1, v0, v1), alpha, _ = cam.drone_layer(drone, pos, np.eye(3))
        vv, uu = np.mgrid[v0:v1, u0:u1]
        c = np.array([(alpha * uu).sum(), (alpha * vv).sum()]) / alpha.sum()
        ray, ok = cam.cam.unproject(c[None])
        assert ok[0]
        rays.append((cam.centre, ray[0] @ cam.rot_lidar_from_cam.T))
    (o1, d1), (o2, d2) = rays
    a, b, c, d, e = d1 @ d1, d1 @ d2, d2 @ d2, d1 @ (o1 - o2), d2 @ (o1 - o2)
    s, t = (b * e - c * d) / (a * c - b * b), (a * e - b * d) / (a * c - b * b)
    est = (o1 + s * d1 + o2 + t * d2) / 2
    assert np.linalg.norm(est - left.centre) == pytest.approx(np.linalg.norm(pos - left.centre), rel=0.05)


@pytest.mark.parametrize("motion", ["hover", "moving"])
def test_lidar_drone_hits_lie_on_its_surface(motion):
    scene = Scene(EMPTY, np.random.default_rng(0))
    drone = build_drone(DRONE_TYPES["m300"])
    if motion == "hover":
        traj = Trajectory.hover([1.0, 0.5, 10.0], 0.3, T0, 2.0)
    else:
        traj = Trajectory.linear([-2.0, 0.5, 10.0], [8.0, 0.0, 0.0], 0.0, T0, 2.0)
    sim = LidarSim(LidarConfig(), scene)
    rng = np.random.default_rng(0)
    parts = raycast.concat([drone.solid, drone.rotors])
    d_beam, d_mid = [], []
    for k in range(3):
        scan = sim.scan(k, T0 + 0.1 * k, drone, traj, rng)
        assert scan.points.shape == (24000, 3)
        m = scan.kind == DRONE
        pts, t = scan.points[m], scan.t[m]
        rot, pos = traj.attitude(t), traj.position(t)
        d_beam.append(raycast.signed_distance(parts, np.einsum("mji,mj->mi", rot, pts - pos)))
        rot_m, pos_m = traj.attitude(T0 + 0.1 * k + 0.05), traj.position(T0 + 0.1 * k + 0.05)
        d_mid.append(raycast.signed_distance(parts, (pts - pos_m) @ rot_m))
    d_beam, d_mid = np.concatenate(d_beam), np.concatenate(d_mid)
    assert d_beam.size > 300
    assert np.abs(d_beam).max() < 5 * 0.02  # on the surface within the 2 cm range noise
    assert np.abs(np.median(d_beam)) < 0.01
    if motion == "moving":  # 8 m/s over a 0.1 s frame: the pose at each beam's own time matters
        assert np.abs(d_mid).max() > 0.2


def test_lidar_range_noise_and_point_counts():
    scene = Scene(dataclasses.replace(EMPTY, parapet_height_m=0.0), np.random.default_rng(0))  # bare roof
    sim = LidarSim(_mid360(), scene)
    scan = sim.scan(0, T0, None, None, np.random.default_rng(1))
    assert scan.points.shape == (sim.pattern.points_per_frame, 3) == (20000, 3)
    assert np.all(scan.points[scan.kind == 0] == 0)  # no return: zero row
    g = (scan.kind == SCENE) & (np.abs(scan.points[:, 2] - scene.ground_z) < 0.2)
    rays = scan.points[g] - sim.origin
    r = np.linalg.norm(rays, axis=1)
    exact = (scene.ground_z - sim.origin[2]) / (rays[:, 2] / r)
    assert g.sum() > 1500
    assert np.std(r - exact) == pytest.approx(0.02, rel=0.1) and abs(np.mean(r - exact)) < 0.003
    dirs = beam_directions(sim.cfg, sim.pattern, 0)  # beams that must see the ground or the parapet (close)
    down = dirs[:, 2] < -0.05
    assert (scan.kind[down] == SCENE).mean() > 0.95  # 1% dropout at 11-30 m
    avia = LidarSim(LidarConfig(), scene).scan(0, T0, None, None, np.random.default_rng(1))
    assert avia.points.shape == (24000, 3) and np.all(avia.points == 0)  # looking at an empty sky


def test_lidar_returns_fall_off_with_range():
    scene = Scene(EMPTY, np.random.default_rng(0))
    drone = build_drone(DRONE_TYPES["m300"])
    sim = LidarSim(LidarConfig(), scene)
    rng = np.random.default_rng(2)
    fractions = []
    for z in (10.0, 60.0, 120.0):
        traj = Trajectory.hover([0.5, 0.5, z], 0.3, T0, 5.0)
        returned = geometric = 0
        for k in range(10):
            scan = sim.scan(k, T0 + 0.1 * k, drone, traj, rng)
            dirs = beam_directions(sim.cfg, sim.pattern, k)
            rot, pos = traj.attitude(T0), traj.position(T0)
            _, part = raycast.intersect_single_origin(drone.solid, rot.T @ (sim.origin - pos), dirs @ rot)
            solid_hit = part >= 0
            returned += ((scan.kind == DRONE) & solid_hit & (scan.part < len(drone.solid))).sum()
            geometric += solid_hit.sum()
        fractions.append(returned / geometric)
    assert fractions[0] > 0.8 and fractions[0] > fractions[1] > fractions[2]


def test_drone_sizes_and_prism_match_mmaud():
    for name in ("mavic3", "m30", "m300", "phantom4"):
        t = DRONE_TYPES[name]
        drone = build_drone(t)
        pts = drone.solid.corners(64)
        ext = pts.max(axis=0) - pts.min(axis=0)
        np.testing.assert_allclose(ext[:2], t.size_m[:2], rtol=0.01)  # propellers excluded, as published
        assert ext[2] == pytest.approx(t.size_m[2] + 0.06, abs=0.01)  # plus the 6 cm prism on top
        assert drone.prism_body[2] > pts[:, 2].max() - 0.06  # the GT point sits on top, not at the centre
    ids = sorted(DRONE_TYPES[n].class_id for n in ("mavic3", "m30", "m300", "phantom4"))
    assert ids == [0, 1, 2, 3]


def test_trajectories_stay_in_range_and_fly_at_realistic_speeds():
    cfg = TrajectoryConfig(range_m=(5.0, 60.0), speed_mps=(1.0, 8.0), max_zenith_deg=40.0)
    t = T0 + np.arange(0, 60, 0.05)
    for seed in range(3):
        traj = Trajectory.generate(cfg, T0, 60.0, np.random.default_rng(seed))
        pos = traj.position(t)
        r = np.linalg.norm(pos, axis=1)
        zen = np.degrees(np.arccos(pos[:, 2] / r))
        speed = np.linalg.norm(traj.velocity(t), axis=1)
        acc = np.linalg.norm(traj.acceleration(t), axis=1)
        assert r.min() > 4.0 and r.max() < 62.0 and np.percentile(zen, 95) < 42.0
        assert speed.max() < 8.5 and np.median(speed) > 0.5 and acc.max() < 10.0
        rot = traj.attitude(t)
        np.testing.assert_allclose(
            np.einsum("nij,nkj->nik", rot, rot), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9
        )
        thrust = traj.acceleration(t) + [0, 0, 9.81]
        np.testing.assert_allclose(
            rot[:, :, 2], thrust / np.linalg.norm(thrust, axis=1, keepdims=True), atol=1e-9
        )
