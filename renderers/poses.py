"""Board poses that together cover a rig's whole field of view.

Caron's survey concludes that calibration needs primitives out to the edge of
the image, so views are stratified over the valid image region: view ``k``
aims at a pixel whose normalised radius (from the valid region's centroid) is
drawn in the ``k``-th of ``N`` equal-area rings, at a golden-angle azimuth,
so that the outermost ring (the periphery) is always sampled (for a region
with a hole in the middle, rings of the annulus around it, and the aim
pulled towards the annulus's middle); the aim is
pulled inwards, step by step, only as far as the board needs to fit. The board is
placed along that pixel's ray at a distance where it subtends
``angular_size_deg``, facing back to the rig with a random tilt and in-plane
rotation. A pose is kept only when the whole printed board (corners and
border) is seen inside the image with a margin, from the front, with corners
far enough apart for a detector (circle grids: the gaps between dots, too;
see ``spacing_factor`` in :mod:`omnibench.renderers.targets`); otherwise it is redrawn. A target with
several faces (the corner cube) faces the rig along its ``view_axis`` and
must show every face from the front.

Partial views (``partial_share`` > 0, issue 16): that share of the views
(rounded; the outermost rings, so their place in the dataset follows the
seed's ring order) is aimed at the edge of the valid region (the image's or
the mirror's rim; in a region with a hole, every other one at the hole's
edge: the camera body seen in the mirror) and pushed outwards along it, so
that the board straddles the edge. Such a pose needs no margin and no
wholly visible board: it is kept when the board is seen from the front, at
least ``min_visible_fraction`` of its points (and ``min_visible_points``)
are seen, the seen neighbours are as far apart as for a full view, and at
least one point is hidden (else it is an ordinary view), and the seen points
are not all on one line. After ``attempts``
failed draws the view is drawn as an ordinary one. ``PoseSampler.partial``
says, per returned pose, whether it is partial. With ``partial_share`` 0
the draws and the poses are those of the sampler without partial views, and
:func:`pose_identity` drops the partial fields from the recorded table, so
datasets and their cache keys stay as they were.
"""

from __future__ import annotations

import math

import numpy as np

from omnibench.conventions import make_T, normalize, transform_points
from omnibench.errors import ConfigError
from omnibench.spec import Field, fill_spec

POSE_FIELDS = {
    "angular_size_deg": Field([25.0, 45.0], "range of the angle the board diagonal subtends", "deg"),
    "max_tilt_deg": Field(45.0, "largest tilt of the board away from facing the rig", "deg"),
    "margin_px": Field(6.0, "distance kept between the board's border and the image edge", "px"),
    "min_corner_spacing_px": Field(7.0, "smallest allowed distance between neighbouring corners", "px"),
    "attempts": Field(400, "pose draws per view before giving up"),
    "partial_share": Field(0.0, "share of the views whose board may be partly hidden (leaving the image, "
                           "behind the mirror's rim or the camera body, past the lens's field of view)",
                           minimum=0.0),
    "min_visible_fraction": Field(0.3, "a partial view shows at least this share of the target's points",
                                  minimum=0.0, exclusive=True),
    "min_visible_points": Field(8, "a partial view shows at least this many of the target's points", minimum=1),
}
#: the fields that matter only with ``partial_share`` > 0
PARTIAL_FIELDS = ("partial_share", "min_visible_fraction", "min_visible_points")


def pose_identity(spec: dict) -> dict:
    """The pose table as datasets record it and cache keys hash it: without the partial-view fields
    while ``partial_share`` is 0 (they change nothing then), so such datasets keep their earlier key."""
    if spec.get("partial_share", 0.0) > 0:
        return dict(spec)
    return {k: v for k, v in spec.items() if k not in PARTIAL_FIELDS}


def check_pose(spec: dict) -> dict:
    """``spec`` (a filled pose table), or a ConfigError for shares above 1."""
    for name in ("partial_share", "min_visible_fraction"):
        if spec[name] > 1.0:
            raise ConfigError(f"pose.{name} = {spec[name]} must be at most 1", name)
    return spec


def _random_perpendicular(z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=3)
    a -= a.dot(z) * z
    return a / np.linalg.norm(a)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    return (
        v * math.cos(angle)
        + np.cross(axis, v) * math.sin(angle)
        + axis * axis.dot(v) * (1 - math.cos(angle))
    )


def _rotation_to_z(axis: np.ndarray) -> np.ndarray:
    """A rotation taking the unit vector ``axis`` to +z (the identity for +z)."""
    z = np.array([0.0, 0.0, 1.0])
    a = axis / np.linalg.norm(axis)
    v, c = np.cross(a, z), float(a @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


class PoseSampler:
    def __init__(self, rig, target, table: dict | None = None, where: str = ""):
        self.rig, self.target = rig, target
        self.spec = check_pose(fill_spec(POSE_FIELDS, dict(table or {}), where))
        # a rig imaging through several lenses side by side (dual-fisheye) has one region per lens;
        # views go to them in turn, each stratified over its own rings
        regions = rig.view_regions(step=4) if hasattr(rig, "view_regions") else [rig.valid_region(step=4)]
        if not regions or any(len(r) == 0 for r in regions):
            raise ConfigError(f"{where}: the rig sees no ray in any pixel")
        self.regions = regions
        self.centres = [r.mean(axis=0) for r in regions]
        self.r_maxes = [float(np.max(np.linalg.norm(r - c, axis=-1))) for r, c in zip(regions, self.centres)]
        # a region with a hole (a mirror rig in mesh mode does not see past its own reflection):
        # the rings span the annulus around the hole instead of the whole disc
        r_min = [float(np.min(np.linalg.norm(r - c, axis=-1))) for r, c in zip(regions, self.centres)]
        self.r_holes = [a if a > 0.05 * b else 0.0 for a, b in zip(r_min, self.r_maxes)]
        self.diagonal = target.size
        self.board_centre = target.centre
        self._neighbours = target.neighbours
        self._faces, self._outline, self._points = target.faces, target.outline_dense(16), target.points
        # the rotation taking the target's view axis to +z, so that poses built for a flat board
        # (pattern facing back along the ray) show a 3D target along its view axis
        self._align = _rotation_to_z(np.asarray(target.view_axis, dtype=float))

    def _aim_pixel(self, k: int, n: int, rng, pull: float) -> np.ndarray:
        # equal-area rings, pulled towards the centre by ``pull`` so the board fits
        m = len(self.regions)
        region, centre, r_max, hole = self.regions[k % m], self.centres[k % m], self.r_maxes[k % m], self.r_holes[k % m]
        k, n = k // m, -(-n // m)
        rho = math.sqrt((k + rng.uniform(0.15, 0.85)) / n) * pull
        phi = k * math.pi * (3 - math.sqrt(5)) + rng.uniform(-0.3, 0.3)
        if hole == 0.0:
            radius = rho * r_max
        else:  # pulled towards the middle of the annulus, away from the hole as much as from the rim
            rho += (1.0 - pull) * 0.6
            radius = math.sqrt(hole**2 + rho**2 * (r_max**2 - hole**2))
        goal = centre + radius * np.array([math.cos(phi), math.sin(phi)])
        return region[np.argmin(np.linalg.norm(region - goal, axis=-1))]

    def _accept(self, T: np.ndarray, origin: np.ndarray) -> bool:
        s, tgt, rig = self.spec, self.target, self.rig
        # seen from the front: every printed face faces the rig
        for centre, normal in self._faces:
            if (T[:3, :3] @ normal).dot(origin - transform_points(T, centre)) <= 0:
                return False
        edge = transform_points(T, self._outline)
        qe, ve = rig.project(edge)
        if not (ve.all() and rig.in_image(qe, s["margin_px"]).all()):
            return False
        q, v = rig.project(transform_points(T, self._points))
        if not v.all():
            return False
        pairs = self._neighbours
        spacing = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=-1).min()
        return spacing >= s["min_corner_spacing_px"] * tgt.spacing_factor

    def _accept_partial(self, T: np.ndarray, origin: np.ndarray) -> bool:
        """A partial view's test: from the front, enough points seen and far enough apart, one hidden."""
        s, tgt, rig = self.spec, self.target, self.rig
        for centre, normal in self._faces:
            if (T[:3, :3] @ normal).dot(origin - transform_points(T, centre)) <= 0:
                return False
        q, v = rig.project(transform_points(T, self._points))
        n_seen, n_all = int(v.sum()), len(v)
        if n_seen == n_all or n_seen < max(s["min_visible_points"], math.ceil(s["min_visible_fraction"] * n_all)):
            return False
        pairs = self._neighbours[v[self._neighbours].all(axis=1)]
        if len(pairs) == 0 or self._collinear(v):
            return False
        spacing = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=-1).min()
        return spacing >= s["min_corner_spacing_px"] * tgt.spacing_factor

    def _collinear(self, seen: np.ndarray) -> bool:
        """Whether the seen points lie on one line of the target (no homography, no pose from them)."""
        p = self._points[seen]
        sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
        return bool(sv[1] <= 1e-6 * sv[0])

    def _edge_aim(self, k: int, rng, inner: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For ring ``k``'s azimuth: the edge pixel of the region, a pixel aimed at near it, and a pixel
        further inside (the three see a ray; from the inner one to the edge is "outwards").

        ``inner``: the edge of the region's hole (the camera body's reflection)
        instead of its rim.
        """
        m = len(self.regions)
        region, centre, r_max, hole = self.regions[k % m], self.centres[k % m], self.r_maxes[k % m], self.r_holes[k % m]
        phi = (k // m) * math.pi * (3 - math.sqrt(5)) + rng.uniform(-0.3, 0.3)
        u = np.array([math.cos(phi), math.sin(phi)])
        snap = lambda g: region[np.argmin(np.linalg.norm(region - g, axis=-1))]  # noqa: E731
        edge = snap(centre + (0.5 * hole if inner else 1.5 * r_max) * u)
        inwards = u if inner else -u  # from the edge into the region
        aim = snap(edge + inwards * rng.uniform(0.0, 0.15) * (r_max - hole))
        return edge, aim, snap(edge + inwards * 0.2 * (r_max - hole))

    def _draw_partial(self, k: int, rng, inner: bool) -> np.ndarray | None:
        """A pose straddling the region's edge for ring ``k``, or None after ``attempts`` draws."""
        s = self.spec
        lo, hi = (math.radians(x) for x in s["angular_size_deg"])
        for _ in range(s["attempts"]):
            edge, aim, inside = self._edge_aim(k, rng, inner)
            o, d, _ = self.rig.trace(aim)
            out = self.rig.trace(edge)[1] - self.rig.trace(inside)[1]  # outwards, across the edge
            out -= out.dot(d) * d
            out = out / np.linalg.norm(out) if np.linalg.norm(out) > 1e-9 else _random_perpendicular(d, rng)
            alpha = rng.uniform(lo, hi)
            dist = self.diagonal / (2 * math.tan(alpha / 2))
            # the board's centre pushed past the edge by up to half its angular size
            c = _rotate(d, normalize(np.cross(d, out)), rng.uniform(0.0, 0.6) * alpha)
            z = -c
            tilt = math.radians(s["max_tilt_deg"]) * math.sqrt(rng.uniform())
            z = _rotate(z, _random_perpendicular(z, rng), tilt)
            x = _random_perpendicular(z, rng)
            y = np.cross(z, x)
            R = np.stack([x, y, z], axis=1) @ self._align
            T = make_T(R, o + dist * c - R @ self.board_centre)
            if self._accept_partial(T, o):
                return T
        return None

    def sample(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        """``n`` poses ``T_rig_target`` (4x4), view ``k`` aimed at ring ``k``.

        ``self.partial`` (afterwards): per pose, whether it is a partial view.
        """
        s = self.spec
        n_partial = round(s["partial_share"] * n)
        order = rng.permutation(n)  # rings in random order, so that any prefix spreads out
        poses, self.partial = [], []
        for k in order:
            T = None
            if k >= n - n_partial:  # the outermost rings; with a hole, every other one at its edge
                inner = self.r_holes[int(k) % len(self.regions)] > 0 and (n - 1 - int(k)) % 2 == 1
                T = self._draw_partial(int(k), rng, inner)
            self.partial.append(T is not None)
            poses.append(T if T is not None else self._draw_full(int(k), n, len(poses), rng))
        return poses

    def _draw_full(self, k: int, n: int, done: int, rng) -> np.ndarray:
        """An ordinary view's pose for ring ``k`` (``done``: poses drawn before it, for the error)."""
        s = self.spec
        lo, hi = (math.radians(x) for x in s["angular_size_deg"])
        for attempt in range(s["attempts"]):
            # while the draws keep failing, pull the aim inwards (the board must fit)
            # and widen the board's size range (smaller to fit, larger where the
            # image is compressed and corners crowd)
            frac = attempt / s["attempts"]
            q = self._aim_pixel(k, n, rng, pull=0.95 - 0.6 * frac)
            o, d, valid = self.rig.trace(q)
            if not valid:
                continue
            alpha = min(rng.uniform(lo * (1 - 0.5 * frac), hi * (1 + 1.5 * frac)), math.radians(120))
            dist = self.diagonal / (2 * math.tan(alpha / 2))
            z = -d  # pattern faces back along the ray
            tilt = math.radians(s["max_tilt_deg"]) * math.sqrt(rng.uniform())
            z = _rotate(z, _random_perpendicular(z, rng), tilt)
            x = _random_perpendicular(z, rng)
            y = np.cross(z, x)
            R = np.stack([x, y, z], axis=1) @ self._align
            t = o + dist * d - R @ self.board_centre
            T = make_T(R, t)
            if self._accept(T, o):
                return T
        raise ConfigError(
            f"no board pose found for view {done} of {n} after {s['attempts']} draws: "
            "the board does not fit the rig's field of view (try a smaller board or "
            "pose.angular_size_deg)"
        )
