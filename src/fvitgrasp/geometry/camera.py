"""Pinhole camera maths: intrinsics, back-projection, projection, depth image -> points.

Conventions (the same as Drake's ``RgbdSensor`` / ``CameraInfo``, so a simulated and a
real camera go through the same code):

- Camera frame C: origin at the optical centre, ``+x_C`` right in the image, ``+y_C`` down
  in the image, ``+z_C`` forward along the optical axis.
- Pixel coordinates ``(u, v)``: ``u`` is the column (right), ``v`` the row (down). Integer
  coordinates are pixel *centres*, so a centred principal point is ``(W/2 - 0.5, H/2 - 0.5)``
  (this is what ``CameraInfo(width, height, fov_y)`` computes).
- Depth is the z-depth along the optical axis (``z_C``), not the range along the ray.
  Drake's 32-bit depth images use ``+inf`` for "too far" and ``0`` for "too close"; both are
  treated as invalid here.
- Poses are 4x4 homogeneous matrices in frame notation: ``X_WC`` is the pose of C in the
  world W, so ``p_W = X_WC @ [p_C; 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

__all__ = [
    "CameraIntrinsics",
    "backproject",
    "project",
    "depth_to_points_C",
    "transform_points",
    "invert_pose",
    "points_in_image_polygon",
    "points_in_polygon",
    "convex_orientation",
    "region_world_box",
    "column_polygon",
]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels.

    ``fx, fy`` are the focal lengths in pixels, ``(cx, cy)`` the principal point in pixel
    coordinates (pixel centres at integers, see the module docstring).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or value <= 0:
                raise ValueError(f"CameraIntrinsics.{name} must be a positive integer, found {value!r}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"CameraIntrinsics.{name} must be a positive finite focal length, found {value!r}")
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"CameraIntrinsics.{name} must be finite, found {getattr(self, name)!r}")

    @classmethod
    def from_fov_y(cls, width: int, height: int, fov_y: float) -> "CameraIntrinsics":
        """Square pixels and a centred principal point from the vertical field of view (radians),
        exactly as Drake's ``CameraInfo(width, height, fov_y)``."""
        if not (0.0 < fov_y < np.pi):
            raise ValueError(f"fov_y must be in (0, pi) radians, found {fov_y!r}")
        f = height / 2.0 / np.tan(fov_y / 2.0)
        return cls(width=width, height=height, fx=f, fy=f, cx=width / 2.0 - 0.5, cy=height / 2.0 - 0.5)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_y(self) -> float:
        """Vertical field of view in radians."""
        return float(2.0 * np.arctan(self.height / 2.0 / self.fy))

    def rays_C(self, uv: np.ndarray) -> np.ndarray:
        """Directions in C (with ``z_C = 1``) of the rays through pixels ``uv`` (N, 2)."""
        uv = _as_points(uv, 2, "uv")
        return np.column_stack(
            [(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))]
        )


def _as_points(p: np.ndarray, dim: int, name: str) -> np.ndarray:
    """``p`` as a float (N, dim) array, or a ValueError naming the argument and the shape."""
    arr = np.asarray(p, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), found {np.shape(p)}")
    return arr


def _as_pose(X: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(X, dtype=float)
    if arr.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 homogeneous transform, found shape {arr.shape}")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{name} must have last row [0, 0, 0, 1], found {arr[3].tolist()}")
    return arr


def backproject(u: np.ndarray, v: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Points ``p_C`` (N, 3) seen at pixels ``(u, v)`` with z-depths ``depth`` (broadcast)."""
    u, v, z = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float), np.asarray(depth, float))
    u, v, z = u.ravel(), v.ravel(), z.ravel()
    return np.column_stack(
        [(u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z]
    )


def project(p_C: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Pixel coordinates (N, 2) of points ``p_C`` (N, 3); points with ``z_C <= 0`` (behind the
    camera) get NaN so they can never be mistaken for a visible pixel."""
    p_C = _as_points(p_C, 3, "p_C")
    z = p_C[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * p_C[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * p_C[:, 1] / z + intrinsics.cy
    behind = ~(z > 0)
    u[behind] = np.nan
    v[behind] = np.nan
    return np.column_stack([u, v])


def depth_to_points_C(
    depth: np.ndarray,
    intrinsics: CameraIntrinsics,
    min_depth: float = 0.0,
    max_depth: float = np.inf,
    depth_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every valid pixel of a depth image into the camera frame.

    ``depth`` is (H, W) or Drake's (H, W, 1), in metres after multiplying by ``depth_scale``
    (use 0.001 for a 16-bit millimetre image). A pixel is valid when its depth is finite,
    positive and in ``[min_depth, max_depth]``; NaN, ``+inf`` (Drake: too far) and 0 (too
    close / no return) are skipped.

    Returns ``(p_C, pixel_index)``: the points (N, 3) and, for each, the flat pixel index
    ``v * W + u`` so colours or labels can be gathered with ``image.reshape(-1, C)[index]``.
    """
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise ValueError(f"depth must be an (H, W) or (H, W, 1) image, found shape {np.shape(depth)}")
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth image is {d.shape[1]}x{d.shape[0]} (WxH) but the intrinsics are "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    if min_depth > max_depth:
        raise ValueError(f"min_depth ({min_depth}) must not exceed max_depth ({max_depth})")
    z = d.astype(float).ravel() * float(depth_scale)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0) & (z >= min_depth) & (z <= max_depth)
    index = np.flatnonzero(valid)
    v, u = np.divmod(index, intrinsics.width)
    return backproject(u, v, z[index], intrinsics), index


def transform_points(X_AB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """``p_A`` (N, 3) = the points ``p_B`` (N, 3) expressed in A, given the pose ``X_AB``."""
    X_AB = _as_pose(X_AB, "X_AB")
    p_B = _as_points(p_B, 3, "p_B")
    # einsum, not ``p_B @ R.T``: a BLAS product with an inner size of 3 gains nothing from
    # threads and was 10x slower on a busy 2-core machine (250 ms vs 25 ms for 300k points).
    return np.einsum("ij,nj->ni", X_AB[:3, :3], p_B) + X_AB[:3, 3]


def invert_pose(X_AB: np.ndarray) -> np.ndarray:
    """``X_BA`` from ``X_AB`` (rigid transform: rotation transposed, translation rotated back)."""
    X_AB = _as_pose(X_AB, "X_AB")
    R = X_AB[:3, :3]
    X_BA = np.eye(4)
    X_BA[:3, :3] = R.T
    X_BA[:3, 3] = -R.T @ X_AB[:3, 3]
    return X_BA


def points_in_polygon(polygon_xy: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Mask of the 2-D points ``(x, y)`` inside the simple polygon ``polygon_xy`` (M, 2);
    points on the boundary count as inside.

    A convex polygon (a grown grasp rectangle, the image of a world column) is tested edge
    by edge, every point on the inner side of every edge: a few array operations, several
    times faster than the general test. Any other polygon goes to shapely's, prepared once
    (its edges indexed), which pays off for the many points of an image region."""
    poly = np.asarray(polygon_xy, dtype=float)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    sign = convex_orientation(poly)
    if sign == 0:
        shape = shapely.Polygon(poly)
        shapely.prepare(shape)
        return shapely.intersects_xy(shape, x, y)
    a, e = poly, np.roll(poly, -1, axis=0) - poly  # edge k runs from a[k] along e[k]
    inside = np.ones(np.broadcast(x, y).shape, dtype=bool)
    for (ax, ay), (ex, ey) in zip(a, e):
        inside &= sign * (ex * (y - ay) - ey * (x - ax)) >= 0
    return inside


def convex_orientation(polygon_xy: np.ndarray, eps: float = 1e-12) -> int:
    """+1 for a convex polygon (M, 2) whose corners run counter-clockwise, -1 clockwise, 0
    for any other (not convex, self-intersecting, fewer than 3 corners or no area).
    Collinear corners are allowed."""
    poly = np.asarray(polygon_xy, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.isfinite(poly).all():
        return 0
    e = np.roll(poly, -1, axis=0) - poly
    e = e[np.hypot(e[:, 0], e[:, 1]) > eps]  # repeated corners
    if len(e) < 3:
        return 0
    f = np.roll(e, -1, axis=0)
    turn = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    scale = eps * max(1.0, float(np.abs(poly).max()) ** 2)
    if (turn >= -scale).all() and (turn > scale).any():
        sign = 1
    elif (turn <= scale).all() and (turn < -scale).any():
        sign = -1
    else:
        return 0
    # one turn of the same sign everywhere is not enough (a pentagram turns twice round)
    winding = np.arctan2(turn, (e * f).sum(axis=1)).sum()
    return sign if abs(abs(winding) - 2 * np.pi) < 1e-6 else 0


def points_in_image_polygon(
    p_W: np.ndarray, polygon_uv: np.ndarray, intrinsics: CameraIntrinsics, X_WC: np.ndarray
) -> np.ndarray:
    """Mask (N,) of the world points whose image in camera C falls inside ``polygon_uv``.

    ``polygon_uv`` (M, 2) is a simple polygon in pixel coordinates, e.g. a predicted grasp
    rectangle's corners. Points behind the camera are never inside.
    """
    p_W = _as_points(p_W, 3, "p_W")
    polygon = _as_points(polygon_uv, 2, "polygon_uv")
    if len(polygon) < 3:
        raise ValueError(f"polygon_uv needs at least 3 corners, found {len(polygon)}")
    uv = project(transform_points(invert_pose(X_WC), p_W), intrinsics)
    inside = np.zeros(len(p_W), dtype=bool)
    ok = np.isfinite(uv).all(axis=1)
    inside[ok] = points_in_polygon(polygon, uv[ok, 0], uv[ok, 1])
    return inside


def region_world_box(
    polygon_uv: np.ndarray,
    intrinsics: CameraIntrinsics,
    X_WC: np.ndarray,
    z_min_W: float,
    z_max_W: float,
) -> tuple[np.ndarray, np.ndarray]:
    """World-frame axis-aligned box ``(lo_W, hi_W)`` bounding an image region lifted into 3D.

    The rays from the camera centre through each corner of ``polygon_uv`` are intersected
    with the horizontal planes ``z_W = z_min_W`` (e.g. the bin floor) and ``z_W = z_max_W``
    (e.g. the bin rim); the box bounds those ``2M`` points. Everything the camera sees through
    the region between those heights lies inside the box (the region of a convex polygon is a
    convex frustum slice, whose extreme points are these intersections).

    Raises ValueError when a corner ray does not reach a plane in front of the camera (ray
    parallel to the plane, or the plane behind the camera).
    """
    polygon = _as_points(polygon_uv, 2, "polygon_uv")
    X_WC = _as_pose(X_WC, "X_WC")
    if not (z_min_W < z_max_W):
        raise ValueError(f"z_min_W ({z_min_W}) must be below z_max_W ({z_max_W})")
    d_W = intrinsics.rays_C(polygon) @ X_WC[:3, :3].T  # (M, 3) ray directions in W
    o_W = X_WC[:3, 3]
    corners = []
    for z_plane in (z_min_W, z_max_W):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z_plane - o_W[2]) / d_W[:, 2]
        bad = ~np.isfinite(t) | (t <= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"the ray through polygon corner {i} (u={polygon[i, 0]:.1f}, v={polygon[i, 1]:.1f}) "
                f"does not meet the plane z_W={z_plane} in front of the camera (camera at z_W={o_W[2]:.3f})"
            )
        corners.append(o_W + t[:, None] * d_W)
    pts = np.vstack(corners)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    lo[2], hi[2] = z_min_W, z_max_W  # exact, not rounded through the ray maths
    return lo, hi


def column_polygon(
    polygon_uv: np.ndarray,
    depth_C: float,
    intrinsics: CameraIntrinsics,
    X_WC: np.ndarray,
    z_min_W: float,
    z_max_W: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The vertical world column under an image region, and that column's image.

    ``polygon_uv`` (M, 2) is lifted at the z-depth ``depth_C`` (m, e.g. the object's top
    surface seen in the region): its world ``x, y`` are the column's footprint. The column
    is the footprint from ``z_W = z_min_W`` (the bin floor) to ``z_W = z_max_W`` (the rim);
    its image is the convex hull of its 2M projected corners. A region drawn on an
    object's top face thus reaches the object's visible sides below that face, which
    perspective puts beside the face in the image.

    Returns ``(footprint_xy (M, 2), column_uv (K, 2))``. Raises ValueError for a
    non-positive depth or a column corner behind the camera.
    """
    polygon = _as_points(polygon_uv, 2, "polygon_uv")
    X_WC = _as_pose(X_WC, "X_WC")
    if not depth_C > 0:
        raise ValueError(f"depth_C must be > 0, found {depth_C}")
    if not (z_min_W < z_max_W):
        raise ValueError(f"z_min_W ({z_min_W}) must be below z_max_W ({z_max_W})")
    footprint = transform_points(X_WC, backproject(polygon[:, 0], polygon[:, 1], depth_C, intrinsics))[:, :2]
    corners_W = np.vstack([np.column_stack([footprint, np.full(len(footprint), z)]) for z in (z_min_W, z_max_W)])
    uv = project(transform_points(invert_pose(X_WC), corners_W), intrinsics)
    if not np.isfinite(uv).all():
        raise ValueError("a corner of the column lies behind the camera")
    hull = shapely.MultiPoint(uv).convex_hull
    return footprint, np.asarray(hull.exterior.coords)[:-1] if hull.geom_type == "Polygon" else polygon
