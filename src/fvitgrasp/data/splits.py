"""Train/test splits of a dataset of ``n`` scenes, as sorted int index arrays.

The Cornell literature reports two protocols, usually as 5-fold cross-validation:

- **image-wise**: scenes shuffled with a seed; images of one object can land on both sides
  (tests generalisation to new poses of seen objects);
- **object-wise**: every object's images stay on one side (tests generalisation to new
  objects). With an object-id mapping (one id per scene, e.g. from
  :func:`load_object_ids`) whole objects are assigned; without one, the index range is cut
  into contiguous blocks, which keeps objects together because Cornell numbers the images of
  one object consecutively (only the images at a block boundary can be separated).

Every function is deterministic given its arguments (seeds are explicit).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

__all__ = [
    "image_wise_split",
    "object_wise_split",
    "kfold_splits",
    "load_object_ids",
    "align_object_ids",
    "normalise_scene_id",
]

SplitMode = Literal["image", "object"]


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"need at least 2 scenes to split, found n={n!r}")
    return int(n)


def _check_fraction(test_fraction: float) -> float:
    if not 0.0 < float(test_fraction) < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), found {test_fraction}")
    return float(test_fraction)


def _n_test(n: int, test_fraction: float) -> int:
    """round(n * fraction), kept within [1, n - 1] so neither side is empty."""
    return int(min(max(round(n * test_fraction), 1), n - 1))


def _as_object_ids(object_ids: Sequence | np.ndarray, n: int) -> np.ndarray:
    ids = np.asarray(object_ids)
    if ids.ndim != 1 or ids.shape[0] != n:
        raise ValueError(f"object_ids must hold one id per scene ({n}), found shape {ids.shape}")
    return ids


def _groups_in_order(ids: np.ndarray) -> list[np.ndarray]:
    """Index arrays of each object, objects in order of first appearance."""
    _, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    return [np.flatnonzero(inverse == g) for g in order]


def _complement(n: int, test: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mask = np.zeros(n, dtype=bool)
    mask[test] = True
    return np.flatnonzero(~mask).astype(np.int64), np.flatnonzero(mask).astype(np.int64)


def image_wise_split(n: int, test_fraction: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(train_idx, test_idx)``: a seeded shuffle, ``round(n * test_fraction)`` scenes to test."""
    n = _check_n(n)
    n_test = _n_test(n, _check_fraction(test_fraction))
    perm = np.random.default_rng(seed).permutation(n)
    return _complement(n, perm[:n_test])


def object_wise_split(
    n: int,
    test_fraction: float = 0.2,
    object_ids: Sequence | np.ndarray | None = None,
    seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(train_idx, test_idx)`` with no object on both sides.

    With ``object_ids`` (one per scene): whole objects go to test until at least
    ``round(n * test_fraction)`` scenes are there: the last objects in order of appearance,
    or, with a ``seed``, objects in a seeded random order. Without ``object_ids``: the test
    set is one contiguous block of ``round(n * test_fraction)`` scenes, at the end, or,
    with a ``seed``, starting at a seeded random position.
    """
    n = _check_n(n)
    n_test = _n_test(n, _check_fraction(test_fraction))
    if object_ids is None:
        start = n - n_test if seed is None else int(np.random.default_rng(seed).integers(0, n - n_test + 1))
        return _complement(n, np.arange(start, start + n_test))
    groups = _groups_in_order(_as_object_ids(object_ids, n))
    if len(groups) < 2:
        raise ValueError("an object-wise split needs at least 2 distinct objects, found 1")
    order = (
        list(range(len(groups)))[::-1]
        if seed is None
        else list(np.random.default_rng(seed).permutation(len(groups)))
    )
    test: list[np.ndarray] = []
    count = 0
    for g in order:
        if count >= n_test or len(test) == len(groups) - 1:
            break
        test.append(groups[g])
        count += len(groups[g])
    return _complement(n, np.concatenate(test))


def kfold_splits(
    n: int,
    k: int = 5,
    seed: int = 0,
    mode: SplitMode = "image",
    object_ids: Sequence | np.ndarray | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``k`` folds of ``(train_idx, test_idx)``; the test sets partition ``range(n)``.

    - ``mode="image"``: a seeded permutation cut into ``k`` near-equal parts.
    - ``mode="object"`` with ``object_ids``: objects in a seeded random order are dealt to
      the fold with the fewest scenes so far (folds stay balanced in scenes, objects stay
      whole). Needs at least ``k`` objects.
    - ``mode="object"`` without ``object_ids``: ``k`` contiguous blocks of the index range
      (the seed is not used: the blocks are fixed by ``n`` and ``k``).
    """
    n = _check_n(n)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 2 <= k <= n:
        raise ValueError(f"k must be an int in [2, n={n}], found {k!r}")
    if mode == "image":
        if object_ids is not None:
            raise ValueError("object_ids only apply to mode='object'")
        folds = np.array_split(np.random.default_rng(seed).permutation(n), k)
    elif mode == "object":
        if object_ids is None:
            folds = np.array_split(np.arange(n), k)
        else:
            groups = _groups_in_order(_as_object_ids(object_ids, n))
            if len(groups) < k:
                raise ValueError(f"k={k} object-wise folds need at least {k} objects, found {len(groups)}")
            members: list[list[np.ndarray]] = [[] for _ in range(k)]
            sizes = np.zeros(k, dtype=np.int64)
            for g in np.random.default_rng(seed).permutation(len(groups)):
                f = int(np.argmin(sizes))
                members[f].append(groups[g])
                sizes[f] += len(groups[g])
            folds = [np.concatenate(m) for m in members]
    else:
        raise ValueError(f"mode must be 'image' or 'object', found {mode!r}")
    return [_complement(n, np.asarray(test, dtype=np.int64)) for test in folds]


def normalise_scene_id(token: str) -> str:
    """``"pcd0100"``, ``"0100"`` and ``"100"`` all name scene ``"pcd0100"``."""
    t = token.strip()
    if t.lower().startswith("pcd"):
        t = t[3:]
    if t.lower().endswith("r.png"):
        t = t[:-5]
    if not t.isdigit():
        raise ValueError(f"not a Cornell scene id: {token!r} (expected e.g. pcd0100 or 0100)")
    return f"pcd{int(t):04d}"


def load_object_ids(path: str | Path) -> dict[str, str]:
    """Read a scene -> object mapping: one ``scene_id object_id`` per line.

    Scene ids may be written ``pcd0100``, ``0100`` or ``100``; further columns (e.g. a
    description or a background image name) are ignored; blank lines and lines starting
    with ``#`` are skipped. A line with fewer than two columns, a bad scene id or a scene
    listed twice is an error naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: object-id mapping file not found")
    mapping: dict[str, str] = {}
    where: dict[str, int] = {}
    for number, raw in enumerate(path.read_text(encoding="utf-8-sig").splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        if len(tokens) < 2:
            raise ValueError(f"{path}, line {number}: expected 'scene_id object_id', found {line!r}")
        try:
            scene = normalise_scene_id(tokens[0])
        except ValueError as exc:
            raise ValueError(f"{path}, line {number}: {exc}") from None
        if scene in mapping:
            raise ValueError(f"{path}, line {number}: scene {scene} already listed at line {where[scene]}")
        mapping[scene] = tokens[1]
        where[scene] = number
    if not mapping:
        raise ValueError(f"{path}: no 'scene_id object_id' lines")
    return mapping


def align_object_ids(
    mapping: Mapping[str, str], scene_ids: Sequence[str], source: str | Path = "object-id mapping"
) -> np.ndarray:
    """One object id per scene, in the order of ``scene_ids``; every scene must be mapped."""
    missing = [s for s in scene_ids if s not in mapping]
    if missing:
        shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise ValueError(f"{source}: no object id for {len(missing)} scene(s): {shown}")
    return np.asarray([mapping[s] for s in scene_ids])
