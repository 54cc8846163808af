"""Grasp rectangles in image pixels: an array-backed container and its exact geometry.

A grasp rectangle is ``(cx, cy, theta, w, h)`` in pixels, with x to the right and y down
(image coordinates, a pixel's centre at integer coordinates):

- ``(cx, cy)``: the centre;
- ``theta``: the angle of the gripper's closing direction, ``atan2(dy, dx)`` of the first
  Cornell edge (corner 0 -> corner 1), wrapped to ``[-pi/2, pi/2)``. A rectangle is the same
  grasp when turned by pi, so ``theta`` is only defined modulo pi;
- ``w``: the opening width, the length of the closing-direction edge (0 -> 1);
- ``h``: the jaw size, the length of the edge across it (1 -> 2).

Many rectangles live in one ``(N, 5)`` float64 array inside :class:`GraspRects` (the shape of
graspnetAPI's ``GraspGroup``, without its argument guessing: every constructor takes exactly
one kind of input). Imports numpy and shapely only.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Literal

import numpy as np
import shapely

__all__ = ["GraspRects", "wrap_angle", "apply_affine_to_points", "as_affine3x3"]

KeepRule = Literal["center", "inside", "all"]


def wrap_angle(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles (radians) to ``[-pi/2, pi/2)``, the range of a grasp's closing direction.

    The result is guarded so that rounding in ``np.mod`` (e.g. of ``-1e-20``) never yields
    ``+pi/2``, which lies outside the half-open range.
    """
    wrapped = np.mod(np.asarray(theta, dtype=np.float64) + np.pi / 2, np.pi) - np.pi / 2
    return np.where(wrapped >= np.pi / 2, wrapped - np.pi, wrapped)


def as_affine3x3(A: np.ndarray) -> np.ndarray:
    """Return an affine map of image pixels as a (3, 3) float64 matrix.

    Accepts a (2, 3) matrix ``[[a, b, tx], [c, d, ty]]`` or a (3, 3) one whose last row is
    ``[0, 0, 1]``; anything else (a projective matrix, a wrong shape) is a ``ValueError``.
    """
    A = np.asarray(A, dtype=np.float64)
    if A.shape == (2, 3):
        A = np.vstack([A, [0.0, 0.0, 1.0]])
    elif A.shape != (3, 3):
        raise ValueError(f"affine map must have shape (2, 3) or (3, 3), found {A.shape}")
    if not np.allclose(A[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"affine map's last row must be [0, 0, 1], found {A[2].tolist()}")
    if not np.all(np.isfinite(A)):
        raise ValueError("affine map contains NaN or infinite entries")
    return A


def apply_affine_to_points(A: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points ``(..., 2)`` in pixels through the affine map ``A`` ((2, 3) or (3, 3))."""
    A = as_affine3x3(A)
    points = np.asarray(points, dtype=np.float64)
    return points @ A[:2, :2].T + A[:2, 2]


class GraspRects:
    """N grasp rectangles as one read-only ``(N, 5)`` float64 array ``(cx, cy, theta, w, h)``.

    ``GraspRects(array)`` takes an ``(N, 5)`` or ``(5,)`` array-like, wraps ``theta`` to
    ``[-pi/2, pi/2)`` and copies it; the stored array is read-only so that a container shared
    between a dataset, an augmentation and a metric can never change under another user.
    Widths and heights must be finite and non-negative (a ``ValueError`` says which row is
    not).
    """

    __slots__ = ("_array",)

    def __init__(self, array: np.ndarray | Sequence[float] | Sequence[Sequence[float]]):
        try:
            arr = np.array(array, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"GraspRects expects an (N, 5) array of numbers (cx, cy, theta, w, h), found "
                f"{type(array).__name__} that is not one ({exc})"
            ) from None
        if arr.ndim == 1 and arr.shape == (5,):
            arr = arr[None, :]
        if arr.ndim == 1 and arr.shape == (0,):
            arr = arr.reshape(0, 5)
        if arr.ndim != 2 or arr.shape[1] != 5:
            raise ValueError(
                f"GraspRects expects an (N, 5) array of (cx, cy, theta, w, h), found shape {arr.shape}"
            )
        bad = ~np.all(np.isfinite(arr), axis=1)
        if bad.any():
            raise ValueError(
                f"GraspRects: {int(bad.sum())} row(s) with NaN or infinite values, first at row "
                f"{int(np.flatnonzero(bad)[0])}: {arr[bad][0].tolist()}"
            )
        negative = (arr[:, 3] < 0) | (arr[:, 4] < 0)
        if negative.any():
            row = int(np.flatnonzero(negative)[0])
            raise ValueError(
                f"GraspRects: width and height must be >= 0, found w={arr[row, 3]}, "
                f"h={arr[row, 4]} at row {row}"
            )
        arr[:, 2] = wrap_angle(arr[:, 2])
        arr.flags.writeable = False
        self._array = arr

    # ----------------------------------------------------------------- construction
    @classmethod
    def empty(cls) -> GraspRects:
        """No rectangles: an ``(0, 5)`` array."""
        return cls(np.zeros((0, 5)))

    @classmethod
    def concat(cls, parts: Iterable[GraspRects]) -> GraspRects:
        """Concatenate several containers in order (an empty iterable gives ``empty()``)."""
        arrays = [p.array for p in parts]
        if not arrays:
            return cls.empty()
        return cls(np.concatenate(arrays, axis=0))

    @classmethod
    def from_corners(cls, corners: np.ndarray) -> GraspRects:
        """Rectangles from corners ``(N, 4, 2)`` (or ``(4, 2)``) in the Cornell order.

        The Cornell order: corner 0 -> 1 runs along the gripper's closing direction, 1 -> 2
        across it, then 2 -> 3 and 3 -> 0 back. Either winding (clockwise or not) is accepted;
        Cornell files use both.

        Exact for true rectangles. Hand-labelled corners are only nearly rectangular, so each
        quantity averages the two opposite edges that define it:

        - centre = mean of the four corners;
        - closing vector ``u = ((c1 - c0) + (c2 - c3)) / 2``, ``theta = atan2(u_y, u_x)``;
        - ``w = (|c1 - c0| + |c2 - c3|) / 2``, ``h = (|c2 - c1| + |c3 - c0|) / 2``.

        For a parallelogram (e.g. a rectangle under a non-uniform scale) the two opposite
        edges are equal, so this keeps the closing edge exactly and the jaw edge's length.
        """
        c = np.asarray(corners, dtype=np.float64)
        if c.shape == (4, 2):
            c = c[None]
        if c.ndim != 3 or c.shape[1:] != (4, 2):
            raise ValueError(f"corners must have shape (N, 4, 2), found {c.shape}")
        if c.shape[0] == 0:
            return cls.empty()
        center = c.mean(axis=1)
        e01 = c[:, 1] - c[:, 0]
        e12 = c[:, 2] - c[:, 1]
        e32 = c[:, 2] - c[:, 3]
        e03 = c[:, 3] - c[:, 0]
        u = (e01 + e32) / 2
        theta = np.arctan2(u[:, 1], u[:, 0])
        w = (np.linalg.norm(e01, axis=1) + np.linalg.norm(e32, axis=1)) / 2
        h = (np.linalg.norm(e12, axis=1) + np.linalg.norm(e03, axis=1)) / 2
        return cls(np.column_stack([center, theta, w, h]))

    # ----------------------------------------------------------------- array access
    @property
    def array(self) -> np.ndarray:
        """The read-only ``(N, 5)`` float64 array ``(cx, cy, theta, w, h)``."""
        return self._array

    @property
    def cx(self) -> np.ndarray:
        return self._array[:, 0]

    @property
    def cy(self) -> np.ndarray:
        return self._array[:, 1]

    @property
    def theta(self) -> np.ndarray:
        return self._array[:, 2]

    @property
    def w(self) -> np.ndarray:
        return self._array[:, 3]

    @property
    def h(self) -> np.ndarray:
        return self._array[:, 4]

    @property
    def centers(self) -> np.ndarray:
        """Centres ``(N, 2)`` as ``(cx, cy)``."""
        return self._array[:, :2]

    def __len__(self) -> int:
        return self._array.shape[0]

    def __getitem__(self, index: int | slice | np.ndarray | Sequence[int]) -> GraspRects:
        """Select rectangles; an int gives a container of one (never a bare row)."""
        if isinstance(index, (int, np.integer)):
            n = len(self)
            if not -n <= int(index) < n:
                raise IndexError(f"GraspRects index {int(index)} out of range for {n} rectangles")
            return GraspRects(self._array[int(index)][None])
        if isinstance(index, slice):
            return GraspRects(self._array[index])
        idx = np.asarray(index)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise IndexError(f"boolean mask of shape {idx.shape} for {len(self)} rectangles")
            return GraspRects(self._array[idx])
        if idx.size == 0:
            return GraspRects.empty()
        if not np.issubdtype(idx.dtype, np.integer) or idx.ndim != 1:
            raise IndexError(
                f"GraspRects index must be an int, slice, boolean mask or 1-D int array, "
                f"found dtype {idx.dtype} with shape {idx.shape}"
            )
        return GraspRects(self._array[idx])

    def __iter__(self):
        """Iterate over single-rectangle containers."""
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        if len(self) <= 3:
            rows = ", ".join(
                f"({r[0]:.1f}, {r[1]:.1f}, {np.degrees(r[2]):.1f}deg, {r[3]:.1f}, {r[4]:.1f})"
                for r in self._array
            )
            return f"GraspRects(n={len(self)}: {rows})"
        return f"GraspRects(n={len(self)})"

    # ----------------------------------------------------------------- geometry
    def corners(self) -> np.ndarray:
        """Corners ``(N, 4, 2)`` in the Cornell order: 0 -> 1 along the closing direction.

        With ``u = (cos theta, sin theta)`` and ``v = (-sin theta, cos theta)`` (``u`` turned
        by +90 degrees in image coordinates): ``c0 = c - w/2 u - h/2 v``, ``c1 = c0 + w u``,
        ``c2 = c1 + h v``, ``c3 = c0 + h v``. ``from_corners(corners())`` gives back the same
        ``(cx, cy, theta, w, h)`` to rounding.
        """
        a = self._array
        cos, sin = np.cos(a[:, 2]), np.sin(a[:, 2])
        u = np.stack([cos, sin], axis=1) * (a[:, 3:4] / 2)
        v = np.stack([-sin, cos], axis=1) * (a[:, 4:5] / 2)
        c = a[:, :2]
        return np.stack([c - u - v, c + u - v, c + u + v, c - u + v], axis=1)

    def areas(self) -> np.ndarray:
        """Areas ``w * h`` in square pixels, ``(N,)``."""
        return self.w * self.h

    def polygons(self) -> list[shapely.Polygon]:
        """One shapely polygon per rectangle (for plotting or ad-hoc geometry)."""
        return list(self.polygon_array())

    def polygon_array(self) -> np.ndarray:
        """The rectangles as a numpy object array of shapely polygons, ``(N,)``.

        The form shapely 2's vectorised functions (``shapely.intersection``, ``area``) take.
        """
        if len(self) == 0:
            return np.empty(0, dtype=object)
        return shapely.polygons(self.corners())

    def transformed(self, A: np.ndarray) -> GraspRects:
        """The rectangles under an affine map ``A`` ((2, 3) or (3, 3)) of image pixels.

        The corners are mapped and refitted with :meth:`from_corners`. For maps made of
        rotations, uniform scales, translations and reflections the result is exact. A
        non-uniform scale (or a shear) turns a rectangle into a parallelogram; the refit
        keeps its centre, its closing edge (direction and length ``w``) exactly and the
        length of its jaw edge as ``h``, and squares the corners, so the result is the
        rectangle with the same closing edge and jaw length, not the same polygon.
        """
        if len(self) == 0:
            return GraspRects.empty()
        return GraspRects.from_corners(apply_affine_to_points(A, self.corners()))

    def translated(self, dx: float, dy: float) -> GraspRects:
        """The rectangles moved by ``(dx, dy)`` pixels."""
        arr = self._array.copy()
        arr[:, 0] += dx
        arr[:, 1] += dy
        return GraspRects(arr)

    def frame_mask(self, size: tuple[int, int], keep: KeepRule = "center") -> np.ndarray:
        """Which rectangles count as inside an image of ``size = (width, height)``.

        The frame is ``[-0.5, width - 0.5] x [-0.5, height - 0.5]`` (pixel centres at
        integers). ``keep`` is the out-of-frame rule:

        - ``"center"``: the centre lies in the frame (a grasp is still locatable when its
          rectangle sticks out, the usual rule after a crop);
        - ``"inside"``: all four corners lie in the frame;
        - ``"all"``: every rectangle is kept.
        """
        width, height = size
        lo = np.array([-0.5, -0.5])
        hi = np.array([width - 0.5, height - 0.5])
        if keep == "all":
            return np.ones(len(self), dtype=bool)
        if keep == "center":
            c = self.centers
            return np.all((c >= lo) & (c <= hi), axis=1)
        if keep == "inside":
            c = self.corners()
            return np.all((c >= lo) & (c <= hi), axis=(1, 2))
        raise ValueError(f"keep must be 'center', 'inside' or 'all', found {keep!r}")

    def cropped(
        self, x0: float, y0: float, width: int, height: int, keep: KeepRule = "center"
    ) -> GraspRects:
        """The rectangles in the coordinates of the crop window with top-left pixel
        ``(x0, y0)`` and size ``width x height``: a translation by ``(-x0, -y0)``, then the
        out-of-frame rule ``keep`` of :meth:`frame_mask` (by default, rectangles whose centre
        leaves the window are dropped; rectangles that only stick out are kept unclipped).
        """
        moved = self.translated(-x0, -y0)
        return moved[moved.frame_mask((width, height), keep)]

    def allclose(self, other: GraspRects, atol: float = 1e-9) -> bool:
        """True when both hold the same rectangles in the same order, theta compared modulo pi."""
        if len(self) != len(other):
            return False
        a, b = self._array, other.array
        dtheta = np.abs(wrap_angle(a[:, 2] - b[:, 2]))
        return bool(
            np.allclose(a[:, [0, 1, 3, 4]], b[:, [0, 1, 3, 4]], atol=atol, rtol=0)
            and np.all(dtheta <= atol)
        )
