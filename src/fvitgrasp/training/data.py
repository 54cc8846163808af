"""Torch datasets over a :class:`~fvitgrasp.data.cornell.CornellDataset` and an index split.

Two views of the same scenes:

- :class:`GraspTrainingSet` — the Cornell training protocol: each time a scene is drawn it
  yields *one* positive rectangle chosen at random (a new one every epoch), with a random
  joint image + rectangle augmentation on top of the deterministic centre crop, encoded as
  the head's normalised target.
- :class:`GraspEvaluationSet` — deterministic: the centre crop / resize only (never
  centred on a label), and *all* positives, in the scene's own pixels, to score a
  prediction with the rectangle metric.

Randomness: a training sample draws its seed from torch's default generator, which the
``DataLoader`` seeds per worker from its own ``generator`` (see :func:`make_loader`), so a
run is reproducible from its seed for a fixed ``num_workers`` and different every epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, WeightedRandomSampler

from fvitgrasp.data.augment import apply_affine, random_affine, warp_image
from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.data.splits import kfold_splits
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.encoding import crop_side, encode_targets, images_to_tensor, input_affine
from fvitgrasp.training.config import AugmentConfig


def split_indices(
    dataset: CornellDataset, mode: str, fold: int, folds: int = 5, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``(train_idx, test_idx)`` of fold ``fold`` of a ``folds``-fold split of ``dataset``.

    ``mode="image"`` shuffles images; ``mode="object"`` keeps every object on one side,
    using the dataset's object ids (Cornell's object-id table, ``CornellDataset(...,
    object_ids_path=...)``); without them :func:`~fvitgrasp.data.splits.kfold_splits`
    falls back to contiguous blocks of scenes (Cornell numbers one object's images
    consecutively). ``mode="all"`` trains on every scene (no test fold: for a dataset whose
    held-out scenes are another folder, e.g. synthetic scenes of other drop seeds).
    """
    n = len(dataset)
    if mode == "all":
        return np.arange(n, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if n < folds:
        raise ValueError(f"dataset {dataset.root} has {n} scenes, fewer than folds={folds}")
    if mode not in ("image", "object"):
        raise ValueError(f"split mode must be 'image' or 'object', found {mode!r}")
    object_ids = dataset.object_ids if mode == "object" else None
    splits = kfold_splits(n, k=folds, seed=seed, mode=mode, object_ids=object_ids)
    if not 0 <= fold < len(splits):
        raise ValueError(f"fold must be in [0, {len(splits)}), found {fold}")
    train_idx, test_idx = splits[fold]
    return np.asarray(train_idx, dtype=np.int64), np.asarray(test_idx, dtype=np.int64)


def validation_split(
    dataset: CornellDataset, train_idx: np.ndarray, mode: str, fraction: float, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``(fit_idx, val_idx)``: a validation part carved out of a fold's training scenes.

    Model selection (``best.safetensors``) happens on ``val_idx``, so the held-out test fold
    is never looked at during training. ``mode="object"`` keeps objects whole (the
    dataset's object ids, or a contiguous block without them), ``mode="image"`` draws scenes
    at random; both seeded. ``fraction=0`` gives no validation part (``val_idx`` empty).
    """
    from fvitgrasp.data.splits import image_wise_split, object_wise_split

    train_idx = np.asarray(train_idx, dtype=np.int64)
    if fraction == 0:
        return train_idx, np.zeros(0, dtype=np.int64)
    if len(train_idx) < 2:
        raise ValueError(
            f"val_fraction={fraction}: the training part has {len(train_idx)} scene(s), "
            "too few to hold some out for validation (use val_fraction=0)"
        )
    if mode == "object":
        ids = dataset.object_ids
        sub_ids = None if ids is None else np.asarray(ids)[train_idx]
        if sub_ids is not None and len(np.unique(sub_ids)) < 2:
            raise ValueError(
                "val_fraction > 0 with an object-wise split needs at least 2 objects in the "
                "training folds (use val_fraction=0)"
            )
        fit, val = object_wise_split(len(train_idx), fraction, object_ids=sub_ids, seed=seed)
    else:
        fit, val = image_wise_split(len(train_idx), fraction, seed=seed)
    return train_idx[fit], train_idx[val]


@dataclass(frozen=True)
class InputGeometry:
    """How a scene image becomes a model input: square crop, then resize.

    ``crop_centre="image"``: the crop is centred in the scene (a detector on its own);
    ``"grasp"``: about a point given per sample (a zoom model, see
    :class:`~fvitgrasp.inference.GraspDetector`'s ``refiner``).
    """

    img_size: int
    crop_size: int
    crop_centre: str = "image"

    def affine(self, image_size: tuple[int, int], at: tuple[float, float] | None = None) -> np.ndarray:
        """(3, 3) map of scene pixels -> model-input pixels for a scene of ``(W, H)``, the
        crop about ``at`` (scene pixels; needed for ``crop_centre="grasp"``)."""
        if self.crop_centre == "grasp" and at is None:
            raise ValueError("a grasp-centred input geometry needs the point to crop about (at=)")
        return input_affine(image_size, self.img_size, self.crop_size,
                            at if self.crop_centre == "grasp" else None)

    def centre_of(self, positives: GraspRects, k: int) -> tuple[float, float] | None:
        """The crop centre for a sample that draws positive ``k``: that grasp's centre for a
        grasp-centred geometry, ``None`` (the image's centre) otherwise."""
        if self.crop_centre != "grasp":
            return None
        cx, cy = positives.centers[k]
        return float(cx), float(cy)

    @property
    def out_size(self) -> tuple[int, int]:
        return (self.img_size, self.img_size)


class _SceneCache:
    """Loads scene images on demand; optionally keeps them in memory (small datasets)."""

    def __init__(self, dataset: CornellDataset, indices: np.ndarray, cache: bool) -> None:
        self.dataset = dataset
        self.indices = np.asarray(indices, dtype=np.int64)
        self.cache = cache
        self._images: dict[int, np.ndarray] = {}

    def scene(self, i: int):
        return self.dataset[int(self.indices[i])]

    def rgb(self, i: int) -> np.ndarray:
        if self.cache and i in self._images:
            return self._images[i]
        image = self.scene(i).load_rgb()
        if self.cache:
            self._images[i] = image
        return image


class GraspTrainingSet(Dataset):
    """One random positive per scene per draw, augmented, as ``(image, target)`` tensors.

    ``positive="first"`` always takes the first positive (for overfitting checks), and
    ``augment.enabled=False`` disables the random affine. ``positive="nearest"`` yields
    ``(image, targets, mask)``: every positive whose centre stays in the input, encoded and
    padded to ``max_targets`` rows, ``mask`` marking the real ones; the loss is then taken
    against the one nearest to the prediction (:class:`~fvitgrasp.training.module.GraspLitModule`). The random map is the centre
    crop jittered (:func:`fvitgrasp.data.augment.random_affine`); a map that pushes the
    chosen grasp's centre out of the input is redrawn (up to ``max_redraws`` times, then
    the plain centre crop is used).
    """

    max_redraws = 20
    max_targets = 32

    def __init__(
        self,
        dataset: CornellDataset,
        indices: np.ndarray,
        geometry: InputGeometry,
        head_type: str,
        augment: AugmentConfig | None = None,
        positive: str = "random",
        cache_images: bool = False,
    ) -> None:
        from fvitgrasp.training.config import POSITIVE_MODES

        if positive not in POSITIVE_MODES:
            raise ValueError(f"positive must be one of {POSITIVE_MODES}, found {positive!r}")
        self.scenes = _SceneCache(dataset, indices, cache_images)
        self.geometry = geometry
        self.head_type = head_type
        self.augment = augment if augment is not None else AugmentConfig()
        self.positive = positive
        counts = []
        for i in range(len(self.scenes.indices)):
            scene = self.scenes.scene(i)
            if len(scene.positives) == 0:
                raise ValueError(f"scene {scene.scene_id} has no positive grasp rectangle")
            counts.append(len(scene.positives))
        self.n_positives = np.asarray(counts, dtype=np.int64)

    def draw_weights(self, power: float) -> np.ndarray | None:
        """Per-scene drawing weights ``n_positives ** -power`` (None for ``power=0``:
        uniform epochs). The positives a scene's labeller found measure how constrained its
        answer is: a box against a wall has a few grasps along the wall, one in the open a
        full circle of them, and the first are the ones a uniform draw teaches least."""
        if power < 0:
            raise ValueError(f"weight_by_positives must be >= 0, found {power}")
        if power == 0:
            return None
        return self.n_positives.astype(np.float64) ** -float(power)

    def __len__(self) -> int:
        return len(self.scenes.indices)

    def sample(self, i: int, rng: np.random.Generator, all_positives: bool = False) -> tuple[np.ndarray, GraspRects]:
        """Augmented model-input image (uint8) and its one positive rectangle (or, with
        ``all_positives``, every positive whose centre stays in the input)."""
        scene = self.scenes.scene(i)
        rgb = self.scenes.rgb(i)
        height, width = rgb.shape[:2]
        positives = scene.positives
        k = int(rng.integers(len(positives))) if self.positive != "first" else 0
        centre = self.geometry.centre_of(positives, k)
        if self.augment.enabled:
            side = crop_side((width, height), self.geometry.crop_size)
            for _ in range(self.max_redraws):
                A = random_affine(
                    rng,
                    image_size=(width, height),
                    out_size=self.geometry.out_size,
                    max_rotation_deg=self.augment.max_rotation_deg,
                    max_translation_px=self.augment.max_translation_px,
                    zoom_range=tuple(self.augment.zoom_range),
                    crop_size=(side, side),
                    centre=centre,
                )
                # test the (cheap) rectangle before warping the image: a redraw costs no warp
                rect = positives[[k]].transformed(A)
                if rect.frame_mask(self.geometry.out_size, "center")[0]:  # centre stayed inside
                    if all_positives:
                        moved = positives.transformed(A)
                        rect = moved[moved.frame_mask(self.geometry.out_size, "center")]
                    return warp_image(rgb, A, self.geometry.out_size), rect
        # no augmentation, or a grasp near the crop's edge that every jitter pushed out:
        # the plain centre crop, keeping the target even if its centre lies outside
        A = self.geometry.affine((width, height), centre)
        return apply_affine(rgb, positives if all_positives else positives[[k]], A,
                            self.geometry.out_size, keep="all")

    def _colour_jitter(self, x: torch.Tensor) -> torch.Tensor:
        j = float(getattr(self.augment, "colour_jitter", 0.0))
        if not (self.augment.enabled and j > 0):
            return x
        from torchvision.transforms import v2

        return v2.ColorJitter(brightness=j, contrast=j, saturation=j, hue=j / 4)(x)

    def __getitem__(self, i: int):
        seed = int(torch.randint(0, 2**62, (1,)).item())
        rng = np.random.default_rng([seed, int(i)])
        nearest = self.positive == "nearest"
        image, rect = self.sample(int(i), rng, all_positives=nearest)
        image = self._colour_jitter(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1))
        x = images_to_tensor(image.permute(1, 2, 0).numpy())[0]
        y = torch.from_numpy(encode_targets(rect, self.head_type, self.geometry.out_size))
        if not nearest:
            return x, y[0]
        n = min(len(y), self.max_targets)
        targets = torch.zeros((self.max_targets, y.shape[1]), dtype=torch.float32)
        targets[:n] = y[:n]
        mask = torch.zeros(self.max_targets, dtype=torch.bool)
        mask[:n] = True
        return x, targets, mask


class GraspEvaluationSet(Dataset):
    """Deterministic centre-crop inputs plus everything needed to score them.

    Item: dict with ``image`` (3, S, S) float tensor, ``index`` (position in this set),
    ``A`` (3, 3) scene -> input map, ``positives`` (N, 5) array in scene pixels.

    A grasp-centred geometry (a zoom model, validated without its first stage) crops about
    the scene's first positive moved by a fixed offset per scene, uniform in
    ``±centre_offset_px`` on each axis: a stand-in for a first stage's error that is the
    same every epoch (model selection compares like with like).
    """

    def __init__(
        self,
        dataset: CornellDataset,
        indices: np.ndarray,
        geometry: InputGeometry,
        cache_images: bool = False,
        centre_offset_px: float = 0.0,
    ) -> None:
        self.scenes = _SceneCache(dataset, indices, cache_images)
        self.geometry = geometry
        self.centre_offset_px = float(centre_offset_px)

    def _centre(self, i: int, positives: GraspRects) -> tuple[float, float] | None:
        centre = self.geometry.centre_of(positives, 0)
        if centre is None:
            return None
        offset = np.random.default_rng([7, int(self.scenes.indices[i])]).uniform(
            -self.centre_offset_px, self.centre_offset_px, size=2)
        return centre[0] + float(offset[0]), centre[1] + float(offset[1])

    def __len__(self) -> int:
        return len(self.scenes.indices)

    def scene_id(self, i: int) -> str:
        return self.scenes.scene(i).scene_id

    def __getitem__(self, i: int) -> dict:
        scene = self.scenes.scene(int(i))
        rgb = self.scenes.rgb(int(i))
        height, width = rgb.shape[:2]
        A = self.geometry.affine((width, height), self._centre(int(i), scene.positives))
        image, _ = apply_affine(rgb, GraspRects.empty(), A, self.geometry.out_size)
        return {
            "image": images_to_tensor(image)[0],
            "index": int(i),
            "A": A,
            "positives": scene.positives.array,
        }


def collate_evaluation(items: list[dict]) -> dict:
    """Stack images; keep per-scene numpy arrays (different numbers of positives) as lists."""
    return {
        "image": torch.stack([it["image"] for it in items]),
        "index": torch.tensor([it["index"] for it in items], dtype=torch.long),
        "A": [it["A"] for it in items],
        "positives": [it["positives"] for it in items],
    }


def make_loader(
    dataset: Dataset,
    batch_size: int,
    *,
    train: bool,
    num_workers: int = 0,
    seed: int = 0,
    weights: np.ndarray | None = None,
) -> DataLoader:
    """A DataLoader with a seeded generator (shuffling and per-worker seeds derive from it).

    ``weights`` (training only): draw ``len(dataset)`` scenes per epoch with replacement, each
    with probability proportional to its weight, instead of a shuffled pass."""
    generator = torch.Generator()
    generator.manual_seed(seed)
    sampler = None
    if weights is not None:
        if not train:
            raise ValueError("draw weights are for a training loader; evaluation visits every scene once")
        if len(weights) != len(dataset):
            raise ValueError(f"{len(weights)} draw weights for a dataset of {len(dataset)} scenes")
        sampler = WeightedRandomSampler(torch.as_tensor(weights, dtype=torch.double), len(weights),
                                        replacement=True, generator=generator)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=train and sampler is None,
        sampler=sampler,
        drop_last=False,
        num_workers=num_workers,
        collate_fn=None if train else collate_evaluation,
        generator=generator,
        persistent_workers=num_workers > 0,
    )
