"""Rectangle-metric evaluation of a trained checkpoint on a Cornell-layout dataset.

A prediction is a success when some positive rectangle of its scene has an angle
difference below 30 degrees and a (polygon) IoU above 0.25 with it
(:func:`fvitgrasp.geometry.metric.grasp_success`). The model sees the deterministic
centre crop of :class:`fvitgrasp.inference.GraspDetector` — never a label-centred crop —
and the rectangle is scored in the scene's own pixels.

Splits:

- ``"image"`` / ``"object"``: the held-out fold of a k-fold split. By default the fold,
  the number of folds and the split seed are the ones recorded in the checkpoint at
  training time, so the test scenes are exactly those the run never trained on. Training
  picks ``best.safetensors`` on a validation part carved out of its training folds
  (``TrainConfig.val_fraction``), so the held-out fold is an honest test set for both
  ``best`` and ``last``; an older checkpoint that was selected on its test fold is scored
  with a warning in the report.
- ``"kfold"``: one checkpoint per fold (a list, or a folder of ``fold*/best.safetensors``
  as ``fvitgrasp train --fold all`` writes); each is scored on its own held-out fold and the
  report's ``accuracy`` is the mean over folds (with their standard deviation).
- ``"all"``: every scene (e.g. a synthetic dataset no model was trained on).
- ``"train"``: the scenes the checkpoint was *trained* on (the complement of its recorded
  held-out fold, less its recorded validation scenes), un-augmented: a fit diagnostic,
  not a result to report.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from fvitgrasp.atomic import write_json_atomic
from fvitgrasp.data.manifest import scene_info
from fvitgrasp.geometry.metric import (
    DEFAULT_ANGLE_DEG,
    DEFAULT_IOU,
    angle_difference,
    grasp_success,
    iou_matrix,
)

SPLITS = ("image", "object", "kfold", "all", "train")
IOU_THRESHOLD = DEFAULT_IOU  # the metric's own defaults, defined once in geometry.metric
ANGLE_THRESHOLD_DEG = DEFAULT_ANGLE_DEG


def score_scene(pred, positives) -> dict[str, Any]:
    """Success, best IoU and smallest angle difference (degrees) of one prediction."""
    success = bool(grasp_success(pred, positives, IOU_THRESHOLD, ANGLE_THRESHOLD_DEG)[0])
    ious = iou_matrix(pred, positives)[0]
    angles = np.degrees(angle_difference(pred, positives)[0])
    return {
        "success": success,
        "best_iou": float(ious.max()),
        "angle_diff_deg": float(angles.min()),
        "angle_diff_deg_at_best_iou": float(angles[int(np.argmax(ious))]),
    }


def object_mask_path(scene) -> Path:
    """Where a synthetic scene keeps its object mask: ``pcdXXXXmask.png`` beside its RGB."""
    rgb = Path(scene.rgb_path)
    return rgb.with_name(rgb.name[: -len("r.png")] + "mask.png")


def centre_on_object(pred, mask: np.ndarray) -> bool:
    """Whether the predicted rectangle's centre pixel is one of the object's pixels."""
    H, W = mask.shape
    u, v = (int(round(c)) for c in np.asarray(pred.array[0, :2], dtype=float))
    return bool(0 <= u < W and 0 <= v < H and mask[v, u])


def domain_summary(images: list[dict[str, Any]]) -> dict[str, Any]:
    """``centre_on_object`` (fraction of the images that have a mask), the same two metrics
    over the scenes the manifest calls graspable, and a ``per_object`` table {object:
    n_images, accuracy, centre_on_object} for synthetic (Drake) scenes."""
    out: dict[str, Any] = {}
    masked = [r for r in images if "centre_on_object" in r]
    if masked:
        out["centre_on_object"] = float(np.mean([r["centre_on_object"] for r in masked]))
    graspable = [r for r in images if r.get("graspable") is True]
    if graspable and any(r.get("graspable") is False for r in images):
        out["n_graspable"] = len(graspable)
        out["accuracy_graspable"] = float(np.mean([r["success"] for r in graspable]))
        on = [r["centre_on_object"] for r in graspable if "centre_on_object" in r]
        if on:
            out["centre_on_object_graspable"] = float(np.mean(on))
    by_object: dict[str, list[dict[str, Any]]] = {}
    for r in images:
        if "object" in r:
            by_object.setdefault(r["object"], []).append(r)
    if by_object:
        table = {}
        for name, rows in sorted(by_object.items()):
            row = {"n_images": len(rows), "accuracy": float(np.mean([r["success"] for r in rows]))}
            on = [r["centre_on_object"] for r in rows if "centre_on_object" in r]
            if on:
                row["centre_on_object"] = float(np.mean(on))
            table[name] = row
        out["per_object"] = table
    return out


def _fold_checkpoints(checkpoint: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(checkpoint, (str, Path)):
        from fvitgrasp.pretrained import resolve_checkpoint

        path = resolve_checkpoint(checkpoint)
        if path.is_dir():
            found = sorted(path.glob("fold*/best.safetensors"))
            if not found:
                raise FileNotFoundError(
                    f"{path}: no fold*/best.safetensors inside (train all folds with "
                    f"`fvitgrasp train ... --fold all --out {path}`)"
                )
            return found
        return [path]
    return [Path(p) for p in checkpoint]


def _split_settings(metadata: dict, path: Path, fold, folds, seed) -> tuple[int, int, int, str | None]:
    recorded = metadata.get("split") or {}
    fold = recorded.get("fold") if fold is None else fold
    if fold is None:
        raise ValueError(f"checkpoint {path} records no split fold; pass fold= / --fold")
    folds = recorded.get("folds", 5) if folds is None else folds
    seed = recorded.get("seed", 0) if seed is None else seed
    return int(fold), int(folds), int(seed), recorded.get("mode")


def _evaluate_one(
    detector,
    dataset,
    indices: np.ndarray,
    batch_size: int,
    progress: bool,
    description: str,
    objects: dict[str, str] | None = None,
) -> list[dict[str, Any]]:
    from tqdm import tqdm

    from fvitgrasp.data.images import read_mask

    objects = objects or {}
    results: list[dict[str, Any]] = []
    bar = tqdm(total=len(indices), desc=description, unit="img", disable=not progress)
    for start in range(0, len(indices), batch_size):
        chunk = [dataset[int(i)] for i in indices[start:start + batch_size]]
        preds = detector.predict_batch([s.load_rgb() for s in chunk], batch_size=batch_size)
        for scene, pred in zip(chunk, preds):
            row = {"scene_id": scene.scene_id, "predicted": pred.array[0].tolist(),
                   **score_scene(pred, scene.positives)}
            mask_path = object_mask_path(scene)
            if mask_path.is_file():
                row["centre_on_object"] = centre_on_object(pred, read_mask(mask_path))
            row.update(objects.get(scene.scene_id, {}))
            results.append(row)
        bar.update(len(chunk))
    bar.close()
    return results


def _figures(detector, dataset, results, figures_dir: Path, n_figures: int, prefix: str) -> list[str]:
    from fvitgrasp.evaluation.figures import render_tile, save_grid
    from fvitgrasp.geometry.rects import GraspRects

    written = []
    for verdict, name in ((True, "successes"), (False, "failures")):
        chosen = [r for r in results if r["success"] == verdict][:n_figures]
        if not chosen:
            continue
        tiles = []
        for r in chosen:
            scene = dataset[dataset.index_of(r["scene_id"])]
            caption = f"{r['scene_id']} {'ok' if verdict else 'fail'} IoU {r['best_iou']:.2f}"
            predicted = GraspRects(np.asarray(r["predicted"]))
            zoom = detector.refiner  # with one, its square about the answer: the jaws are visible
            tiles.append(render_tile(scene.load_rgb(), scene.positives, predicted,
                                     detector.crop_size if zoom is None else zoom.crop_size,
                                     caption if zoom is None else caption + " (zoom)",
                                     centre=None if zoom is None else tuple(predicted.centers[0])))
        written.append(str(save_grid(tiles, figures_dir / f"{prefix}{name}.png")))
    return written


def _refiner_overlap(refiner, dataset_root: Path, dataset) -> list[str]:
    """A warning when the refiner was trained on this very folder: then the scenes it did not
    hold out (its recorded test fold) were seen in its training."""
    from fvitgrasp.models.checkpoint_io import read_sidecar
    from fvitgrasp.pretrained import resolve_checkpoint

    try:
        meta = read_sidecar(resolve_checkpoint(refiner))[1]
    except (FileNotFoundError, ValueError):
        return []  # the detector's loading reports a broken refiner properly
    trained_on = (meta.get("train_config") or {}).get("dataset")
    if not trained_on or Path(trained_on).resolve() != dataset_root.resolve():
        return []
    held_out = set((meta.get("split") or {}).get("test_scene_ids") or ())
    seen = [s for s in dataset.scene_ids if s not in held_out]
    if not seen:
        return []
    return [f"refiner {refiner} was trained on {dataset_root}: {len(seen)} of its {len(dataset)} scenes were "
            "not in its held-out fold, so scores on them are optimistic (train the refiner on the same "
            "folds, or on another folder)"]


def evaluate(
    checkpoint: str | Path | Sequence[str | Path],
    dataset_root: str | Path,
    split: str | None = None,
    fold: int | None = None,
    *,
    folds: int | None = None,
    split_seed: int | None = None,
    object_ids: str | Path | None = None,
    batch_size: int = 16,
    device: str = "cpu",
    dtype: str = "fp32",
    refiner: str | Path | None = "auto",
    figures_dir: str | Path | None = None,
    n_figures: int = 8,
    progress: bool = True,
) -> dict[str, Any]:
    """Score ``checkpoint`` on ``dataset_root``; returns the report dict (see module doc).

    ``split=None`` uses the split recorded in the checkpoint; ``object_ids=None`` uses the
    object table recorded at training time when that file still exists. Report keys: ``accuracy``,
    ``accuracy_std`` (over folds), ``n_images``, ``n_success``, ``split``, ``checkpoints``,
    ``folds`` (one entry per evaluated fold: ``checkpoint``, ``fold``, ``mode``,
    ``accuracy``, ``n_images``, ``n_success``), ``images`` (per image: ``scene_id``,
    ``fold``, ``predicted`` (cx, cy, theta, w, h in scene pixels), ``success``,
    ``best_iou``, ``angle_diff_deg`` (smallest to any positive),
    ``angle_diff_deg_at_best_iou``), thresholds, ``dtype`` (the inference arithmetic,
    :class:`~fvitgrasp.inference.GraspDetector`'s), ``refiner`` (the zoom checkpoint that
    refined each prediction, ``None`` without one; ``refiner="auto"`` takes a shipped
    detector's shipped refiner, see :meth:`~fvitgrasp.inference.GraspDetector.from_checkpoint`),
    ``figures`` and ``warnings``.

    On a synthetic (Drake) dataset, whose scenes carry an object mask and whose manifest
    names each scene's object, each image also gets ``centre_on_object`` (the predicted
    centre's pixel is an object pixel) and ``object``, and the report a fraction
    ``centre_on_object`` and a ``per_object`` table (``n_images``, ``accuracy``,
    ``centre_on_object``).
    """
    from fvitgrasp.data.cornell import CornellDataset
    from fvitgrasp.inference import GraspDetector
    from fvitgrasp.pretrained import resolve_refiner
    from fvitgrasp.training.data import split_indices

    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, found {split!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, found {batch_size!r}")
    if isinstance(n_figures, bool) or not isinstance(n_figures, (int, np.integer)) or n_figures < 1:
        raise ValueError(f"n_figures must be an integer >= 1, found {n_figures!r}")
    paths = _fold_checkpoints(checkpoint)
    # a shipped detector's shipped refiner ("auto"), asked for by name or by file
    refiner_used = resolve_refiner(checkpoint if isinstance(checkpoint, (str, Path)) else paths[0], refiner)
    if split != "kfold" and len(paths) != 1:
        what = "the folder holds" if isinstance(checkpoint, (str, Path)) else "found"
        raise ValueError(
            f"{'the recorded split' if split is None else f'split {split!r}'} scores one "
            f"checkpoint, but {what} {len(paths)}; use split='kfold' (--split kfold) for "
            "one checkpoint per fold"
        )
    for path in paths:
        if not Path(path).exists():
            raise FileNotFoundError(f"checkpoint {path} does not exist")
    if split == "kfold" and len(paths) < 2:
        raise ValueError(f"split 'kfold' averages one checkpoint per fold, but found {len(paths)} "
                         f"({', '.join(map(str, paths))}); pass every fold's checkpoint or the folder "
                         "of fold*/ that `fvitgrasp train --fold all` writes")
    missing_table = None
    if object_ids is None:  # the object table the run was trained with, if it is still there
        from fvitgrasp.models.checkpoint_io import read_sidecar

        try:
            recorded = (read_sidecar(paths[0])[1].get("split") or {}).get("object_ids")
        except (FileNotFoundError, ValueError):
            recorded = None  # from_checkpoint below reports a broken checkpoint properly
        if recorded and Path(recorded).is_file():
            object_ids = recorded
        elif recorded:
            missing_table = recorded
    dataset = CornellDataset(dataset_root, object_ids_path=object_ids)
    scene_objects = scene_info(Path(dataset_root))
    report_warnings: list[str] = []
    if missing_table is not None:
        report_warnings.append(
            f"the object-id table recorded at training, {missing_table}, is not there: object-wise "
            "folds fall back to contiguous blocks and may differ from training's (pass --object-ids)"
        )
    if refiner_used is not None:
        report_warnings += _refiner_overlap(refiner_used, Path(dataset_root), dataset)
    fold_reports: list[dict[str, Any]] = []
    all_images: list[dict[str, Any]] = []
    figures: list[str] = []
    seen_folds: set[int] = set()
    resolved_split = split
    for path in paths:
        detector = GraspDetector.from_checkpoint(path, device=device, dtype=dtype, refiner=refiner_used)
        meta = detector.metadata
        if split == "all":
            indices = np.arange(len(dataset))
            fold_id, mode = None, "all"
        else:
            fold_id, n_folds, seed, recorded_mode = _split_settings(meta, path, fold if split != "kfold" else None,
                                                                    folds, split_seed)
            mode = recorded_mode if split in (None, "kfold", "train") else split
            if mode is None:
                raise ValueError(f"checkpoint {path} records no split mode; pass split='image' or 'object'")
            if recorded_mode is not None and mode != recorded_mode:
                report_warnings.append(
                    f"{path}: trained on the {recorded_mode}-wise split, evaluated on the {mode}-wise "
                    "split; test scenes may overlap its training scenes"
                )
            recorded_n = (meta.get("split") or {}).get("dataset_size")
            if recorded_n is not None and recorded_n != len(dataset):
                report_warnings.append(
                    f"{path}: trained on a dataset of {recorded_n} scenes, evaluated on "
                    f"{len(dataset)} scenes in {dataset_root}; the held-out fold differs"
                )
            if split != "train" and "selection" not in meta and meta.get("val_accuracy") is not None:
                report_warnings.append(
                    f"{path}: written by a run that validated on its held-out fold (before "
                    "validation parts were carved out of the training folds), so a best "
                    "checkpoint was chosen on these very test scenes and its accuracy is "
                    "optimistic; score last.safetensors or retrain"
                )
            if split == "kfold":
                if fold_id in seen_folds:
                    raise ValueError(f"kfold: two checkpoints for fold {fold_id} (second: {path})")
                seen_folds.add(fold_id)
            train_idx, indices = split_indices(dataset, mode, fold_id, n_folds, seed)
            recorded_test = (meta.get("split") or {}).get("test_scene_ids")
            as_recorded = mode == recorded_mode and (split == "kfold" or (
                fold is None and folds is None and split_seed is None))
            if split != "train" and as_recorded and recorded_test is not None:
                here = {dataset[int(i)].scene_id for i in indices}
                if here != set(recorded_test):
                    report_warnings.append(
                        f"{path}: the held-out fold recomputed on {dataset_root} "
                        f"({len(here)} scenes) is not the one recorded at training "
                        f"({len(recorded_test)} scenes, {len(here ^ set(recorded_test))} differ): "
                        "another dataset or object-id table, so scored scenes may have been "
                        "trained on"
                    )
            if split == "train":  # the scenes it fitted: not the test fold, not the validation part
                held_out = set((meta.get("split") or {}).get("val_scene_ids") or ())
                indices = np.asarray([i for i in train_idx if dataset[int(i)].scene_id not in held_out],
                                     dtype=np.int64)
            if resolved_split is None:
                resolved_split = mode
        results = _evaluate_one(detector, dataset, indices, batch_size, progress,
                                f"evaluate fold {fold_id}" if fold_id is not None else "evaluate",
                                scene_objects)
        n_ok = sum(r["success"] for r in results)
        for r in results:
            r["fold"] = fold_id
        all_images += results
        fold_reports.append({
            "checkpoint": str(path),
            "fold": fold_id,
            "mode": mode,
            "accuracy": n_ok / len(results) if results else 0.0,
            "n_images": len(results),
            "n_success": n_ok,
        })
        if figures_dir is not None:
            prefix = f"fold{fold_id}_" if split == "kfold" else ""
            figures += _figures(detector, dataset, results, Path(figures_dir), n_figures, prefix)
    for w in report_warnings:
        warnings.warn(w, stacklevel=2)
    accuracies = [f["accuracy"] for f in fold_reports]
    report = {
        "split": resolved_split,
        "dataset": str(dataset_root),
        "checkpoints": [str(p) for p in paths],
        "dtype": detector.dtype,
        "refiner": None if refiner_used is None else str(refiner_used),
        "accuracy": float(np.mean(accuracies)),
        "accuracy_std": float(np.std(accuracies)) if len(accuracies) > 1 else 0.0,
        "n_images": len(all_images),
        "n_success": int(sum(r["success"] for r in all_images)),
        "iou_threshold": IOU_THRESHOLD,
        "angle_threshold_deg": ANGLE_THRESHOLD_DEG,
        **domain_summary(all_images),
        "folds": fold_reports,
        "images": all_images,
        "figures": figures,
        "warnings": report_warnings,
    }
    return report


def write_report(report: dict[str, Any], path: str | Path) -> Path:
    """Write the report as JSON, atomically."""
    return write_json_atomic(path, report)
