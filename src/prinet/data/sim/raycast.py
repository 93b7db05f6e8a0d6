"""Vectorised ray casting against a few solid primitives: oriented boxes, ellipsoids and capped z-cylinders.

Both the camera renderer (rays of pixels) and the LiDAR simulator (beam directions) use it, for the static
scene (buildings, trees) and the drone (body, arms, motors, rotor discs, prism). A :class:`Primitives` set
lives in one parent frame; each primitive has its own centre and rotation ``parent_from_part``. Rays are
culled against each primitive's bounding sphere before the exact test, so a small drone in a 24 000-beam
scan costs only the beams that pass near it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOX, ELLIPSOID, CYLINDER = 0, 1, 2
_EPS = 1e-9


@dataclass(frozen=True)
class Primitives:
    """P solids in one frame, as arrays.

    ``size``: box half extents, ellipsoid radii, or cylinder (radius, radius, half height) about its z.
    ``albedo`` (linear RGB), ``reflectivity`` (LiDAR, 0..1) and ``coverage`` (fraction of a ray that a
    part blocks: < 1 for spinning rotor discs) describe the surface.

    Shapes: kind (P,) int, center (P, 3), rot (P, 3, 3) parent_from_part, size (P, 3), albedo (P, 3),
    reflectivity (P,), coverage (P,).
    """

    kind: np.ndarray
    center: np.ndarray
    rot: np.ndarray
    size: np.ndarray
    albedo: np.ndarray
    reflectivity: np.ndarray
    coverage: np.ndarray

    def __len__(self) -> int:
        return int(self.kind.size)

    @property
    def bound_radius(self) -> np.ndarray:
        """Radius of a sphere about each centre containing the primitive. Shapes: (P,)."""
        r = np.linalg.norm(self.size, axis=1)
        r_ell = self.size.max(axis=1)
        r_cyl = np.hypot(self.size[:, 0], self.size[:, 2])
        return np.where(self.kind == ELLIPSOID, r_ell, np.where(self.kind == CYLINDER, r_cyl, r))

    def corners(self, n_round: int = 16) -> np.ndarray:
        """Points whose convex hull contains every primitive (box corners; circumscribed polygons of round
        parts), for tight image boxes. Shapes: -> (K, 3) in the parent frame."""
        out = []
        ang = 2 * np.pi * np.arange(n_round) / n_round
        grow = 1.0 / np.cos(np.pi / n_round)  # the polygon circumscribes the circle
        ring = np.stack([np.cos(ang) * grow, np.sin(ang) * grow], axis=1)  # (n, 2)
        for k, c, rot, s in zip(self.kind, self.center, self.rot, self.size):
            if k == BOX:
                local = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T * s
            elif k == CYLINDER:
                local = np.concatenate([np.c_[ring * s[0], np.full(n_round, z)] for z in (-s[2], s[2])])
            else:  # ellipsoid: circumscribed prism of a polygon in xy over [-rz, rz]
                local = np.concatenate([np.c_[ring * s[:2], np.full(n_round, z)] for z in (-s[2], s[2])])
            out.append(local @ rot.T + c)
        return np.concatenate(out) if out else np.zeros((0, 3))


def concat(parts: list[Primitives]) -> Primitives:
    """One set holding all the primitives of ``parts`` (same parent frame)."""
    fields = ("kind", "center", "rot", "size", "albedo", "reflectivity", "coverage")
    return Primitives(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in fields})


def make(kind: int, center, size, albedo, reflectivity: float, coverage: float = 1.0, rot=None) -> Primitives:
    """A set of one primitive (``rot`` defaults to identity)."""
    return Primitives(
        kind=np.array([kind]),
        center=np.asarray(center, np.float64).reshape(1, 3),
        rot=(np.eye(3) if rot is None else np.asarray(rot, np.float64)).reshape(1, 3, 3),
        size=np.asarray(size, np.float64).reshape(1, 3),
        albedo=np.asarray(albedo, np.float64).reshape(1, 3),
        reflectivity=np.array([float(reflectivity)]),
        coverage=np.array([float(coverage)]),
    )


# The kernels work on any leading shape: o, d (..., 3) in the part frame, sizes broadcastable to them.
# Reductions over the 3 coordinates are written out: numpy's reduce over a length-3 last axis is slow.
def _hit_box(o: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = np.where(d == 0.0, 1e-300, d)  # a ray parallel to a slab: +-huge bounds give the right in/out answer
    inv = 1.0 / d
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    lo = np.minimum(t1, t2)
    hi = np.maximum(t1, t2)
    t_near = np.maximum(np.maximum(lo[..., 0], lo[..., 1]), lo[..., 2])
    t_far = np.minimum(np.minimum(hi[..., 0], hi[..., 1]), hi[..., 2])
    return np.where((t_far >= t_near) & (t_near > _EPS), t_near, np.inf)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _hit_ellipsoid(o: np.ndarray, d: np.ndarray, r: np.ndarray) -> np.ndarray:
    o_s, d_s = o / r, d / r
    a = _dot(d_s, d_s)
    b = _dot(o_s, d_s)
    c = _dot(o_s, o_s) - 1.0
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a, 1e-300)
    return np.where((disc >= 0) & (t > _EPS), t, np.inf)


def _hit_cylinder(o: np.ndarray, d: np.ndarray, r, hz) -> np.ndarray:
    ox, oy, oz = o[..., 0], o[..., 1], o[..., 2]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        side_in = np.where(a > _EPS, (-b - sq) / a, np.where(c <= 0, -np.inf, np.inf))
        side_out = np.where(a > _EPS, (-b + sq) / a, np.where(c <= 0, np.inf, -np.inf))
        z1 = (-hz - oz) / dz
        z2 = (hz - oz) / dz
    flat = np.abs(dz) < _EPS
    inside_z = np.abs(oz) <= hz
    z_in = np.where(flat, np.where(inside_z, -np.inf, np.inf), np.minimum(z1, z2))
    z_out = np.where(flat, np.where(inside_z, np.inf, -np.inf), np.maximum(z1, z2))
    t_near = np.maximum(side_in, z_in)
    t_far = np.minimum(side_out, z_out)
    ok = (disc >= 0) & (t_far >= t_near) & (t_near > _EPS)
    return np.where(ok, t_near, np.inf)


def intersect(
    prims: Primitives, origins: np.ndarray, dirs: np.ndarray, t_max: np.ndarray | float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of each ray: distance and primitive index (-1 and inf for a miss).

    ``origins`` may be one point (3,) or one per ray; ``dirs`` must be unit vectors. Hits beyond ``t_max``
    are ignored. Rays are culled by each primitive's bounding sphere first.

    Shapes: origins (3,) or (N, 3), dirs (N, 3) -> t (N,) float64, part (N,) int64.
    """
    dirs = np.asarray(dirs, np.float64)
    n = dirs.shape[0]
    t_best = np.broadcast_to(np.asarray(t_max, np.float64), (n,)).copy()
    if n == 0 or len(prims) == 0:
        return np.full(n, np.inf), np.full(n, -1, np.int64)
    origins = np.asarray(origins, np.float64)
    w = prims.center[None, :, :] - (
        origins[None, None, :] if origins.ndim == 1 else origins[:, None, :]
    )  # (N|1, P, 3)
    along = np.einsum("npi,ni->np", np.broadcast_to(w, (n, *w.shape[1:])), dirs)  # (N, P)
    perp2 = (w * w).sum(axis=2) - along * along
    radius = prims.bound_radius
    ray, prim = np.nonzero((perp2 <= radius**2) & (along > -radius))
    part = _hit_pairs(prims, ray, prim, origins, dirs, t_best)
    return np.where(part >= 0, t_best, np.inf), part


def intersect_dense(
    prims: Primitives, origins: np.ndarray, dirs: np.ndarray, t_max: np.ndarray | float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`intersect` testing every ray against every primitive at once (no culling, no Python loop
    over parts): fastest for few rays and few parts, such as the drone's pixels or the beams near it.

    Shapes: origins (3,) or (N, 3), dirs (N, 3) -> t (N,), part (N,).
    """
    dirs = np.asarray(dirs, np.float64)
    n, n_parts = dirs.shape[0], len(prims)
    if n == 0 or n_parts == 0:
        return np.full(n, np.inf), np.full(n, -1, np.int64)
    origins = np.broadcast_to(np.asarray(origins, np.float64), (n, 3))
    o_l = np.matmul(
        origins[None, :, :] - prims.center[:, None, :], prims.rot
    )  # (P, N, 3): (o - c) R per part
    d_l = np.matmul(dirs[None], prims.rot)  # (P, N, 3)
    t = np.full((n_parts, n), np.inf)
    for kind in (BOX, ELLIPSOID, CYLINDER):
        sel = np.flatnonzero(prims.kind == kind)
        if sel.size == 0:
            continue
        size = prims.size[sel][:, None, :]  # (P_k, 1, 3)
        if kind == BOX:
            t[sel] = _hit_box(o_l[sel], d_l[sel], size)
        elif kind == ELLIPSOID:
            t[sel] = _hit_ellipsoid(o_l[sel], d_l[sel], size)
        else:
            t[sel] = _hit_cylinder(o_l[sel], d_l[sel], size[..., 0], size[..., 2])
    part = np.argmin(t, axis=0)
    t_best = t[part, np.arange(n)]
    hit = t_best < np.broadcast_to(np.asarray(t_max, np.float64), (n,))
    return np.where(hit, t_best, np.inf), np.where(hit, part, -1)


class SensorCulling:
    """Azimuth/elevation windows of each primitive as seen from one fixed point (a sensor or a camera).

    Computed once from a dense sampling of each primitive's bounding box, padded by the sampling's angular
    spacing, so the windows are conservative: a ray outside a window cannot hit that primitive. Rays are
    then filtered by elevation, then azimuth, and each primitive tests only the rays in its window, which
    makes a static scene cheap for 20 000-beam frames. A primitive containing the point, or spanning the vertical
    through it, tests all rays (or all azimuths).
    """

    _GRID = 12

    def __init__(self, prims: Primitives, origin: np.ndarray):
        self.origin = np.asarray(origin, np.float64)
        g = np.linspace(-1.0, 1.0, self._GRID)
        a, b = np.meshgrid(g, g)
        a, b = a.ravel(), b.ravel()
        one = np.ones_like(a)
        faces = np.concatenate(
            [np.c_[s * one, a, b] for s in (-1, 1)]
            + [np.c_[a, s * one, b] for s in (-1, 1)]
            + [np.c_[a, b, s * one] for s in (-1, 1)]
        )
        n = len(prims)
        self.all_rays = np.zeros(n, bool)
        self.az_centre = np.zeros(n)
        self.az_lo = np.full(n, -np.pi)
        self.az_hi = np.full(n, np.pi)
        self.el_lo = np.full(n, -np.pi / 2)
        self.el_hi = np.full(n, np.pi / 2)
        for p in range(n):
            half = prims.size[p]
            o_l = (self.origin - prims.center[p]) @ prims.rot[p]
            if np.all(np.abs(o_l) <= half * 1.01 + 1e-6):
                self.all_rays[p] = True
                continue
            pts = (faces * half) @ prims.rot[p].T + prims.center[p] - self.origin  # (K, 3)
            dist = np.linalg.norm(pts, axis=1)
            spacing = 2.0 * half.max() / (self._GRID - 1)
            pad = spacing / max(dist.min(), 1e-6) + np.radians(0.2)
            el = np.arcsin(np.clip(pts[:, 2] / dist, -1, 1))
            self.el_lo[p] = max(el.min() - pad, -np.pi / 2)
            self.el_hi[p] = min(el.max() + pad, np.pi / 2)
            up = np.array([0.0, 0.0, 1.0]) @ prims.rot[p]
            vertical = np.isfinite(_hit_box(o_l[None], up[None], half)[0]) or np.isfinite(
                _hit_box(o_l[None], -up[None], half)[0]
            )
            horiz = np.hypot(pts[:, 0], pts[:, 1])
            if vertical or horiz.min() < 1e-6:
                continue  # all azimuths
            az = np.arctan2(pts[:, 1], pts[:, 0])
            centre = np.arctan2(prims.center[p][1] - self.origin[1], prims.center[p][0] - self.origin[0])
            rel = np.angle(np.exp(1j * (az - centre)))
            pad_az = spacing / horiz.min() + np.radians(0.2)
            self.az_centre[p] = centre
            self.az_lo[p] = rel.min() - pad_az
            self.az_hi[p] = rel.max() + pad_az

    def candidates(self, dirs: np.ndarray) -> list[np.ndarray]:
        """Indices of the rays that may hit each primitive. Shapes: dirs (N, 3) -> P arrays of indices."""
        el = np.arcsin(np.clip(dirs[:, 2], -1.0, 1.0))
        az = None
        out = []
        everything = np.arange(len(dirs))
        for p in range(len(self.all_rays)):
            if self.all_rays[p]:
                out.append(everything)
                continue
            idx = np.flatnonzero((el >= self.el_lo[p]) & (el <= self.el_hi[p]))  # elevation first: cheap
            width = self.az_hi[p] - self.az_lo[p]
            if idx.size and width < 2 * np.pi - 1e-9:
                if az is None:
                    az = np.arctan2(dirs[:, 1], dirs[:, 0])
                rel = np.mod(az[idx] - (self.az_centre[p] + self.az_lo[p]), 2 * np.pi)
                idx = idx[rel <= width]
            out.append(idx)
        return out


def _hit_pairs(
    prims: Primitives,
    ray: np.ndarray,
    prim: np.ndarray,
    origins: np.ndarray,
    dirs: np.ndarray,
    t_best: np.ndarray,
) -> np.ndarray:
    """Test the (ray, primitive) pairs in one kernel call per primitive kind; keep the nearest hit per ray
    in ``t_best`` (updated in place) and return each ray's part (-1: none nearer than ``t_best`` was).

    Shapes: ray, prim (M,) pair indices, origins (3,) or (N, 3), dirs (N, 3), t_best (N,) -> part (N,)."""
    part = np.full(len(dirs), -1, np.int64)
    if ray.size == 0:
        return part
    rot = prims.rot[prim]  # (M, 3, 3)
    rel = (origins - prims.center[prim]) if origins.ndim == 1 else (origins[ray] - prims.center[prim])
    o_l = np.einsum("mi,mij->mj", rel, rot)  # (M, 3): (o - c) R
    d_l = np.einsum("mi,mij->mj", dirs[ray], rot)  # (M, 3)
    size = prims.size[prim]
    kind = prims.kind[prim]
    t = np.full(ray.size, np.inf)
    for k, kernel in ((BOX, _hit_box), (ELLIPSOID, _hit_ellipsoid)):
        sel = np.flatnonzero(kind == k)
        if sel.size:
            t[sel] = kernel(o_l[sel], d_l[sel], size[sel])
    sel = np.flatnonzero(kind == CYLINDER)
    if sel.size:
        t[sel] = _hit_cylinder(o_l[sel], d_l[sel], size[sel, 0], size[sel, 2])
    hit = np.flatnonzero(t < t_best[ray])
    if hit.size:
        np.minimum.at(t_best, ray[hit], t[hit])
        won = hit[t[hit] == t_best[ray[hit]]]  # the nearest pair of each ray (ties: the last part wins)
        part[ray[won]] = prim[won]
    return part


def intersect_single_origin(
    prims: Primitives,
    origin: np.ndarray,
    dirs: np.ndarray,
    t_max: np.ndarray | float = np.inf,
    culling: SensorCulling | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`intersect` for rays from one point (a sensor), culled by ``culling`` when given (it must have
    been built for this ``origin``), else by bounding spheres.

    Shapes: origin (3,), dirs (N, 3) -> t (N,), part (N,).
    """
    dirs = np.asarray(dirs, np.float64)
    n = dirs.shape[0]
    t_best = np.broadcast_to(np.asarray(t_max, np.float64), (n,)).copy()
    if n == 0 or len(prims) == 0:
        return np.full(n, np.inf), np.full(n, -1, np.int64)
    origin = np.asarray(origin, np.float64)
    if culling is not None:
        cands = culling.candidates(dirs)
        ray = np.concatenate(cands)
        prim = np.repeat(np.arange(len(prims)), [len(c) for c in cands])
    else:
        w = prims.center - origin  # (P, 3)
        radius = prims.bound_radius
        along = dirs @ w.T  # (N, P)
        perp2 = (w * w).sum(axis=1) - along * along
        ray, prim = np.nonzero((perp2 <= radius**2) & (along > -radius))
    part = _hit_pairs(prims, ray, prim, origin, dirs, t_best)
    return np.where(part >= 0, t_best, np.inf), part


def normals(prims: Primitives, part: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Outward unit normals at surface points ``pts`` of primitives ``part`` (parent frame).

    Shapes: part (M,), pts (M, 3) -> (M, 3).
    """
    out = np.zeros_like(pts)
    for p in np.unique(part):
        sel = np.flatnonzero(part == p)
        rot, size, k = prims.rot[p], prims.size[p], prims.kind[p]
        q = (pts[sel] - prims.center[p]) @ rot  # (M, 3) part frame
        if k == BOX:
            axis = np.argmax(np.abs(q) / size, axis=1)
            n_l = np.zeros_like(q)
            n_l[np.arange(len(q)), axis] = np.sign(q[np.arange(len(q)), axis])
        elif k == ELLIPSOID:
            n_l = q / size**2
        else:
            cap = np.abs(q[:, 2]) >= size[2] * (1 - 1e-6)
            n_l = np.where(
                cap[:, None],
                np.c_[np.zeros((len(q), 2)), np.sign(q[:, 2])],
                np.c_[q[:, :2], np.zeros(len(q))],
            )
        n_l /= np.maximum(np.linalg.norm(n_l, axis=1, keepdims=True), 1e-12)
        out[sel] = n_l @ rot.T
    return out


def signed_distance(prims: Primitives, pts: np.ndarray) -> np.ndarray:
    """Signed distance (m; negative inside) from points to the union of the primitives.

    Exact for boxes and cylinders; for ellipsoids a first-order estimate (exact on the surface, used only to
    check that points lie on it). Shapes: pts (M, 3) -> (M,).
    """
    best = np.full(len(pts), np.inf)
    for p in range(len(prims)):
        q = (pts - prims.center[p]) @ prims.rot[p]
        s, k = prims.size[p], prims.kind[p]
        if k == BOX:
            e = np.abs(q) - s
            d = np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)
        elif k == CYLINDER:
            e = np.c_[np.hypot(q[:, 0], q[:, 1]) - s[0], np.abs(q[:, 2]) - s[2]]
            d = np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)
        else:
            k0 = np.linalg.norm(q / s, axis=1)
            k1 = np.linalg.norm(q / s**2, axis=1)
            d = np.where(k1 > 0, k0 * (k0 - 1.0) / np.maximum(k1, 1e-12), -s.min())
        best = np.minimum(best, d)
    return best
