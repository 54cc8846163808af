"""Joint image + rectangle augmentation through one affine map.

Every geometric change of a sample (crop, resize, rotation, translation, zoom) is one
(3, 3) matrix ``A`` that maps source-image pixels to output pixels (x right, y down, pixel
centres at integer coordinates, as :mod:`fvitgrasp.geometry.rects` uses). The same ``A``
warps the image (Pillow's affine resampling) and maps the rectangles
(:meth:`GraspRects.transformed`), so image and labels cannot drift apart.

- :func:`center_crop_affine`: the deterministic map for evaluation and inference: a crop
  centred in the *image* (never on the labels), resized to the model's input; or centred
  on a given point (a zoom model's crop about a first stage's prediction).
- :func:`random_affine`: the training map: the same crop, jittered by a random
  rotation about the crop centre, a translation of the crop window and a zoom.
- :func:`apply_affine`: warp an image and its rectangles with a map.

A crop to a different aspect ratio than the output would scale non-uniformly; rectangles
are then refitted (see :meth:`GraspRects.transformed`). The defaults keep aspect ratios.
"""

from __future__ import annotations

import math

import numpy as np

from fvitgrasp.geometry.rects import GraspRects, KeepRule, as_affine3x3

__all__ = [
    "center_crop_affine",
    "random_affine",
    "apply_affine",
    "warp_image",
    "translation",
    "rotation",
    "scaling",
]


def translation(tx: float, ty: float) -> np.ndarray:
    """(3, 3) map ``p -> p + (tx, ty)``."""
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def rotation(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about the origin by ``angle_rad`` (in image axes, y down: clockwise on screen)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def scaling(sx: float, sy: float | None = None) -> np.ndarray:
    """(3, 3) scale about the origin."""
    return np.diag([sx, sx if sy is None else sy, 1.0])


def _size(value, name: str) -> tuple[float, float]:
    try:
        w, h = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (width, height), found {value!r}") from None
    if not (w > 0 and h > 0):
        raise ValueError(f"{name} must have positive entries, found {value!r}")
    return w, h


def _centre(size: tuple[float, float]) -> tuple[float, float]:
    """Centre of an image of ``size``: pixels span ``[-0.5, W - 0.5]``."""
    return (size[0] - 1) / 2, (size[1] - 1) / 2


def _default_crop(image_size: tuple[float, float], out_size: tuple[float, float]) -> tuple[float, float]:
    """The largest centred crop with the output's aspect ratio."""
    scale = min(image_size[0] / out_size[0], image_size[1] / out_size[1])
    return out_size[0] * scale, out_size[1] * scale


def _crop_centre(image: tuple[float, float], centre) -> tuple[float, float]:
    if centre is None:
        return _centre(image)
    try:
        x, y = (float(v) for v in centre)
    except (TypeError, ValueError):
        raise ValueError(f"centre must be (x, y) in source pixels, found {centre!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"centre must be finite, found {centre!r}")
    return x, y


# Where a model's input crop is centred: "image" (the scene's centre: a detector on its own)
# or "grasp" (about a grasp: a zoom model that refines a first stage's prediction, trained
# on crops about a random positive shifted by the augmentation's translation).
CROP_CENTRES = ("image", "grasp")


def center_crop_affine(
    image_size: tuple[int, int], crop_size: tuple[int, int], out_size: tuple[int, int],
    centre: tuple[float, float] | None = None,
) -> np.ndarray:
    """(3, 3) map: crop ``crop_size = (cw, ch)`` centred in an image of ``image_size = (W, H)``
    (or on ``centre = (x, y)``, source pixels), resized to ``out_size = (w, h)``.

    The crop window's edges land on the output's edges: the source x range
    ``[Cx - cw/2, Cx + cw/2]`` (``Cx = (W - 1) / 2`` by default) goes to ``[-0.5, w - 0.5]``.
    Deterministic and independent of any label, so it is the evaluation/inference map; a
    window reaching past the image is filled with black when warped.
    """
    image = _size(image_size, "image_size")
    crop = _size(crop_size, "crop_size")
    out = _size(out_size, "out_size")
    ci, co = _crop_centre(image, centre), _centre(out)
    return translation(*co) @ scaling(out[0] / crop[0], out[1] / crop[1]) @ translation(-ci[0], -ci[1])


def random_affine(
    rng: np.random.Generator,
    image_size: tuple[int, int],
    out_size: tuple[int, int],
    max_rotation_deg: float = 180.0,
    max_translation_px: float = 0.0,
    zoom_range: tuple[float, float] = (1.0, 1.0),
    crop_size: tuple[int, int] | None = None,
    centre: tuple[float, float] | None = None,
) -> np.ndarray:
    """A random (3, 3) training map: the crop of :func:`center_crop_affine`, jittered.

    Draws, from ``rng`` in this order: a rotation angle uniform in
    ``[-max_rotation_deg, max_rotation_deg]`` about the crop centre, a translation of the
    crop window uniform in ``[-max_translation_px, max_translation_px]`` on each axis
    (source pixels), and a zoom factor uniform in ``zoom_range`` (> 1 magnifies).
    ``crop_size`` defaults to the largest centred crop with the output's aspect ratio (so
    with ``image_size == out_size`` the map is a pure jitter about the image centre);
    ``centre`` moves the crop from the image's centre to that point (source pixels).

    ``A = T(c_out) S_crop Z R(phi) T(-(c_img + t))``.
    """
    image = _size(image_size, "image_size")
    out = _size(out_size, "out_size")
    crop = _default_crop(image, out) if crop_size is None else _size(crop_size, "crop_size")
    zmin, zmax = (float(z) for z in zoom_range)
    if not 0 < zmin <= zmax:
        raise ValueError(f"zoom_range must be (low, high) with 0 < low <= high, found {zoom_range!r}")
    if max_rotation_deg < 0 or max_translation_px < 0:
        raise ValueError(
            f"max_rotation_deg and max_translation_px must be >= 0, found "
            f"{max_rotation_deg} and {max_translation_px}"
        )
    phi = math.radians(float(rng.uniform(-max_rotation_deg, max_rotation_deg)))
    tx, ty = (float(v) for v in rng.uniform(-max_translation_px, max_translation_px, size=2))
    zoom = float(rng.uniform(zmin, zmax))
    ci, co = _crop_centre(image, centre), _centre(out)
    return (
        translation(*co)
        @ scaling(zoom * out[0] / crop[0], zoom * out[1] / crop[1])
        @ rotation(phi)
        @ translation(-(ci[0] + tx), -(ci[1] + ty))
    )


def warp_image(image: np.ndarray, A: np.ndarray, out_size: tuple[int, int]) -> np.ndarray:
    """Resample ``image`` through ``A`` (source -> output pixels) into ``out_size = (w, h)``.

    Bilinear; outside the source is 0. Takes ``(H, W, 3)`` or ``(H, W)`` uint8 and
    ``(H, W)`` float32 (e.g. depth). Pillow's affine transform takes the *inverse* map in a
    convention where pixel ``i`` spans ``[i, i + 1)``; the half-pixel shift between that and
    ours is applied here, so callers only ever see ``A``.
    """
    from PIL import Image

    A = as_affine3x3(A)
    image = np.asarray(image)
    if image.dtype == np.uint8 and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        pil = Image.fromarray(image)
    elif image.ndim == 2 and image.dtype in (np.float32, np.float64):
        pil = Image.fromarray(image.astype(np.float32))  # mode "F"
    else:
        raise ValueError(
            f"image must be (H, W, 3) or (H, W) uint8, or (H, W) float, found {image.shape} {image.dtype}"
        )
    w, h = (int(round(v)) for v in _size(out_size, "out_size"))
    half = translation(0.5, 0.5)
    inverse = half @ np.linalg.inv(A) @ translation(-0.5, -0.5)
    coeffs = tuple(float(v) for v in inverse[:2].ravel())
    warped = pil.transform((w, h), Image.AFFINE, coeffs, resample=Image.BILINEAR, fillcolor=0)
    return np.asarray(warped).copy()


def apply_affine(
    image: np.ndarray,
    rects: GraspRects,
    A: np.ndarray,
    out_size: tuple[int, int],
    keep: KeepRule = "center",
) -> tuple[np.ndarray, GraspRects]:
    """Warp an image and its rectangles with the same map ``A``.

    Returns ``(warped image of out_size, mapped rectangles)``. ``keep`` is the out-of-frame
    rule of :meth:`GraspRects.frame_mask`: by default rectangles whose centre leaves the
    output are dropped (the result can be empty; a caller that needs a positive draws a new
    map). Rectangles that only stick out are kept whole, not clipped.
    """
    warped = warp_image(image, A, out_size)
    mapped = rects.transformed(A)
    w, h = (int(round(v)) for v in _size(out_size, "out_size"))
    return warped, mapped[mapped.frame_mask((w, h), keep)]
