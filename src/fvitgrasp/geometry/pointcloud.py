"""Point-cloud operations for grasp search: crop, voxel downsample, PCA normals.

Clouds are plain ``(N, 3)`` float arrays (with per-point attributes as parallel ``(N, ...)``
arrays), in whatever frame the caller says; for grasping that is the world frame W.
Everything is vectorised (``np.unique`` for voxels, one ``cKDTree`` query plus one batched
``np.linalg.eigh`` for normals), so a 10^4-point cloud takes milliseconds.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["crop_box", "voxel_downsample", "estimate_normals", "estimate_normals_and_curvature"]


def _as_cloud(p: np.ndarray, name: str = "p") -> np.ndarray:
    arr = np.asarray(p, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be a point cloud of shape (N, 3), found {np.shape(p)}")
    return arr


def crop_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask (N,) of the points inside the axis-aligned box ``lo <= p <= hi`` (inclusive).

    Returns a mask rather than the points so normals, colours or pixel indices can be
    cropped with the same mask.
    """
    p = _as_cloud(p)
    lo = np.asarray(lo, dtype=float).reshape(-1)
    hi = np.asarray(hi, dtype=float).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"lo and hi must be 3-vectors, found shapes {np.shape(lo)} and {np.shape(hi)}")
    if np.any(lo > hi):
        raise ValueError(f"crop box is empty: lo {lo.tolist()} exceeds hi {hi.tolist()} on some axis")
    return np.all((p >= lo) & (p <= hi), axis=1)


def voxel_downsample(p: np.ndarray, voxel_size: float, *attrs: np.ndarray):
    """Replace all points in each cubic voxel of edge ``voxel_size`` by their centroid.

    The grid is anchored at the frame origin (voxel ``floor(p / voxel_size)``), so the same
    scene always gives the same voxels. Each attribute array (N, ...) given after the size,
    e.g. normals or colours, is averaged over the same voxels; integer attributes (uint8
    colours) are rounded back to their dtype. Averaged normals are *not* re-normalised: pass
    the points only and estimate normals afterwards, or normalise yourself.

    Returns the downsampled points (M, 3) when no attributes are given, otherwise a tuple
    ``(points, attr_1, ..., attr_k)``. Output voxels are in lexicographic order of their
    integer grid coordinates.
    """
    p = _as_cloud(p)
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive length, found {voxel_size!r}")
    for i, a in enumerate(attrs):
        if len(np.asarray(a)) != len(p):
            raise ValueError(f"attribute {i} has {len(np.asarray(a))} rows but the cloud has {len(p)} points")
    if len(p) == 0:
        empty = p.copy()
        return empty if not attrs else (empty, *(np.asarray(a)[:0].copy() for a in attrs))
    if not np.isfinite(p).all():
        raise ValueError("point cloud contains NaN or inf coordinates; filter invalid depth first")

    cells = np.floor(p / voxel_size).astype(np.int64)
    cells -= cells.min(axis=0)
    extent = cells.max(axis=0) + 1
    key = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    n_voxels = len(counts)

    def mean_per_voxel(values: np.ndarray) -> np.ndarray:
        flat = values.reshape(len(values), -1).astype(float)
        sums = np.column_stack(
            [np.bincount(inverse, weights=flat[:, j], minlength=n_voxels) for j in range(flat.shape[1])]
        )
        return (sums / counts[:, None]).reshape((n_voxels,) + values.shape[1:])

    p_down = mean_per_voxel(p)
    if not attrs:
        return p_down
    out = [p_down]
    for a in attrs:
        a = np.asarray(a)
        mean = mean_per_voxel(a)
        if np.issubdtype(a.dtype, np.integer):
            mean = np.rint(mean).astype(a.dtype)
        elif np.issubdtype(a.dtype, np.bool_):
            mean = mean >= 0.5
        out.append(mean)
    return tuple(out)


def estimate_normals(p: np.ndarray, k: int = 20, *, viewpoint_W: np.ndarray, workers: int = 1) -> np.ndarray:
    """Unit surface normals (N, 3) by PCA of each point's ``k`` nearest neighbours.

    For each point, the covariance of its neighbourhood (the point itself included) is
    decomposed with one batched symmetric eigensolve; the normal is the eigenvector of the
    smallest eigenvalue (the direction in which the local patch is thinnest). Its sign is
    then chosen so that it points towards ``viewpoint_W``: the camera position, a (3,)
    vector, or (N, 3) with one viewpoint per point when the cloud merges several cameras
    (pass each point's own camera, so each surface is oriented towards the camera that saw
    it). ``viewpoint_W`` must be in the same frame as ``p``. ``workers`` is passed to the
    k-d tree query (-1: all cores).
    """
    return estimate_normals_and_curvature(p, k, viewpoint_W=viewpoint_W, workers=workers)[0]


def estimate_normals_and_curvature(
    p: np.ndarray, k: int = 20, *, viewpoint_W: np.ndarray, workers: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`estimate_normals` plus each patch's *surface variation* (N,),
    ``lambda_min / (lambda_0 + lambda_1 + lambda_2)`` of the same covariance (Pauly et al.):
    about 0 on a flat or gently curved patch, up to 1/3 for an isotropic blob, and
    0.05-0.1 on a box's edge, where PCA blends the two faces into a bisecting normal that no
    real surface has. Grasp scoring uses it to distrust such normals.
    """
    p = _as_cloud(p)
    n = len(p)
    if n < 3:
        raise ValueError(f"need at least 3 points to estimate normals, found {n}")
    if int(k) != k or k < 3:
        raise ValueError(f"k must be an integer >= 3 (neighbours including the point), found {k!r}")
    k = min(int(k), n)
    view = np.asarray(viewpoint_W, dtype=float)
    if view.shape not in ((3,), (n, 3)):
        raise ValueError(f"viewpoint_W must have shape (3,) or ({n}, 3), found {view.shape}")

    _, idx = cKDTree(p).query(p, k=k, workers=workers)
    patches = p[idx]  # (N, k, 3)
    centred = patches - patches.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / k
    vals, vecs = np.linalg.eigh(cov)  # eigenvalues ascending
    normals = vecs[:, :, 0]
    flip = np.einsum("ni,ni->n", normals, view - p) < 0
    normals[flip] *= -1.0
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    total = vals.sum(axis=1)
    curvature = np.where(total > 0, np.clip(vals[:, 0], 0.0, None) / np.where(total > 0, total, 1.0), 0.0)
    return normals, curvature
