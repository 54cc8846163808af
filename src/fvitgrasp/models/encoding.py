"""Between pixels and the network: image normalisation and grasp-target encoding.

The grasp head regresses a small vector of *normalised* numbers per image. This module is
the one place that knows how a :class:`~fvitgrasp.geometry.rects.GraspRects` rectangle (in
model-input pixels, ``(cx, cy, theta, w, h)``) becomes that vector and back, for each head
type, and how an RGB ``uint8`` image becomes the network's input tensor. Training,
evaluation and inference all go through it, so they cannot disagree.

Target encodings (``W, H`` = model input width and height in pixels, ``S = (W + H) / 2``):

``"rect"`` (5 numbers) — ``(cx / W, cy / H, theta / (pi/2), w / S, h / S)``.
    Centres land in ``[0, 1]``, the angle in ``[-1, 1)``. Both lengths share one scale
    ``S`` so that a rectangle's aspect ratio means the same thing at every angle on a
    non-square input (on a square input ``S = W = H``, i.e. ``w / W, h / H``). The raw angle
    has a seam: ``theta = -pi/2`` and ``theta -> +pi/2`` are the same grasp but the most
    distant targets, which is what the ``rect_cossin`` encoding removes.
``"rect_cossin"`` (6 numbers) — ``(cx / W, cy / H, cos 2theta, sin 2theta, w / S, h / S)``.
    ``(cos 2theta, sin 2theta)`` is continuous and periodic over ``pi``, the symmetry of a
    two-finger grasp (GR-ConvNet's encoding). Decoding uses ``atan2(sin, cos) / 2``, which
    needs no unit-norm output.
``"polygon"`` (8 numbers) — the four corners in Cornell order, ``(x0/W, y0/H, ..., x3/W,
    y3/H)``. Decoding fits a rectangle to the (possibly non-rectangular) predicted quad
    with ``GraspRects.from_corners``. The corner order follows ``GraspRects.corners()``,
    whose first edge is the closing direction; the same wrap seam as ``"rect"`` exists
    (a rectangle at ``theta -> +pi/2`` lists its corners rotated by two places).
``"rect_cossin_mh"`` (``HYPOTHESES`` x 6 + ``HYPOTHESES`` outputs, 6 target numbers) —
    several ``rect_cossin`` rectangles and one score per rectangle: a multi-hypothesis head.
    A scene with several valid grasps (a box by a wall: the grasp it would have in open
    space is not one of them) pulls one regressed rectangle to a mode the labels may not
    hold; here each hypothesis can keep its own mode, trained winner-takes-all, and a score
    learns which of them is a grasp of this scene. Targets are ``rect_cossin``'s; decoding
    returns the best-scored hypothesis (:func:`split_hypotheses` gives all of them).

Input geometry: a scene image of any size becomes a model input by a square centre crop of
``crop_size`` pixels (clipped to the image's short side) resized to ``img_size`` — the same
map in evaluation and inference, never centred on a label (:func:`input_affine`). A zoom
model (a second stage, see :mod:`fvitgrasp.inference`) takes the same crop about a given
point: in training a positive's centre (shifted), at inference the first stage's prediction.

Images: ``uint8`` RGB ``(B, H, W, 3)`` -> float32 ``(B, 3, H, W)`` scaled to ``[0, 1]`` and
normalised with the ImageNet mean / std (the statistics official LITv2 weights expect).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from fvitgrasp.data.augment import center_crop_affine
from fvitgrasp.geometry.rects import GraspRects

HYPOTHESES = 4
"""Rectangles a ``rect_cossin_mh`` head predicts per image."""

HEAD_OUTPUT_DIMS: dict[str, int] = {"rect": 5, "rect_cossin": 6, "polygon": 8,
                                    "rect_cossin_mh": HYPOTHESES * 7}
"""Network output size per head type."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _check_head_type(head_type: str) -> None:
    if head_type not in HEAD_OUTPUT_DIMS:
        raise ValueError(
            f"unknown head_type {head_type!r}: expected one of {sorted(HEAD_OUTPUT_DIMS)}"
        )


def output_dim(head_type: str) -> int:
    """Number of regression outputs of a head of ``head_type``."""
    _check_head_type(head_type)
    return HEAD_OUTPUT_DIMS[head_type]


def split_hypotheses(outputs: torch.Tensor | np.ndarray):
    """A ``rect_cossin_mh`` head's outputs ``(N, HYPOTHESES * 7)`` as its rectangles
    ``(N, HYPOTHESES, 6)`` (``rect_cossin`` encoded) and their scores ``(N, HYPOTHESES)``
    (logits: the highest is the head's answer). Works on tensors and arrays alike."""
    dim = HEAD_OUTPUT_DIMS["rect_cossin_mh"]
    if outputs.ndim != 2 or outputs.shape[1] != dim:
        raise ValueError(f"head_type 'rect_cossin_mh' expects outputs of shape (N, {dim}), "
                         f"found {tuple(outputs.shape)}")
    n = outputs.shape[0]
    rects = outputs[:, : HYPOTHESES * 6].reshape(n, HYPOTHESES, 6)
    return rects, outputs[:, HYPOTHESES * 6:]


def _check_size(image_size: tuple[int, int]) -> tuple[float, float]:
    if len(image_size) != 2 or min(image_size) <= 0:
        raise ValueError(f"image_size must be (W, H) with positive entries, found {image_size!r}")
    return float(image_size[0]), float(image_size[1])


def encode_targets(
    rects: GraspRects, head_type: str, image_size: tuple[int, int]
) -> np.ndarray:
    """Normalised regression targets ``(N, output_dim(head_type))`` float32 for ``rects``.

    ``rects`` are in the pixels of a model input of ``image_size = (W, H)``.
    """
    _check_head_type(head_type)
    width, height = _check_size(image_size)
    scale = 0.5 * (width + height)
    a = rects.array
    cx, cy, theta, w, h = (a[:, i] for i in range(5))
    if head_type == "rect":
        out = np.stack(
            [cx / width, cy / height, theta / (math.pi / 2), w / scale, h / scale], axis=1
        )
    elif head_type in ("rect_cossin", "rect_cossin_mh"):
        out = np.stack(
            [cx / width, cy / height, np.cos(2 * theta), np.sin(2 * theta), w / scale, h / scale],
            axis=1,
        )
    else:  # polygon
        corners = rects.corners() / np.array([width, height])
        out = corners.reshape(len(rects), 8)
    return out.astype(np.float32)


def decode_outputs(
    outputs: np.ndarray | torch.Tensor, head_type: str, image_size: tuple[int, int]
) -> GraspRects:
    """Rectangles (model-input pixels) from network outputs ``(N, D)`` or ``(D,)``.

    The inverse of :func:`encode_targets` (up to the angle wrap). Negative predicted
    lengths are taken by absolute value, so an early, untrained network still decodes to
    valid rectangles.
    """
    _check_head_type(head_type)
    width, height = _check_size(image_size)
    scale = 0.5 * (width + height)
    if isinstance(outputs, torch.Tensor):
        outputs = outputs.detach().float().cpu().numpy()
    out = np.asarray(outputs, dtype=np.float64)
    if out.ndim == 1:
        out = out[None, :]
    dim = HEAD_OUTPUT_DIMS[head_type]
    if out.ndim != 2 or out.shape[1] != dim:
        raise ValueError(
            f"head_type {head_type!r} expects outputs of shape (N, {dim}), found {out.shape}"
        )
    if len(out) == 0:
        return GraspRects.empty()
    if head_type == "rect_cossin_mh":
        rects, scores = split_hypotheses(out)
        out = rects[np.arange(len(out)), np.argmax(scores, axis=1)]
        head_type = "rect_cossin"
    if head_type == "polygon":
        corners = out.reshape(-1, 4, 2) * np.array([width, height])
        return GraspRects.from_corners(corners)
    cx = out[:, 0] * width
    cy = out[:, 1] * height
    if head_type == "rect":
        theta = out[:, 2] * (math.pi / 2)
        w, h = out[:, 3], out[:, 4]
    else:
        theta = 0.5 * np.arctan2(out[:, 3], out[:, 2])
        w, h = out[:, 4], out[:, 5]
    array = np.stack([cx, cy, theta, np.abs(w) * scale, np.abs(h) * scale], axis=1)
    return GraspRects(array)


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """ImageNet-normalised float32 ``(B, 3, H, W)`` from uint8 RGB ``(B, H, W, 3)`` or ``(H, W, 3)``."""
    arr = np.asarray(images)
    if arr.dtype != np.uint8:
        raise ValueError(f"images must be uint8 RGB, found dtype {arr.dtype}")
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"images must have shape (B, H, W, 3) or (H, W, 3), found {arr.shape}")
    x = torch.from_numpy(np.ascontiguousarray(arr)).permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(1, 3, 1, 1)
    return (x - mean) / std


def warp_to_tensor(images: Sequence[np.ndarray], maps: Sequence[np.ndarray], size: int) -> torch.Tensor:
    """The model input of each uint8 RGB image through its map ``A`` (image -> input pixels,
    (3, 3)): ImageNet-normalised float32 ``(B, 3, size, size)``, in one step.

    The same resampling as :func:`fvitgrasp.data.augment.warp_image` followed by
    :func:`images_to_tensor` (bilinear, edge pixels repeated up to half a pixel beyond the
    image, black farther out), without its rounding to uint8 in between (the two differ by
    at most one intensity level): torch's ``grid_sample`` reads only the window of the
    image that the map looks at, in half to two thirds of Pillow's time on a detector's input
    here (1.0-1.6 vs 2.2-2.5 ms for a 480-px crop to 256, 0.6-0.7 vs 1.6-1.8 ms for a 192-px
    zoom crop, normalisation included).
    """
    if len(images) != len(maps):
        raise ValueError(f"warp_to_tensor: {len(images)} images but {len(maps)} maps")
    size = int(size)
    last = size - 1.0
    corners = np.array([[0.0, last, 0.0, last], [0.0, 0.0, last, last], [1.0, 1.0, 1.0, 1.0]])
    # the output's grid_sample coordinates -> its pixel coordinates (align_corners=False: -1
    # and 1 are the outer edges of the first and last pixel)
    to_px = np.array([[size / 2, 0.0, (size - 1) / 2], [0.0, size / 2, (size - 1) / 2], [0.0, 0.0, 1.0]])
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(1, 3, 1, 1) * 255.0
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(1, 3, 1, 1) * 255.0
    batch = []
    for image, A in zip(images, maps):
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"images must be (H, W, 3) uint8 RGB, found {image.shape} {image.dtype}")
        H, W = image.shape[:2]
        A_inv = np.linalg.inv(np.asarray(A, dtype=np.float64))
        reach = (A_inv @ corners)[:2]  # image coordinates of the output's corner pixels
        # the window holding every bilinear neighbour of the sampled range
        x0, y0 = (max(0, int(np.floor(reach[i].min()))) for i in (0, 1))
        x1, y1 = (min(n, int(np.floor(reach[i].max())) + 2) for i, n in ((0, W), (1, H)))
        if x1 <= x0 or y1 <= y0:  # the map looks beside the image: all black
            batch.append(torch.zeros(1, 3, size, size))
            continue
        w, h = x1 - x0, y1 - y0
        to_window = np.array([[2.0 / w, 0.0, (1.0 - 2.0 * x0) / w - 1.0],
                              [0.0, 2.0 / h, (1.0 - 2.0 * y0) / h - 1.0], [0.0, 0.0, 1.0]])
        theta = torch.from_numpy((to_window @ A_inv @ to_px)[:2].astype(np.float32))[None]
        grid = torch.nn.functional.affine_grid(theta, [1, 3, size, size], align_corners=False)
        window = torch.from_numpy(np.ascontiguousarray(image[y0:y1, x0:x1])).permute(2, 0, 1)[None].float()
        warped = torch.nn.functional.grid_sample(window, grid, mode="bilinear", padding_mode="border",
                                                 align_corners=False)
        # black where the source lies over half a pixel beyond the image (Pillow's rule); an
        # affine map whose corners stay inside keeps every pixel inside
        if not ((reach[0] >= -0.5).all() and (reach[0] < W - 0.5).all()
                and (reach[1] >= -0.5).all() and (reach[1] < H - 0.5).all()):
            x = ((grid[..., 0] + 1) * w - 1) / 2 + x0
            y = ((grid[..., 1] + 1) * h - 1) / 2 + y0
            warped = warped * ((x >= -0.5) & (x < W - 0.5) & (y >= -0.5) & (y < H - 0.5))[:, None]
        batch.append(warped)
    return ((batch[0] if len(batch) == 1 else torch.cat(batch)) - mean) / std


def crop_side(image_size: tuple[int, int], crop_size: int) -> int:
    """Side of the square centre crop of an image of ``(W, H)``: ``min(crop_size, W, H)``."""
    width, height = (int(v) for v in image_size)
    if width <= 0 or height <= 0:
        raise ValueError(f"image_size must be (W, H) with positive entries, found {image_size!r}")
    if int(crop_size) <= 0:
        raise ValueError(f"crop_size must be positive, found {crop_size!r}")
    return min(int(crop_size), width, height)


def input_affine(image_size: tuple[int, int], img_size: int, crop_size: int,
                 centre: tuple[float, float] | None = None) -> np.ndarray:
    """(3, 3) map of scene pixels -> model-input pixels: square centre crop, then resize.

    ``image_size`` is the scene's ``(W, H)``; the crop side is :func:`crop_side` (clipped to
    the short side), so an image smaller than the training crop is covered without padding.
    ``centre`` (scene pixels) centres the crop there instead of in the image: a zoom
    model's input about a first stage's prediction (see :mod:`fvitgrasp.inference`).
    """
    side = crop_side(image_size, crop_size)
    return np.asarray(
        center_crop_affine(tuple(image_size), (side, side), (int(img_size), int(img_size)), centre),
        dtype=np.float64,
    )
