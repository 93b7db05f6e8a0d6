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


def _hit_box(o: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = np.where(d == 0.0, 1e-300, d)  # a ray parallel to a slab: +-huge bounds give the right in/out answer
    inv = 1.0 / d
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    t_near = np.minimum(t1, t2).max(axis=1)
    t_far = np.maximum(t1, t2).min(axis=1)
    return np.where((t_far >= t_near) & (t_near > _EPS), t_near, np.inf)


def _hit_ellipsoid(o: np.ndarray, d: np.ndarray, r: np.ndarray) -> np.ndarray:
    o_s, d_s = o / r, d / r
    a = np.einsum("ij,ij->i", d_s, d_s)
    b = np.einsum("ij,ij->i", o_s, d_s)
    c = np.einsum("ij,ij->i", o_s, o_s) - 1.0
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (t > _EPS), t, np.inf)


def _hit_cylinder(o: np.ndarray, d: np.ndarray, r: float, hz: float) -> np.ndarray:
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        side_in = np.where(a > _EPS, (-b - sq) / a, np.where(c <= 0, -np.inf, np.inf))
        side_out = np.where(a > _EPS, (-b + sq) / a, np.where(c <= 0, np.inf, -np.inf))
        z1 = (-hz - o[:, 2]) / d[:, 2]
        z2 = (hz - o[:, 2]) / d[:, 2]
    flat = np.abs(d[:, 2]) < _EPS
    inside_z = np.abs(o[:, 2]) <= hz
    z_in = np.where(flat, np.where(inside_z, -np.inf, np.inf), np.minimum(z1, z2))
    z_out = np.where(flat, np.where(inside_z, np.inf, -np.inf), np.maximum(z1, z2))
    t_near = np.maximum(side_in, z_in)
    t_far = np.minimum(side_out, z_out)
    ok = (disc >= 0) & (t_far >= t_near) & (t_near > _EPS)
    return np.where(ok, t_near, np.inf)


def _hit_one(prims: Primitives, p: int, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Entry distance along each ray into primitive p (inf: miss). Rays in the parent frame."""
    rot, size = prims.rot[p], prims.size[p]
    o_l = (o - prims.center[p]) @ rot  # (M, 3) part frame
    d_l = d @ rot
    k = prims.kind[p]
    if k == BOX:
        return _hit_box(o_l, d_l, size)
    if k == ELLIPSOID:
        return _hit_ellipsoid(o_l, d_l, size)
    return _hit_cylinder(o_l, d_l, size[0], size[2])


def intersect(
    prims: Primitives, origins: np.ndarray, dirs: np.ndarray, t_max: np.ndarray | float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of each ray: distance and primitive index (-1 and inf for a miss).

    ``origins`` may be one point (3,) or one per ray; ``dirs`` must be unit vectors. Hits beyond ``t_max``
    are ignored.

    Shapes: origins (3,) or (N, 3), dirs (N, 3) -> t (N,) float64, part (N,) int64.
    """
    dirs = np.asarray(dirs, np.float64)
    n = dirs.shape[0]
    origins = np.broadcast_to(np.asarray(origins, np.float64), (n, 3))
    t_best = np.broadcast_to(np.asarray(t_max, np.float64), (n,)).copy()
    part = np.full(n, -1, np.int64)
    if n == 0 or len(prims) == 0:
        return np.where(part >= 0, t_best, np.inf), part
    radius = prims.bound_radius
    for p in range(len(prims)):
        w = prims.center[p] - origins  # (N, 3)
        along = np.einsum("ij,ij->i", w, dirs)
        perp2 = np.einsum("ij,ij->i", w, w) - along * along
        cand = np.flatnonzero((perp2 <= radius[p] ** 2) & (along > -radius[p]) & (along - radius[p] < t_best))
        if cand.size == 0:
            continue
        t = _hit_one(prims, p, origins[cand], dirs[cand])
        better = t < t_best[cand]
        t_best[cand[better]] = t[better]
        part[cand[better]] = p
    return np.where(part >= 0, t_best, np.inf), part


class SensorCulling:
    """Azimuth/elevation windows of each primitive as seen from one fixed point (a sensor or a camera).

    Computed once from a dense sampling of each primitive's bounding box, padded by the sampling's angular
    spacing, so the windows are conservative: a ray outside a window cannot hit that primitive. Rays are
    then sorted by azimuth once per batch and each primitive tests only the rays in its window, which makes
    a static scene cheap for 20 000-beam frames. A primitive containing the point, or spanning the vertical
    through it, tests all rays (or all azimuths).
    """

    _GRID = 12

    def __init__(self, prims: Primitives, origin: np.ndarray):
        self.origin = np.asarray(origin, np.float64)
        g = np.linspace(-1.0, 1.0, self._GRID)
        a, b = np.meshgrid(g, g)
        a, b = a.ravel(), b.ravel()
        one = np.ones_like(a)
        faces = np.concatenate([np.c_[s * one, a, b] for s in (-1, 1)] + [np.c_[a, s * one, b] for s in (-1, 1)]
                               + [np.c_[a, b, s * one] for s in (-1, 1)])  # fmt: skip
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
        az = np.arctan2(dirs[:, 1], dirs[:, 0])
        el = np.arcsin(np.clip(dirs[:, 2], -1.0, 1.0))
        order = np.argsort(az, kind="stable")
        az_sorted = az[order]
        out = []
        everything = np.arange(len(dirs))
        for p in range(len(self.all_rays)):
            if self.all_rays[p]:
                out.append(everything)
                continue
            lo, hi = self.az_centre[p] + self.az_lo[p], self.az_centre[p] + self.az_hi[p]
            if hi - lo >= 2 * np.pi - 1e-9:
                idx = everything
            else:
                lo = np.angle(np.exp(1j * lo))  # wrap into (-pi, pi]
                hi = lo + (self.az_hi[p] - self.az_lo[p])
                if hi <= np.pi:
                    idx = order[np.searchsorted(az_sorted, lo) : np.searchsorted(az_sorted, hi, side="right")]
                else:
                    idx = np.concatenate([order[np.searchsorted(az_sorted, lo) :],
                                          order[: np.searchsorted(az_sorted, hi - 2 * np.pi, side="right")]])  # fmt: skip
            e = el[idx]
            out.append(idx[(e >= self.el_lo[p]) & (e <= self.el_hi[p])])
        return out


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
    part = np.full(n, -1, np.int64)
    if n == 0 or len(prims) == 0:
        return np.full(n, np.inf), part
    origin = np.asarray(origin, np.float64)
    if culling is not None:
        cands = culling.candidates(dirs)
    else:
        w = prims.center - origin  # (P, 3)
        radius = prims.bound_radius
        along = dirs @ w.T  # (N, P)
        perp2 = (w * w).sum(axis=1) - along * along
        near = (perp2 <= radius**2) & (along > -radius)
        cands = [np.flatnonzero(near[:, p]) for p in range(len(prims))]
    for p, cand in enumerate(cands):
        if cand.size == 0:
            continue
        t = _hit_one(prims, p, np.broadcast_to(origin, (cand.size, 3)), dirs[cand])
        better = t < t_best[cand]
        t_best[cand[better]] = t[better]
        part[cand[better]] = p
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
