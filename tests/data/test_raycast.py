import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from prinet.data.sim import raycast
from prinet.data.sim.raycast import BOX, CYLINDER, ELLIPSOID
from tests.data.reference_raycast import first_hit


def _random_scene(rng):
    parts = []
    for _ in range(rng.integers(2, 7)):
        kind = int(rng.choice([BOX, ELLIPSOID, CYLINDER]))
        axis = rng.normal(size=3)
        angle = rng.uniform(0, np.pi)
        k = np.array(
            [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]
        ) / np.linalg.norm(axis)
        rot = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k  # Rodrigues
        size = rng.uniform(0.2, 2.0, 3)
        if kind == CYLINDER:
            size[1] = size[0]
        parts.append(raycast.make(kind, rng.uniform(-6, 6, 3), size, (0.5, 0.5, 0.5), 0.5, rot=rot))
    return raycast.concat(parts)


@settings(max_examples=12)
@given(seed=st.integers(0, 2**31 - 1))
def test_vectorised_ray_casting_matches_marching_loop(seed):
    rng = np.random.default_rng(seed)
    prims = _random_scene(rng)
    origin = rng.uniform(-12, 12, 3)
    targets = prims.center[rng.integers(0, len(prims), 24)] + rng.normal(0, 1.0, (24, 3))
    dirs = np.concatenate([targets - origin, rng.normal(size=(8, 3))])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    culling = raycast.SensorCulling(prims, origin)
    results = [
        raycast.intersect(prims, origin, dirs),
        raycast.intersect(prims, np.broadcast_to(origin, dirs.shape), dirs),
        raycast.intersect_dense(prims, origin, dirs),
        raycast.intersect_single_origin(prims, origin, dirs),
        raycast.intersect_single_origin(prims, origin, dirs, culling=culling),
    ]
    n_hits = 0
    for i, d in enumerate(dirs):
        t_ref, p_ref = first_hit(prims, origin, d)
        for t, part in results:
            if np.isfinite(t_ref) and np.isfinite(t[i]):
                assert abs(t[i] - t_ref) < 3e-3 and part[i] == p_ref
            elif np.isfinite(t_ref) != np.isfinite(t[i]):  # only a grazing ray may differ (marching step)
                t_any = t_ref if np.isfinite(t_ref) else t[i]
                p_any = p_ref if np.isfinite(t_ref) else part[i]
                sd = raycast.signed_distance(_one(prims, p_any), (origin + t_any * d)[None])
                assert abs(sd[0]) < 1e-2
        n_hits += np.isfinite(t_ref)
    assert n_hits >= 4  # the test exercises hits, not only misses


def _one(prims, p):
    return raycast.Primitives(**{k: v[p : p + 1] for k, v in vars(prims).items()})


def test_t_max_and_normals_and_signed_distance():
    box = raycast.make(BOX, (0, 0, 5), (1, 2, 0.5), (0, 0, 0), 0.5)
    t, part = raycast.intersect(box, np.zeros(3), np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]))
    assert t[0] == 4.5 and part.tolist() == [0, -1]
    t, part = raycast.intersect(box, np.zeros(3), np.array([[0.0, 0.0, 1.0]]), t_max=4.0)
    assert part[0] == -1 and np.isinf(t[0])
    n = raycast.normals(box, np.array([0]), np.array([[0.3, 0.2, 4.5]]))
    np.testing.assert_allclose(n, [[0, 0, -1]])
    cyl = raycast.make(CYLINDER, (0, 0, 0), (1, 1, 0.5), (0, 0, 0), 0.5)
    np.testing.assert_allclose(
        raycast.signed_distance(cyl, np.array([[3.0, 0, 0], [0, 0, 0], [0, 0, 2.0]])), [2.0, -0.5, 1.5]
    )
    # culling windows never hide a hit: a ray straight at every centre hits
    rng = np.random.default_rng(1)
    prims = _random_scene(rng)
    origin = np.array([0.0, 0.0, -20.0])
    dirs = prims.center - origin
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    _, part = raycast.intersect_single_origin(
        prims, origin, dirs, culling=raycast.SensorCulling(prims, origin)
    )
    assert np.all(part >= 0)
