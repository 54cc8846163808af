"""Rendering and point clouds of one bin: RGB + depth -> cropped, downsampled cloud with normals.

Two steps, so that a method can decide which pixels become a cloud:

- :func:`look` renders the camera that watches a bin (a :class:`BinView`: images and the
  camera model), nothing more;
- :func:`view_cloud` back-projects the view's depth -- every pixel, or only those of a
  ``pixel_mask`` such as a detector's region -- keeps the points inside the bin's interior
  (walls cut away with a small margin; heights bounded by the floor and the rim), then
  downsamples and estimates normals. :func:`object_points` is its cheap cousin (every
  ``stride``-th pixel, no downsampling, no normals) for "is the object here, how large".

The numpy part (:func:`cloud_from_depth`) goes through ``fvitgrasp.geometry`` only and works
the same for a real camera. :func:`observe_bin` does both steps for the whole bin.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from fvitgrasp.geometry.camera import (CameraIntrinsics, backproject, column_polygon, depth_to_points_C,
                                      points_in_polygon, transform_points)
from fvitgrasp.geometry.pointcloud import crop_box, estimate_normals, voxel_downsample
from fvitgrasp.sim.scenario import BinSpec, CameraSpec


@dataclass
class CloudSettings:
    """Point-cloud processing: voxel edge (m), neighbours for normals, crop margins (m) from
    the walls and above the floor, and how far above the rim the crop reaches (m): an object
    may stand taller than the bin is deep (a cracker box on end reaches the rim, its top face
    a few millimetres above it; cropped at the rim, its cloud had the side faces only)."""

    voxel_size: float = 0.005
    normal_neighbours: int = 20
    wall_margin: float = 0.008
    floor_margin: float = 0.004
    above_rim: float = 0.05


@dataclass
class BinObservation:
    """One camera's view of one bin and the object's whole cloud in world, built from it."""

    view: BinView
    p_W: np.ndarray        # (N, 3) cropped, downsampled
    n_W: np.ndarray        # (N, 3) unit normals towards the camera
    n_points_raw: int      # points in the crop before downsampling
    pixels_in_crop: np.ndarray  # (n_points_raw,) flat indices v * W + u of those points' pixels


def intrinsics_of(spec: CameraSpec) -> CameraIntrinsics:
    """The pinhole intrinsics the station's sensor for ``spec`` uses."""
    f = spec.focal_length()
    return CameraIntrinsics(spec.width, spec.height, f, f, spec.width / 2 - 0.5, spec.height / 2 - 0.5)


def bin_interior_box(spec: BinSpec, wall_margin: float, floor_margin: float,
                     above_rim: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World-axis-aligned box (lo, hi) around the bin's interior, shrunk by the margins, its
    top ``above_rim`` above the rim (inside the walls nothing but the object is there).

    The bin's interior box is mapped through X_WB; for bins yawed by multiples of 90 degrees
    (the default layout) the result is exact.
    """
    sx, sy, sz = np.asarray(spec.inner_size, dtype=float) / 2
    sx, sy = sx - wall_margin, sy - wall_margin
    z0, z1 = spec.floor_height + floor_margin, spec.floor_height + 2 * sz + above_rim
    corners_B = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (z0, z1)])
    corners_W = transform_points(spec.X_WB(), corners_B)
    return corners_W.min(axis=0), corners_W.max(axis=0)


def cloud_from_depth(depth: np.ndarray, intrinsics: CameraIntrinsics, X_WC: np.ndarray,
                     lo_W: np.ndarray, hi_W: np.ndarray, settings: CloudSettings,
                     depth_range: tuple[float, float] = (0.0, np.inf)):
    """Depth image -> world points inside [lo_W, hi_W], voxel-downsampled, with normals.

    Returns (p_W (N,3), n_W (N,3), n_points_in_crop). With fewer than 3 points left the
    normals array is empty (N = 0 or the few points) and callers treat the bin as empty.
    """
    p_C, _ = depth_to_points_C(depth, intrinsics, depth_range[0], depth_range[1])
    return cloud_from_points(transform_points(X_WC, p_C), X_WC, lo_W, hi_W, settings)


def cloud_from_points(p_W: np.ndarray, X_WC: np.ndarray, lo_W: np.ndarray, hi_W: np.ndarray,
                      settings: CloudSettings):
    """World points -> those inside [lo_W, hi_W], voxel-downsampled, with normals towards
    the camera at X_WC (see :func:`cloud_from_depth`)."""
    return cloud_from_cropped(p_W[crop_box(p_W, lo_W, hi_W)], X_WC, settings)


def cloud_from_cropped(p_W: np.ndarray, X_WC: np.ndarray, settings: CloudSettings):
    """Points already inside the bin's box -> voxel-downsampled, with normals towards the
    camera at X_WC: ``(p_W, n_W, n_points_in_crop)`` (see :func:`cloud_from_depth`)."""
    n_raw = len(p_W)
    if n_raw == 0:
        return p_W, np.zeros((0, 3)), 0
    p_W = voxel_downsample(p_W, settings.voxel_size)
    if len(p_W) < 3:
        return p_W, np.zeros((len(p_W), 3)), n_raw
    n_W = estimate_normals(p_W, settings.normal_neighbours, viewpoint_W=X_WC[:3, 3])
    return p_W, n_W, n_raw


@dataclass
class BinView:
    """One camera's rendered view of one bin: what every grasp method starts from."""

    bin_name: str
    camera_name: str
    rgb: np.ndarray        # (H, W, 3) uint8
    depth: np.ndarray      # (H, W) float32, metres, inf/0 invalid
    intrinsics: CameraIntrinsics
    X_WC: np.ndarray       # (4, 4)
    crop_lo_W: np.ndarray  # the bin's interior box (floor to a little above the rim), shrunk by the margins
    crop_hi_W: np.ndarray
    depth_range: tuple[float, float] = (0.0, np.inf)
    # the sparse object points of :func:`object_points`, once the caller has them (every
    # method's look computes them): the whole object's extent and centre, at no extra cost
    object_points_W: np.ndarray | None = None


def look(station, context, bin_name: str, settings: CloudSettings | None = None) -> BinView:
    """Render the camera that watches ``bin_name`` (no point cloud yet)."""
    settings = settings or CloudSettings()
    scenario = station.scenario
    spec = scenario.camera_for_bin(bin_name)
    rgb, depth = render(station, context, spec.name)
    lo, hi = bin_interior_box(scenario.bin(bin_name), settings.wall_margin, settings.floor_margin, settings.above_rim)
    return BinView(bin_name, spec.name, rgb, depth, intrinsics_of(spec), spec.X_WC(), lo, hi,
                   tuple(spec.depth_range))


def object_points(view: BinView, stride: int = 2) -> np.ndarray:
    """World points (N, 3) of every ``stride``-th pixel (in u and v) that lie inside the
    bin's interior: no downsampling, no normals. Enough to tell whether the bin holds the
    object and how large it is, at a fraction of a cloud's cost.

    Every method's look computes them, so they are lifted along the camera's world rays
    (fixed for a camera: cached, :func:`_world_rays`), ``p_W = p_WC + z * r_W``, height
    first: the floor, most of the pixels, is cut before anything else is computed for it."""
    d = np.asarray(view.depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    K, X = view.intrinsics, np.asarray(view.X_WC, dtype=float)
    if d.shape != (K.height, K.width):
        raise ValueError(f"depth image of camera {view.camera_name!r} has shape {d.shape} but its "
                         f"intrinsics are {K.width}x{K.height} (WxH)")
    z = d[::stride, ::stride].ravel()
    lo_d, hi_d = view.depth_range
    rays_W = _world_rays(K.width, K.height, K.fx, K.fy, K.cx, K.cy, stride, X.tobytes())
    with np.errstate(invalid="ignore"):
        height = X[2, 3] + z * rays_W[2]
        keep = np.flatnonzero(np.isfinite(z) & (z > 0) & (z >= lo_d) & (z <= hi_d)
                              & (height >= view.crop_lo_W[2]) & (height <= view.crop_hi_W[2]))
    p_W = X[:3, 3] + z[keep, None] * rays_W[:, keep].T
    return p_W[crop_box(p_W, view.crop_lo_W, view.crop_hi_W)]


@functools.lru_cache(maxsize=8)
def _world_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float, stride: int,
                X_WC_bytes: bytes) -> np.ndarray:
    """(3, n) world directions of every ``stride``-th pixel's ray (row-major), scaled so that
    ``p_W = p_WC + z * ray`` for a pixel at z-depth ``z``. Read-only: it is shared."""
    X_WC = np.frombuffer(X_WC_bytes, dtype=float).reshape(4, 4)
    v, u = np.mgrid[0:height:stride, 0:width:stride]
    rays_C = backproject(u.ravel(), v.ravel(), np.ones(u.size), CameraIntrinsics(width, height, fx, fy, cx, cy))
    rays = np.ascontiguousarray(X_WC[:3, :3] @ rays_C.T)
    rays.flags.writeable = False
    return rays


def polygon_pixels(polygons_uv, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(u, v)`` (int arrays) of the image pixels whose centres fall inside
    any of ``polygons_uv`` (each (M, 2), e.g. a grown grasp rectangle), clipped to the image.
    Only each polygon's bounding box is visited, so the cost follows the region's size."""
    us, vs = [], []
    for poly in polygons_uv:
        poly = np.asarray(poly, dtype=float)
        if len(poly) < 3 or not np.isfinite(poly).all():
            continue
        u0, v0 = np.maximum(np.floor(poly.min(axis=0)).astype(int), 0)
        u1, v1 = np.minimum(np.ceil(poly.max(axis=0)).astype(int), [width - 1, height - 1])
        if u1 < u0 or v1 < v0:
            continue
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        uu, vv = uu.ravel(), vv.ravel()
        inside = points_in_polygon(poly, uu, vv)
        us.append(uu[inside])
        vs.append(vv[inside])
    if not us:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    if len(us) == 1:  # one polygon's pixels are distinct and already in row-major order
        return us[0], vs[0]
    flat = np.unique(np.concatenate(vs) * width + np.concatenate(us))
    return flat % width, flat // width


def valid_depth(view: BinView, z: np.ndarray) -> np.ndarray:
    """Mask of the depths ``z`` (m, sampled from ``view.depth``) that are measurements: finite,
    positive and inside the camera's depth range."""
    lo_d, hi_d = view.depth_range
    return np.isfinite(z) & (z > 0) & (z >= lo_d) & (z <= hi_d)


def region_columns(view: BinView, polygons_uv, top_quantile: float = 0.25, above_object: float = 0.01):
    """Each image region (e.g. a grown grasp rectangle) as the image of the world column
    under it, from the bin's floor up to ``above_object`` over the highest of the look's
    object points (:attr:`BinView.object_points_W`; without them, the crop's top), at most
    the crop's top (:func:`fvitgrasp.geometry.camera.column_polygon`). Nothing but air lies
    above the object, and a lower column has a smaller image: fewer pixels to lift.

    The footprint is the region lifted at the ``top_quantile`` of its pixels' valid depths
    (the nearest quarter by default: the object's top, when the object fills a quarter of
    the region; the floor otherwise, a larger footprint). Returns ``(polygons_uv,
    footprints_xy)``; a region without a valid depth stays as it is, and then
    ``footprints_xy`` is None (nothing to crop to).
    """
    H, W = view.depth.shape[:2]
    top = float(view.crop_hi_W[2])
    pts = view.object_points_W
    if pts is not None and len(pts):
        top = min(top, float(np.max(pts[:, 2])) + above_object)
    polygons, footprints = [], []
    for poly in polygons_uv:
        u, v = polygon_pixels([poly], W, H)
        z = np.asarray(view.depth)[v, u].astype(float)
        z = z[valid_depth(view, z)]
        if len(z) == 0:
            polygons.append(np.asarray(poly, dtype=float))
            footprints.append(None)
            continue
        footprint, column = column_polygon(poly, float(np.quantile(z, top_quantile)), view.intrinsics,
                                           view.X_WC, float(view.crop_lo_W[2]), top)
        polygons.append(column)
        footprints.append(footprint)
    return polygons, (None if any(f is None for f in footprints) else footprints)


def view_cloud(view: BinView, settings: CloudSettings | None = None,
               pixels: tuple[np.ndarray, np.ndarray] | None = None,
               footprints_xy=None) -> tuple[np.ndarray, np.ndarray, int]:
    """The view's cloud in world: ``(p_W, n_W, n_points_in_crop)``.

    ``pixels`` ``(u, v)`` limits the back-projection to those pixels (the hybrid method's
    detected region): only they are lifted, cropped (heights bounded by the bin's floor and
    rim), downsampled and given normals. ``None``: the whole image. ``footprints_xy`` (a
    list of (M, 2) world ``x, y`` polygons, see :func:`region_columns`) further keeps only
    the lifted points above one of them.
    """
    settings = settings or CloudSettings()
    if pixels is None:
        return cloud_from_cropped(crop_to_bin(view)[0], view.X_WC, settings)
    u, v = (np.asarray(a, dtype=int) for a in pixels)
    z = np.asarray(view.depth)[v, u].astype(float)
    ok = valid_depth(view, z)
    p_W = transform_points(view.X_WC, backproject(u[ok], v[ok], z[ok], view.intrinsics))
    if footprints_xy is not None:
        above = np.zeros(len(p_W), dtype=bool)
        for fp in footprints_xy:
            above |= points_in_polygon(fp, p_W[:, 0], p_W[:, 1])
        p_W = p_W[above]
    return cloud_from_points(p_W, view.X_WC, view.crop_lo_W, view.crop_hi_W, settings)


def render(station, context, camera_name: str) -> tuple[np.ndarray, np.ndarray]:
    """Render camera ``camera_name`` of the station at ``context``: (rgb uint8 HxWx3, depth HxW)."""
    rgb = station.diagram.GetOutputPort(f"{camera_name}.rgb").Eval(context).data[:, :, :3].copy()
    depth = station.diagram.GetOutputPort(f"{camera_name}.depth").Eval(context).data[:, :, 0].copy()
    return rgb, depth


def crop_to_bin(view: BinView) -> tuple[np.ndarray, np.ndarray]:
    """``(p_W, pixels)``: the world points of the view's valid depth pixels that lie in its
    bin's interior box, and their flat pixel indices ``v * W + u``. One back-projection of
    the whole image serves both the cloud and the object's mask (a dataset scene needs both;
    lifting the image twice was ~40 ms of a scene on a 2-core CPU)."""
    p_C, pixels = depth_to_points_C(view.depth, view.intrinsics, view.depth_range[0], view.depth_range[1])
    p_W = transform_points(view.X_WC, p_C)
    inside = crop_box(p_W, view.crop_lo_W, view.crop_hi_W)
    return p_W[inside], pixels[inside]


def observe_bin(station, context, bin_name: str, settings: CloudSettings | None = None) -> BinObservation:
    """Render the camera that watches ``bin_name`` and build the object's whole cloud in world
    (the same cloud as :func:`view_cloud` of the whole view)."""
    settings = settings or CloudSettings()
    view = look(station, context, bin_name, settings)
    p_in, pixels = crop_to_bin(view)
    p_W, n_W, n_raw = cloud_from_cropped(p_in, view.X_WC, settings)
    return BinObservation(view, p_W, n_W, n_raw, pixels)
