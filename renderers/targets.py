"""Calibration targets: their points and their printed texture.

Three kinds (``[target] kind``, recorded in the dataset's ``target`` block):

``chessboard`` (default)
    Target frame (see :mod:`omnibench.conventions`): origin at the first
    inner corner, x along corner columns, y along rows, z = 0 on the board;
    the pattern faces +z. Points are the inner corners, row by row
    (``index = row * cols + col``), the order OpenCV uses for a
    ``(cols, rows)`` pattern.
``circle-grid``
    Dark dots on a light board, OpenCV's symmetric or asymmetric circle grid
    (``cv2.findCirclesGrid``). Same frame: origin at the first circle's
    centre, x along columns, y along rows, facing +z. Points are the circle
    centres, row by row: ``(col s, row s)``, or for the asymmetric grid
    ``((2 col + row % 2) s, row s)`` (OpenCV's layout). The image of a
    circle's centre is not the centre of the imaged ellipse (perspective
    and distortion bias); ``q_true`` is the exact image of the centre.
``corner-cube``
    A three-plane target (the inside corner of a cube, for methods that need a
    3D target, e.g. Puig et al.'s DLT-like calibration): three chessboards on
    the planes ``z = 0``, ``x = 0`` and ``y = 0`` of the target frame, whose
    origin is the corner where they meet; face ``k`` spans the positive
    quadrant of its plane and faces the positive octant, its local axes
    ``(a, b)`` being ``(x, y)``, ``(y, z)``, ``(z, x)``. Each face is a
    chessboard of ``inner_corners`` whose outer squares start ``border``
    from the edges. Points: face 0's inner corners row by row, then face
    1's, then face 2's (point ``k`` is on face ``k // (cols rows)``).

``aprilgrid``
    Kalibr's AprilGrid (its target YAML's ``tagCols``, ``tagRows``,
    ``tagSize``, ``tagSpacing`` are ``tags = [cols, rows]``, ``tag_size_m``,
    ``tag_spacing``): ``cols x rows`` AprilTags (OpenCV's
    ``DICT_APRILTAG_36h11`` codes) of side ``tag_size_m`` (the outer black
    square, ``black_border_bits`` = 2 black bits on each side around the 6x6
    code bits, Kalibr's default), gaps of ``tag_spacing * tag_size_m``, and a
    black square of the gap's size at every tag corner (diagonally outwards,
    as ``kalibr_create_target_pdf`` prints), so every tag corner is an
    X-junction. Frame (Kalibr's): origin at tag 0's lower-left corner, x along
    tag columns, y along tag rows, z = 0, printed side facing +z; seen from
    the front (x right, y up) tag 0 is at the lower left, tag ``id = row *
    cols + col`` and every tag reads as printed. Points: Kalibr's numbering,
    a ``(2 rows) x (2 cols)`` grid of tag corners row by row: point
    ``r * 2 cols + c`` at ``((c // 2) p + (c % 2) t, (r // 2) p + (r % 2) t)``
    with ``t`` the tag size and ``p = t (1 + spacing)`` the pitch.
    :meth:`AprilGrid.tag_corners` gives each tag's 4 point ids in the order
    OpenCV's aruco detector returns a marker's corners (top-left, top-right,
    bottom-right, bottom-left as printed).
``charuco``
    OpenCV's ChArUco board (``cv2.aruco.CharucoBoard``, current, non-legacy
    layout): ``squares = [cols, rows]`` squares of ``square_m``, the top-left
    one (seen from the front) black, an ArUco marker of ``marker_m``
    (``dictionary``, e.g. ``DICT_5X5_100``, one black border bit) centred in
    every white square, numbered row by row. Points: the inner chessboard
    corners in OpenCV's ChArUco id order (``id = row * (cols - 1) + col``).
    Frame: OpenCV's board frame moved to the first inner corner: x along
    columns, y along rows, z = 0, point ``id`` at ``(col s, row s, 0)``
    (exactly a chessboard's points). OpenCV's board frame has y *down* as
    seen from the front, so the printed side faces **-z** (``view_axis``
    ``(0, 0, -1)``): a frame with x and y along OpenCV's columns and rows
    facing +z would show the markers mirror-reversed.

Every kind gives the renderer and the pose sampler the same surface:
``points``, ``panels`` (textured rectangles), ``outline_dense`` (edges that
must be in view), ``faces`` (each must face the rig), ``neighbours`` (pairs
whose image distance must allow detection), ``view_axis`` (the target-frame
direction the rig should see it from), ``centre`` and ``size``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from omnibench.conventions import make_T
from omnibench.errors import ConfigError
from omnibench.spec import Field, fill_spec

KINDS = ("chessboard", "circle-grid", "corner-cube", "aprilgrid", "charuco")

CHESSBOARD_FIELDS = {
    "kind": Field("chessboard", "target kind", choices=KINDS),
    "inner_corners": Field([9.0, 6.0], "inner corners [cols, rows]"),
    "square_m": Field(0.04, "side of one square", "m"),
    "border_squares": Field(1.0, "white border around the squares, in squares", "squares"),
}
CIRCLE_GRID_FIELDS = {
    "kind": Field("circle-grid", "target kind", choices=KINDS),
    "grid": Field([7.0, 6.0], "circles [cols, rows] (OpenCV's pattern size)"),
    "spacing_m": Field(0.05, "distance between neighbouring circle centres in a row (and between rows)", "m"),
    "radius_m": Field(0.015, "circle radius", "m"),
    "asymmetric": Field(False, "OpenCV's asymmetric grid: odd rows shifted by one spacing, columns 2 spacings apart"),
    "border_m": Field(0.04, "light border beyond the outermost circles' edges", "m"),
}
CORNER_CUBE_FIELDS = {
    "kind": Field("corner-cube", "target kind", choices=KINDS),
    "inner_corners": Field([5.0, 5.0], "inner corners [cols, rows] of each face"),
    "square_m": Field(0.04, "side of one square", "m"),
    "border_squares": Field(0.5, "light margin between the squares and the face's edges, in squares", "squares"),
}
APRILGRID_FIELDS = {
    "kind": Field("aprilgrid", "target kind", choices=KINDS),
    "tags": Field([6.0, 6.0], "tags [cols, rows] (Kalibr's tagCols, tagRows)"),
    "tag_size_m": Field(0.088, "side of a tag's outer black square (Kalibr's tagSize)", "m"),
    "tag_spacing": Field(0.3, "gap between tags over the tag size (Kalibr's tagSpacing)"),
    "family": Field("36h11", "AprilTag family (OpenCV's DICT_APRILTAG_<family>)", choices=("36h11",)),
    "black_border_bits": Field(2, "black bits around the code (Kalibr's default 2)", minimum=1),
    "border_m": Field(0.02, "white margin beyond the outermost corner squares", "m"),
}
CHARUCO_FIELDS = {
    "kind": Field("charuco", "target kind", choices=KINDS),
    "squares": Field([8.0, 6.0], "squares [cols, rows] (OpenCV's squaresX, squaresY)"),
    "square_m": Field(0.04, "side of one chessboard square", "m"),
    "marker_m": Field(0.03, "side of one ArUco marker (its black border included)", "m"),
    "dictionary": Field("DICT_5X5_100", "OpenCV's predefined ArUco dictionary"),
    "border_m": Field(0.01, "white margin around the squares", "m"),
}
#: image pixels per code bit the pose sampler keeps at least along a ChArUco square (aruco decodes
#: from about 2 px per bit; ChArUco asks 1.25 times this, see Charuco.setup)
MIN_PX_PER_BIT = 2.0
#: the same along an AprilGrid tag's shortest side (see AprilGrid.setup)
APRILGRID_MIN_PX_PER_BIT = 2.0
#: the pose sampler's default min_corner_spacing_px, against which spacing_factor is a ratio
_BASE_SPACING_PX = 7.0


def _common_unit(base: float, lengths, where: str, max_div: int = 64) -> int:
    """The smallest ``k`` such that every length is a whole multiple of ``base / k`` (texel edges on every
    printed edge); :class:`ConfigError` when none up to ``max_div`` exists."""
    k = 1
    for length in lengths:
        f = Fraction(length / base).limit_denominator(max_div)
        if abs(float(f) - length / base) > 1e-9 * max(1.0, length / base):
            raise ConfigError(f"{where}: a length of {length:g} m is not a simple fraction of {base:g} m: the "
                              "printed edges cannot fall on texel boundaries", "tag_spacing")
        k = k * f.denominator // math.gcd(k, f.denominator)
    if k > max_div:
        raise ConfigError(f"{where}: sizes need {k} texels per bit; choose simpler ratios", "tag_spacing")
    return k


def _aruco_bits(dictionary: str, marker_id: int, border_bits: int) -> np.ndarray:
    """A marker's cells ``(n, n)`` (1 white, 0 black; row 0 = the printed top), border included."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    n = d.markerSize + 2 * border_bits
    return (d.generateImageMarker(int(marker_id), n, borderBits=border_bits) > 127).astype(np.uint8)


def _aruco_dictionary_size(dictionary: str, where: str) -> int:
    import cv2

    if not dictionary.startswith("DICT_") or not hasattr(cv2.aruco, dictionary):
        raise ConfigError(f"{where}: unknown ArUco dictionary {dictionary!r} (OpenCV's cv2.aruco.DICT_* names)",
                          "dictionary")
    return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).bytesList.shape[0])


def _grid_pair(value, name: str, where: str) -> tuple[int, int]:
    a, b = value
    if a != int(a) or b != int(b) or a < 2 or b < 2:
        raise ConfigError(f"{where}: {name} must be two integers >= 2", name)
    return int(a), int(b)


def _rectangle_to(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """4x4 map from Mitsuba's rectangle ([-1, 1]^2, normal +z) onto ``[x0, x1] x [y0, y1]`` of z = 0.

    Bitmap row 0 lies at rectangle y = -1 and column 0 at x = -1.
    """
    return make_T(np.diag([(x1 - x0) / 2, (y1 - y0) / 2, 1.0]), [(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def _texel_centres(x0, x1, y0, y1, texels_per_m):
    W = max(1, int(round((x1 - x0) * texels_per_m)))
    H = max(1, int(round((y1 - y0) * texels_per_m)))
    xs = x0 + (np.arange(W) + 0.5) * (x1 - x0) / W
    ys = y0 + (np.arange(H) + 0.5) * (y1 - y0) / H
    return np.meshgrid(xs, ys)


class Target:
    kind = ""
    fields: dict = {}
    view_axis = np.array([0.0, 0.0, 1.0])
    #: the pose sampler's smallest image distance between neighbours is multiplied by this
    spacing_factor = 1.0

    def __init__(self, table: dict | None = None, where: str = ""):
        self.spec = fill_spec(self.fields, {"kind": self.kind, **dict(table or {})}, where)
        self.setup(where)

    def setup(self, where: str) -> None:
        raise NotImplementedError

    # -- what the renderer and the pose sampler use ---------------------------------------
    @property
    def points(self) -> np.ndarray:
        raise NotImplementedError

    def panels(self, texels: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
        """Printed rectangles: ``(S, texture)`` with ``S`` (4x4) mapping Mitsuba's rectangle
        ([-1, 1]^2, normal +z) into the target frame and ``texture (H, W)`` its radiance
        (``texels`` per square or circle spacing)."""
        raise NotImplementedError

    @property
    def faces(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(centre, normal)`` of each printed plane: the rig must see every one from the front."""
        return [(S[:3, 3], S[:3, 2] / np.linalg.norm(S[:3, 2])) for S, _ in self.panels(1)]

    def outline_dense(self, n: int = 12) -> np.ndarray:
        """Points along every panel's edge ``(4 n panels, 3)``, that must be in view."""
        t = np.linspace(-1, 1, n, endpoint=False)
        square = np.concatenate([np.stack([t, np.full(n, -1.0)], -1), np.stack([np.full(n, 1.0), t], -1),
                                 np.stack([-t, np.full(n, 1.0)], -1), np.stack([np.full(n, -1.0), -t], -1)])
        local = np.concatenate([square, np.zeros((len(square), 1)), np.ones((len(square), 1))], -1)
        return np.concatenate([(local @ S.T)[:, :3] for S, _ in self.panels(1)])

    @property
    def neighbours(self) -> np.ndarray:
        """Index pairs ``(K, 2)`` of neighbouring points (their image distance must allow detection)."""
        raise NotImplementedError

    @property
    def centre(self) -> np.ndarray:
        o = self.outline_dense(4)
        return 0.5 * (o.min(axis=0) + o.max(axis=0))

    @property
    def size(self) -> float:
        """Diameter of the target's bounding box (m)."""
        o = self.outline_dense(4)
        return float(np.linalg.norm(o.max(axis=0) - o.min(axis=0)))

    def to_dict(self) -> dict:
        return {**self.spec, "points": self.points.tolist()}


def _grid_neighbours(cols: int, rows: int, offset: int = 0) -> np.ndarray:
    idx = np.arange(rows * cols).reshape(rows, cols) + offset
    return np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], -1),
                           np.stack([idx[:-1].ravel(), idx[1:].ravel()], -1)])


class Chessboard(Target):
    kind = "chessboard"
    fields = CHESSBOARD_FIELDS

    def setup(self, where: str) -> None:
        self.cols, self.rows = _grid_pair(self.spec["inner_corners"], "inner_corners", where)
        self.spec["inner_corners"] = [self.cols, self.rows]
        self.square = self.spec["square_m"]
        if self.square <= 0:
            raise ConfigError(f"{where}: square_m must be positive")
        self.border = self.spec["border_squares"] * self.square

    @property
    def points(self) -> np.ndarray:
        """Inner corners ``(cols * rows, 3)``, row by row, metres."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], -1)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """The printed board's ``(xmin, xmax, ymin, ymax)`` in the target frame, metres."""
        s, m = self.square, self.border
        return (-s - m, self.cols * s + m, -s - m, self.rows * s + m)

    @property
    def outline(self) -> np.ndarray:
        """The four corners of the printed board ``(4, 3)`` (for visibility checks)."""
        x0, x1, y0, y1 = self.extent
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)

    @property
    def neighbours(self) -> np.ndarray:
        return _grid_neighbours(self.cols, self.rows)

    def texture(self, px_per_square: int = 64, white: float = 0.9, black: float = 0.05) -> np.ndarray:
        """Radiance image ``(H, W)`` of the printed board.

        Row 0 is ``y = ymin``, column 0 is ``x = xmin`` (the mapping
        :meth:`panels` uses). Square ``(i, j)`` spans
        ``[i s, (i + 1) s] x [j s, (j + 1) s]`` for ``i = -1 .. cols - 1``,
        ``j = -1 .. rows - 1``; it is dark when ``i + j`` is even. The white
        border surrounds them.
        """
        X, Y = _texel_centres(*self.extent, px_per_square / self.square)
        ci = np.floor(X / self.square)
        cj = np.floor(Y / self.square)
        inside = (ci >= -1) & (ci <= self.cols - 1) & (cj >= -1) & (cj <= self.rows - 1)
        dark = inside & (((ci + cj) % 2) == 0)
        return np.where(dark, black, white).astype(np.float32)

    def panels(self, texels: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(_rectangle_to(*self.extent), self.texture(texels))]


class CircleGrid(Target):
    kind = "circle-grid"
    fields = CIRCLE_GRID_FIELDS

    def setup(self, where: str) -> None:
        self.cols, self.rows = _grid_pair(self.spec["grid"], "grid", where)
        self.spec["grid"] = [self.cols, self.rows]
        s, r = self.spec["spacing_m"], self.spec["radius_m"]
        self.spacing, self.radius, self.asymmetric = s, r, self.spec["asymmetric"]
        if s <= 0 or r <= 0 or self.spec["border_m"] < 0:
            raise ConfigError(f"{where}: spacing_m and radius_m must be positive, border_m >= 0", "spacing_m")
        # the nearest centres: s apart (symmetric), s sqrt(2) apart (asymmetric: diagonal neighbours)
        nearest = s * (np.sqrt(2.0) if self.asymmetric else 1.0)
        if 2 * r >= 0.9 * nearest:
            raise ConfigError(f"{where}: circles of radius {r} m overlap or touch at spacing {s} m", "radius_m")
        # the blob detector needs light between the dots (at 7 px between centres, 4 px or more)
        self.spacing_factor = max(1.0, 0.6 * nearest / (nearest - 2 * r))

    @property
    def points(self) -> np.ndarray:
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        i, j = i.ravel(), j.ravel()
        x = (2 * i + j % 2) if self.asymmetric else i
        return np.stack([x * self.spacing, j * self.spacing, np.zeros(i.size)], -1).astype(float)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        p, m = self.points, self.radius + self.spec["border_m"]
        return (p[:, 0].min() - m, p[:, 0].max() + m, p[:, 1].min() - m, p[:, 1].max() + m)

    @property
    def neighbours(self) -> np.ndarray:
        if not self.asymmetric:
            return _grid_neighbours(self.cols, self.rows)
        # diagonal neighbours: (row, col) and (row + 1, col) are a spacing apart in x and in y
        idx = np.arange(self.rows * self.cols).reshape(self.rows, self.cols)
        return np.stack([idx[:-1].ravel(), idx[1:].ravel()], -1)

    def texture(self, texels: int = 64, white: float = 0.9, black: float = 0.05, supersample: int = 4) -> np.ndarray:
        """Radiance image ``(H, W)`` (row 0 at ``y = ymin``): dark discs, antialiased by supersampling."""
        x0, x1, y0, y1 = self.extent
        per_m = texels / self.spacing
        X, Y = _texel_centres(x0, x1, y0, y1, per_m)
        step = 1.0 / per_m
        cover = np.zeros(X.shape, np.float32)
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        # each texel sees only its nearest circle centre's disc (circles never touch)
        s = self.spacing
        for dy in offsets:
            for dx in offsets:
                x, y = X + dx * step, Y + dy * step
                row = np.clip(np.rint(y / s), 0, self.rows - 1)
                if self.asymmetric:
                    col = np.clip(np.rint((x / s - row % 2) / 2), 0, self.cols - 1)
                    cx = (2 * col + row % 2) * s
                else:
                    col = np.clip(np.rint(x / s), 0, self.cols - 1)
                    cx = col * s
                near = (x - cx) ** 2 + (y - row * s) ** 2 <= self.radius**2
                if self.asymmetric:  # the other row parity's nearest circle may be closer
                    row2 = np.clip(row + np.where(y / s > row, 1, -1), 0, self.rows - 1)
                    col2 = np.clip(np.rint((x / s - row2 % 2) / 2), 0, self.cols - 1)
                    near |= (x - (2 * col2 + row2 % 2) * s) ** 2 + (y - row2 * s) ** 2 <= self.radius**2
                cover += near
        cover /= supersample**2
        return (white + (black - white) * cover).astype(np.float32)

    def panels(self, texels: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(_rectangle_to(*self.extent), self.texture(texels))]


class CornerCube(Target):
    kind = "corner-cube"
    fields = CORNER_CUBE_FIELDS
    view_axis = np.ones(3) / np.sqrt(3.0)
    spacing_factor = 1.4  # its faces are seen obliquely: corners closer than 10 px are rarely found
    #: each face's local (a, b, normal) axes in the target frame: cyclic, so all face the positive octant
    AXES = (np.eye(3)[[0, 1, 2]], np.eye(3)[[1, 2, 0]], np.eye(3)[[2, 0, 1]])

    def setup(self, where: str) -> None:
        self.cols, self.rows = _grid_pair(self.spec["inner_corners"], "inner_corners", where)
        self.spec["inner_corners"] = [self.cols, self.rows]
        self.square = self.spec["square_m"]
        if self.square <= 0 or self.spec["border_squares"] < 0:
            raise ConfigError(f"{where}: square_m must be positive, border_squares >= 0", "square_m")
        self.border = self.spec["border_squares"] * self.square
        self.face = Chessboard({"inner_corners": [self.cols, self.rows], "square_m": self.square,
                                "border_squares": self.spec["border_squares"]})
        # a face's local frame: its chessboard's first inner corner sits at (border + s, border + s)
        self.offset = self.border + self.square

    def _face_T(self, k: int) -> np.ndarray:
        a, b, n = self.AXES[k]
        return make_T(np.stack([a, b, n], axis=1), self.offset * (a + b))

    @property
    def points(self) -> np.ndarray:
        local = np.concatenate([self.face.points, np.ones((len(self.face.points), 1))], -1)
        return np.concatenate([(local @ self._face_T(k).T)[:, :3] for k in range(3)])

    @property
    def neighbours(self) -> np.ndarray:
        n = self.cols * self.rows
        return np.concatenate([_grid_neighbours(self.cols, self.rows, k * n) for k in range(3)])

    def panels(self, texels: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
        (S, tex), = self.face.panels(texels)
        return [(self._face_T(k) @ S, tex) for k in range(3)]


class AprilGrid(Target):
    """Kalibr's AprilGrid (module docstring: frame, point order, layout)."""

    kind = "aprilgrid"
    fields = APRILGRID_FIELDS
    dictionary = "DICT_APRILTAG_36h11"

    def setup(self, where: str) -> None:
        a, b = self.spec["tags"]
        if a != int(a) or b != int(b) or a < 1 or b < 1:
            raise ConfigError(f"{where}: tags must be two integers >= 1", "tags")
        self.cols, self.rows = int(a), int(b)
        self.spec["tags"] = [self.cols, self.rows]
        self.tag = float(self.spec["tag_size_m"])
        if self.tag <= 0 or self.spec["tag_spacing"] <= 0 or self.spec["border_m"] < 0:
            raise ConfigError(f"{where}: tag_size_m and tag_spacing must be positive, border_m >= 0", "tag_size_m")
        self.border_bits = int(self.spec["black_border_bits"])
        import cv2

        n_codes = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
        if self.cols * self.rows > n_codes:
            raise ConfigError(f"{where}: {self.cols * self.rows} tags; the 36h11 family has {n_codes}", "tags")
        self.bits = 6 + 2 * self.border_bits  # cells across a tag
        self.bit = self.tag / self.bits
        self.gap = float(self.spec["tag_spacing"]) * self.tag
        self.pitch = self.tag + self.gap
        self._k = _common_unit(self.bit, [self.gap], where)
        unit = self.bit / self._k
        self.margin = self.gap + round(float(self.spec["border_m"]) / unit) * unit  # squares, then white
        # neighbours are a tag side (``bits`` cells) apart: the shortest seen tag side keeps 2 px per
        # bit (20 px for Kalibr's tags, spacing_factor 2.86), where every tag decodes (99.8 % of the
        # corners on the 195 deg fisheye). At 1.4 px per bit (factor 2.0) partial views at that
        # fisheye's rim become possible, but only 13-33 % of the corners past 80 deg decode and some
        # refine onto the junction across the gap (2.9 px off)
        self.spacing_factor = max(1.0, APRILGRID_MIN_PX_PER_BIT * self.bits / _BASE_SPACING_PX)

    @property
    def points(self) -> np.ndarray:
        """Tag corners ``(4 cols rows, 3)`` in Kalibr's order (module docstring), metres."""
        r, c = np.mgrid[0 : 2 * self.rows, 0 : 2 * self.cols]
        x = (c // 2) * self.pitch + (c % 2) * self.tag
        y = (r // 2) * self.pitch + (r % 2) * self.tag
        return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], -1).astype(float)

    def tag_corners(self) -> np.ndarray:
        """``(cols rows, 4)``: per tag id, its point ids in OpenCV's marker corner order (top-left,
        top-right, bottom-right, bottom-left as printed, i.e. seen from +z with y up)."""
        from omnibench.detect.aprilgrid import tag_corner_ids

        return tag_corner_ids(self.cols, self.rows)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """The printed board's ``(xmin, xmax, ymin, ymax)``, metres."""
        m = self.margin
        return (-m, self.cols * self.pitch - self.gap + m, -m, self.rows * self.pitch - self.gap + m)

    @property
    def outline(self) -> np.ndarray:
        x0, x1, y0, y1 = self.extent
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)

    @property
    def neighbours(self) -> np.ndarray:
        """Each tag's side pairs (a tag side apart: the sampler keeps bits resolvable, ``spacing_factor``)."""
        tc = self.tag_corners()
        return np.concatenate([tc[:, [0, 1]], tc[:, [1, 2]], tc[:, [2, 3]], tc[:, [3, 0]]])

    def front_image(self, per_bit: int = 1, white: float = 0.9, black: float = 0.05) -> np.ndarray:
        """The board as seen from the front ``(H, W)``: row 0 at ``y = ymax`` (top), column 0 at ``x = xmin``.

        ``per_bit`` texels per code bit (a multiple of the unit that puts the gaps on texel edges)."""
        u = self.bit / per_bit  # texel side (m)
        x0, x1, y0, y1 = self.extent
        W, H = int(round((x1 - x0) / u)), int(round((y1 - y0) / u))
        img = np.full((H, W), white, np.float32)

        def fill(xa, ya, cells):  # cells (n, n), row 0 at the top; lower-left corner at (xa, ya)
            n = cells.shape[0] * per_bit
            c0, r1 = int(round((xa - x0) / u)), H - int(round((ya - y0) / u))
            img[r1 - n : r1, c0 : c0 + n] = np.where(np.kron(cells, np.ones((per_bit, per_bit))) > 0, white, black)

        g = int(round(self.gap / u))
        for tid in range(self.cols * self.rows):
            xa, ya = (tid % self.cols) * self.pitch, (tid // self.cols) * self.pitch
            fill(xa, ya, _aruco_bits(self.dictionary, tid, self.border_bits))
            for dx, dy in ((-self.gap, -self.gap), (self.tag, -self.gap), (-self.gap, self.tag), (self.tag, self.tag)):
                c0, r1 = int(round((xa + dx - x0) / u)), H - int(round((ya + dy - y0) / u))
                img[r1 - g : r1, c0 : c0 + g] = black
        return img

    def texture(self, texels: int = 64, white: float = 0.9, black: float = 0.05) -> np.ndarray:
        """Radiance ``(H, W)``, row 0 at ``y = ymin`` (the chessboard's mapping); about ``texels`` per tag
        side, rounded so that every printed edge lies on a texel boundary."""
        per_bit = self._k * max(1, int(math.ceil(texels / self.bits / self._k)))
        return self.front_image(per_bit, white, black)[::-1].copy()

    def panels(self, texels: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(_rectangle_to(*self.extent), self.texture(texels))]



class Charuco(Target):
    """OpenCV's ChArUco board (module docstring: frame, point order, layout); printed side faces -z."""

    kind = "charuco"
    fields = CHARUCO_FIELDS
    view_axis = np.array([0.0, 0.0, -1.0])

    def setup(self, where: str) -> None:
        self.cols, self.rows = _grid_pair(self.spec["squares"], "squares", where)
        self.spec["squares"] = [self.cols, self.rows]
        self.square, self.marker = float(self.spec["square_m"]), float(self.spec["marker_m"])
        if not 0 < self.marker < self.square or self.spec["border_m"] < 0:
            raise ConfigError(f"{where}: need 0 < marker_m < square_m and border_m >= 0", "marker_m")
        self.dictionary = str(self.spec["dictionary"])
        n_codes = _aruco_dictionary_size(self.dictionary, where)
        self.n_markers = (self.cols * self.rows) // 2
        if self.n_markers > n_codes:
            raise ConfigError(f"{where}: {self.n_markers} markers; {self.dictionary} has {n_codes}", "dictionary")
        import cv2

        self.marker_bits = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).markerSize + 2
        self.bit = self.marker / self.marker_bits
        self._k = _common_unit(self.bit, [self.square, (self.square - self.marker) / 2], where)
        unit = self.bit / self._k
        self.margin = round(float(self.spec["border_m"]) / unit) * unit
        # 2.5 px per marker bit: the markers' white margin (1.17 bits by default, ~3 px) then keeps
        # their edges mostly out of the corner refinement's 7 px window
        self.spacing_factor = max(1.0, 1.25 * MIN_PX_PER_BIT * (self.square / self.bit) / _BASE_SPACING_PX)

    @property
    def points(self) -> np.ndarray:
        """Inner corners ``((cols - 1)(rows - 1), 3)`` in OpenCV's ChArUco id order, metres."""
        j, i = np.mgrid[0 : self.rows - 1, 0 : self.cols - 1]
        return np.stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], -1).astype(float)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        s, m = self.square, self.margin
        return (-s - m, (self.cols - 1) * s + m, -s - m, (self.rows - 1) * s + m)

    @property
    def outline(self) -> np.ndarray:
        x0, x1, y0, y1 = self.extent
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)

    @property
    def neighbours(self) -> np.ndarray:
        """Chessboard neighbours (a square apart: the sampler keeps marker bits resolvable)."""
        return _grid_neighbours(self.cols - 1, self.rows - 1)

    def marker_squares(self) -> list[tuple[int, int]]:
        """``(col, row)`` of the square holding marker ``id`` (white squares, row by row), per id."""
        return [(i, j) for j in range(self.rows) for i in range(self.cols) if (i + j) % 2 == 1]

    def front_image(self, per_bit: int = 1, white: float = 0.9, black: float = 0.05) -> np.ndarray:
        """The board seen from the front (OpenCV's ``generateImage`` orientation: row 0 at ``y = ymin``,
        column 0 at ``x = xmin``, y down), ``per_bit`` texels per marker bit, white margin included."""
        u = self.bit / per_bit
        m = int(round(self.margin / u))
        sq = int(round(self.square / u))
        off = int(round((self.square - self.marker) / 2 / u))
        img = np.full((self.rows * sq + 2 * m, self.cols * sq + 2 * m), white, np.float32)
        for j in range(self.rows):
            for i in range(self.cols):
                if (i + j) % 2 == 0:
                    img[m + j * sq : m + (j + 1) * sq, m + i * sq : m + (i + 1) * sq] = black
        for mid, (i, j) in enumerate(self.marker_squares()):
            cells = np.kron(_aruco_bits(self.dictionary, mid, 1), np.ones((per_bit, per_bit)))
            r0, c0 = m + j * sq + off, m + i * sq + off
            img[r0 : r0 + len(cells), c0 : c0 + len(cells)] = np.where(cells > 0, white, black)
        return img

    def texture(self, texels: int = 64, white: float = 0.9, black: float = 0.05) -> np.ndarray:
        """Radiance ``(H, W)``, row 0 at ``y = ymin``, column 0 at ``x = xmax`` (the panel faces -z, see
        :meth:`panels`); about ``texels`` per square, every printed edge on a texel boundary."""
        sq_bits = self.square / self.bit
        per_bit = self._k * max(1, int(math.ceil(texels / sq_bits / self._k)))
        return self.front_image(per_bit, white, black)[:, ::-1].copy()

    def panels(self, texels: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
        """One panel facing -z: Mitsuba's rectangle turned half a turn about y (its x to -x, normal to -z)."""
        x0, x1, y0, y1 = self.extent
        S = make_T(np.diag([-(x1 - x0) / 2, (y1 - y0) / 2, -1.0]), [(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        return [(S, self.texture(texels))]


TARGETS = {cls.kind: cls for cls in (Chessboard, CircleGrid, CornerCube, AprilGrid, Charuco)}


#: the file a rendered AprilGrid dataset carries beside its dataset.json
KALIBR_TARGET_FILE = "kalibr_target.yaml"


def kalibr_target(target: dict) -> dict:
    """Kalibr's target YAML (as a dict) for a dataset's ``target`` block: ``aprilgrid`` (tagCols,
    tagRows, tagSize in m, tagSpacing ratio) or ``checkerboard`` (targetCols / targetRows: inner
    corners, spacings in m); :class:`ConfigError` for the kinds Kalibr has no target for."""
    kind = target.get("kind", "chessboard")
    if kind == "aprilgrid":
        cols, rows = (int(x) for x in target["tags"])
        if int(target.get("black_border_bits", 2)) != 2:
            raise ConfigError(f"Kalibr's aprilgrid has 2 black border bits; this one has {target['black_border_bits']}")
        return {"target_type": "aprilgrid", "tagCols": cols, "tagRows": rows,
                "tagSize": float(target["tag_size_m"]), "tagSpacing": float(target["tag_spacing"])}
    if kind == "chessboard":
        cols, rows = (int(x) for x in target["inner_corners"])
        s = float(target["square_m"])
        return {"target_type": "checkerboard", "targetCols": cols, "targetRows": rows,
                "rowSpacingMeters": s, "colSpacingMeters": s}
    raise ConfigError(f"target kind {kind!r}: Kalibr reads aprilgrid and checkerboard targets only", "kind")


def write_kalibr_target(target: dict, path) -> None:
    """Write :func:`kalibr_target` of ``target`` as YAML to ``path``."""
    import yaml
    from pathlib import Path

    Path(path).write_text(yaml.safe_dump(kalibr_target(target), sort_keys=False))


def printed_appearance(target: Target):
    """The cells the renderer prints on a coded board (AprilGrid, ChArUco): an
    :class:`omnibench.appearance.TargetAppearance` from its panel at the coarsest resolution that keeps every
    printed edge on a cell boundary (0 black, 1 white), or None for other kinds (a chessboard's the core draws
    from its block). A rendered dataset carries it (``APPEARANCE_FILE``) for methods that fit the images."""
    from omnibench.appearance import TargetAppearance

    if target.kind not in ("aprilgrid", "charuco"):
        return None
    (S, tex), = target.panels(1)
    cells = (np.asarray(tex, dtype=float) - 0.05) / (0.9 - 0.05)  # the textures' black and white (defaults)
    # the panel maps Mitsuba's rectangle ([-1, 1]^2; bitmap row 0 at y = -1, column 0 at x = -1) into the target
    # frame by a diagonal scale: a negative one runs the bitmap against the target's axis
    if S[0, 0] < 0:
        cells = cells[:, ::-1]
    if S[1, 1] < 0:
        cells = cells[::-1]
    cells = np.round(np.clip(cells, 0.0, 1.0), 6)  # float32 shades, back to exactly 0 and 1
    return TargetAppearance(target.kind, np.ascontiguousarray(cells), tuple(float(e) for e in target.extent))


def load_target(table: dict | None, where: str = "") -> Target:
    """A target from a ``[target]`` table (``kind`` plus the kind's fields; default chessboard)."""
    kind = (table or {}).get("kind", "chessboard")
    if kind not in TARGETS:
        raise ConfigError(f"{where}: unknown target kind {kind!r}; valid: {', '.join(KINDS)}", "kind")
    return TARGETS[kind](table, where)
