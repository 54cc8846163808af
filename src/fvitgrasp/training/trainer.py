"""``train(config)``: one training run of a grasp model with PyTorch Lightning.

Output directory layout::

    OUT/
      best.safetensors + best.json     project checkpoint, best accuracy on the validation part
                                       (carved out of the training folds; = last without one)
      last.safetensors + last.json     project checkpoint, latest state
      train_config.json                the run's TrainConfig
      lightning/last.ckpt              Lightning state for --resume (every N steps, and at the end)
      lightning/on_exception.ckpt      written if the run dies or is interrupted
      logs/version_K/metrics.csv       CSV log (plus TensorBoard events if tensorboard is installed)

Scaling: ``accelerator`` / ``devices`` / ``strategy`` / ``num_nodes`` go straight to
``lightning.Trainer``, so multi-GPU and multi-node DDP are Lightning's strategies (e.g.
``--devices 4 --strategy ddp --num-nodes 2`` under torchrun or SLURM).
"""

from __future__ import annotations

import importlib.util
import signal
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from fvitgrasp.atomic import write_json_atomic
from fvitgrasp.training.config import TrainConfig

PRECISIONS = ("32-true", "bf16-mixed", "16-mixed", "mixed")


@dataclass
class TrainResult:
    """What a finished run produced."""

    out_dir: Path
    best_path: Path
    last_path: Path
    global_step: int
    best_val_accuracy: float | None
    metrics: dict[str, float] = field(default_factory=dict)
    log_dir: Path | None = None
    is_global_zero: bool = True  # False in the other processes of a DDP run


def init_output_bias(model, dataset, indices, geometry, head_type: str) -> None:
    """Start the head's last layer at the mean target of the training positives (under the
    evaluation-time input map): the network then begins as the best constant predictor
    instead of at 0 (the top-left corner of the input), which a regression from scratch
    otherwise spends its first hundreds of steps getting to."""
    import numpy as np
    import torch

    from fvitgrasp.models.encoding import encode_targets

    targets = []
    for i in indices:
        scene = dataset[int(i)]
        width, height = _image_size(scene.rgb_path)
        if geometry.crop_centre == "grasp":  # a zoom input: each positive about its own centre
            for k in range(len(scene.positives)):
                A = geometry.affine((width, height), geometry.centre_of(scene.positives, k))
                targets.append(encode_targets(scene.positives[[k]].transformed(A), head_type,
                                              geometry.out_size))
        else:
            rects = scene.positives.transformed(geometry.affine((width, height)))
            targets.append(encode_targets(rects, head_type, geometry.out_size))
    if not targets:
        return
    mean = torch.as_tensor(np.concatenate(targets).mean(axis=0), dtype=torch.float32)
    last = model.head.mlp[-1]
    if head_type == "rect_cossin_mh":  # every hypothesis at the mean, the scores at 0
        from fvitgrasp.models.encoding import HYPOTHESES

        mean = torch.cat([mean.repeat(HYPOTHESES), torch.zeros(HYPOTHESES)])
    with torch.no_grad():
        last.bias.copy_(mean.to(last.bias.device))


def init_hypotheses_from(model, single, noise: float = 0.05, seed: int = 0) -> None:
    """Start a ``rect_cossin_mh`` ``model`` from a trained ``rect_cossin`` model ``single``
    of the same configuration otherwise: every weight copied, and hypothesis ``k`` of the
    last layer ``single``'s one rectangle turned by ``k x 180 / HYPOTHESES`` degrees (a
    rotation of its ``(cos 2theta, sin 2theta)`` rows), with Gaussian noise of ``noise`` x
    the layer's weight spread: winner-takes-all needs them apart to specialise, and the
    grasps a scene's labels may hold instead of the one predicted are mostly the same place
    closed along another axis. Scores start at 0."""
    import math

    import torch

    from fvitgrasp.models.encoding import HYPOTHESES

    src, dst = single.head.mlp[-1], model.head.mlp[-1]
    prefix = next(name for name, m in single.named_modules() if m is src)
    state = dict(single.state_dict())
    w, b = state.pop(prefix + ".weight"), state.pop(prefix + ".bias")
    missing, unexpected = model.load_state_dict(state, strict=False)
    if sorted(missing) != sorted([prefix + ".weight", prefix + ".bias"]) or unexpected:
        raise ValueError(f"cannot start the hypotheses from this model: missing {missing}, unexpected {unexpected}")
    gen = torch.Generator().manual_seed(seed)
    d = w.shape[0]
    with torch.no_grad():
        dst.weight.zero_()
        dst.bias.zero_()
        for k in range(HYPOTHESES):
            phi = 2 * math.pi * k / HYPOTHESES  # 2theta turns by twice the rectangle's turn
            turn = torch.eye(d)
            turn[2:4, 2:4] = torch.tensor([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
            dst.weight[k * d:(k + 1) * d] = turn @ w + noise * w.std() * torch.randn(w.shape, generator=gen)
            dst.bias[k * d:(k + 1) * d] = turn @ b


def init_from_checkpoint(model, name_or_path: str) -> None:
    """Start ``model`` from a project checkpoint (a path or a shipped name such as
    ``drake-bin``): fine-tuning. A checkpoint of another model, head or input size is refused
    with the fields that differ, before any weight is copied; the one exception is a
    ``rect_cossin`` checkpoint for a ``rect_cossin_mh`` model (:func:`init_hypotheses_from`)."""
    from fvitgrasp.models.checkpoint_io import config_differences, load_weights_into, read_sidecar
    from fvitgrasp.pretrained import resolve_checkpoint

    path = resolve_checkpoint(name_or_path)
    saved, _, _ = read_sidecar(path)
    differ = config_differences(saved, model.config)
    if set(differ) == {"head_type"} and differ["head_type"] == ("rect_cossin", "rect_cossin_mh"):
        from fvitgrasp.models.checkpoint_io import load_checkpoint

        single, _ = load_checkpoint(path, map_location="cpu")
        init_hypotheses_from(model, single)
        return
    if differ:
        raise ValueError(f"--init {name_or_path}: {path} holds another model ("
                         + ", ".join(f"{k} {there!r} there, {here!r} here" for k, (there, here) in differ.items())
                         + "); train with its --model, --head and --img-size")
    load_weights_into(model, path)


def drop_ungraspable(dataset, indices):
    """``indices`` less the scenes the dataset's manifest marks ``graspable: false``; a
    dataset without a manifest (Cornell) says nothing either way and is refused."""
    import numpy as np

    from fvitgrasp.data.manifest import scene_info

    info = scene_info(dataset.root)
    if not info:
        raise ValueError(f"--skip-ungraspable: {dataset.root} has no synthetic-dataset manifest.json "
                         "saying which scenes are graspable")
    skip = {stem for stem, scene in info.items() if scene.get("graspable") is False}
    keep = [int(i) for i in indices if dataset[int(i)].scene_id not in skip]
    return np.asarray(keep, dtype=np.int64)


def validation_scenes(cornell, train_idx, config: TrainConfig):
    """``(validation dataset, fit_idx, val_idx)``: every scene of ``config.val_dataset`` (less
    the ungraspable ones with ``skip_ungraspable``) with all of ``train_idx`` to fit, or the
    part :func:`~fvitgrasp.training.data.validation_split` carves out of ``train_idx``.

    A folder of other seeds is the fair judge of a fine-tune: a part of the training folder
    holds scenes the starting weights may have trained on, and peaks while the weights are
    still near those (docs/drake-bin.md, "Scenes by a wall drawn more often")."""
    import numpy as np

    from fvitgrasp.data.cornell import CornellDataset
    from fvitgrasp.training.data import validation_split

    if not config.val_dataset:
        fit_idx, val_idx = validation_split(cornell, train_idx, config.split, config.val_fraction,
                                            config.split_seed)
        return cornell, fit_idx, val_idx
    folder = Path(config.val_dataset)
    if not folder.is_dir():
        raise ValueError(f"--val-dataset {folder}: no such folder")
    if folder.resolve() == Path(cornell.root).resolve():
        raise ValueError(f"--val-dataset {folder} is the training folder; give a folder of other "
                         "scenes, or --val-fraction to carve a part out of this one")
    val_cornell = CornellDataset(folder)
    val_idx = np.arange(len(val_cornell), dtype=np.int64)
    if config.skip_ungraspable:
        val_idx = drop_ungraspable(val_cornell, val_idx)
    return val_cornell, np.asarray(train_idx, dtype=np.int64), val_idx


def _image_size(path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as image:  # the header only
        return image.size


def _on_gpu(accelerator: str) -> bool:
    import torch

    return accelerator in ("cuda", "gpu") or (accelerator == "auto" and torch.cuda.is_available())


def _cpu_bf16(given: bool | None = None) -> bool:
    """Whether this CPU computes bf16 natively: ``given`` when set, else as oneDNN reports."""
    if given is not None:
        return given
    import torch

    from fvitgrasp.inference import native_bf16

    return native_bf16(torch.device("cpu"))


def resolve_precision(precision: str, accelerator: str, cpu_bf16: bool | None = None) -> str:
    """``"mixed"`` -> ``"16-mixed"`` on CUDA; on a CPU ``"bf16-mixed"`` where it computes bf16
    natively (AVX512-BF16 / AMX; ``cpu_bf16``, default: ask oneDNN), else ``"32-true"``:
    emulated bf16 trained ~10x slower than fp32 on a 2-core AVX2 CPU (see
    :func:`precision_warning`). Other precisions pass through."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, found {precision!r}")
    if precision != "mixed":
        return precision
    if _on_gpu(accelerator):
        return "16-mixed"
    return "bf16-mixed" if _cpu_bf16(cpu_bf16) else "32-true"


def precision_warning(precision: str, accelerator: str, cpu_bf16: bool | None = None) -> str | None:
    """Why a resolved ``precision`` will be slow here, or None: ``bf16-mixed`` on a CPU
    without native bf16 runs every bf16 operation emulated (26 s against 2.4 s for fp32 per
    batch of 32 at 192 px on a 2-core AMD EPYC with AVX2 only)."""
    if precision != "bf16-mixed" or _on_gpu(accelerator):
        return None
    if _cpu_bf16(cpu_bf16):
        return None
    return ("--precision bf16-mixed on a CPU without native bf16 (no AVX512-BF16 or AMX): every bf16 "
            "operation is emulated, ~10x slower than 32-true (26 s against 2.4 s per batch of 32 at "
            "192 px on a 2-core AVX2 CPU); use --precision 32-true, or mixed, which picks it here")


def _parse_devices(devices: str | int) -> str | int:
    if isinstance(devices, int):
        return devices
    text = str(devices).strip()
    return int(text) if text.isdigit() else text


def find_resume_checkpoint(out_dir: Path, resume: str | None) -> Path | None:
    """The Lightning checkpoint to resume from.

    ``resume="auto"``: of ``OUT/lightning/last.ckpt`` and ``OUT/lightning/on_exception.ckpt``
    the one that got furthest (highest ``global_step``; the newer on a tie), skipping one
    that does not load (truncated), or ``None`` (fresh start) when neither exists. Any other
    value is a path that must exist.
    """
    if not resume:
        return None
    if resume != "auto":
        path = Path(resume)
        if not path.is_file():
            raise FileNotFoundError(f"--resume checkpoint {path} does not exist")
        if _checkpoint_step(path) is None:
            raise ValueError(f"--resume {path} is not a training checkpoint (a Lightning .ckpt from "
                             "OUT/lightning); an exported .safetensors model cannot resume a run")
        return path
    candidates = [p for p in (out_dir / "lightning" / "last.ckpt",
                              out_dir / "lightning" / "on_exception.ckpt") if p.is_file()]
    if not candidates:
        return None
    steps = {p: _checkpoint_step(p) for p in candidates}
    valid = [p for p in candidates if steps[p] is not None]
    if not valid:
        raise ValueError(f"{out_dir / 'lightning'}: no resumable checkpoint loads "
                         f"({', '.join(p.name for p in candidates)} unreadable); move the folder away to start afresh")
    return max(valid, key=lambda p: (steps[p], p.stat().st_mtime))


def _checkpoint_step(path: Path) -> int | None:
    """A Lightning checkpoint's ``global_step``, or None when it does not load."""
    import torch

    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except Exception:  # truncated or foreign files: torch raises several types
        return None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        return None
    return int(ckpt.get("global_step", 0))


def check_checkpoint_fits(module, path: Path) -> None:
    """Refuse a resume checkpoint whose weights do not fit ``module`` (another --model,
    --head or --img-size), naming how many tensors differ and the first of them."""
    import torch

    saved = torch.load(path, map_location="cpu", weights_only=False, mmap=True)["state_dict"]
    mine = module.state_dict()
    missing = [k for k in mine if k not in saved]
    unexpected = [k for k in saved if k not in mine]
    shapes = [k for k in mine if k in saved and tuple(saved[k].shape) != tuple(mine[k].shape)]
    if missing or unexpected or shapes:
        first = (f"{shapes[0]}: {tuple(saved[shapes[0]].shape)} there, {tuple(mine[shapes[0]].shape)} now"
                 if shapes else (missing or unexpected)[0])
        raise ValueError(f"--resume {path} holds another model ({len(missing)} tensors missing, "
                         f"{len(unexpected)} unexpected, {len(shapes)} of another shape; first: {first}); "
                         "resume with the --model, --head and --img-size it was trained with")


# settings a resumed run must share with the run it continues (they decide its data and model)
RESUME_FIXED = ("dataset", "split", "fold", "folds", "split_seed", "val_fraction", "val_dataset", "object_ids",
                "skip_ungraspable", "model", "head", "img_size", "crop_size", "crop_centre", "positive",
                "weight_by_positives")


def check_resume_settings(out_dir: Path, config: TrainConfig) -> None:
    """Refuse to resume a run with settings that change its data or model, naming them."""
    import json

    path = out_dir / "train_config.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    new = config.to_dict()
    changed = [k for k in RESUME_FIXED if k in old and old[k] != new[k]]
    if changed:
        raise ValueError(f"--resume: {out_dir} was trained with other settings "
                         f"({', '.join(f'--{k.replace(chr(95), chr(45))} {old[k]!r} there, {new[k]!r} now' for k in changed)}); "
                         "resume with the same ones or use another --out")


def _loggers(out_dir: Path) -> list:
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    loggers = [CSVLogger(save_dir=str(out_dir), name="logs")]
    if importlib.util.find_spec("tensorboard") or importlib.util.find_spec("tensorboardX"):
        loggers.append(TensorBoardLogger(save_dir=str(out_dir), name="tb"))
    return loggers


def train(config: TrainConfig, callbacks: Sequence[Any] = (), cache_images: bool = False,
          overwrite: bool = False) -> TrainResult:
    """Fit a grasp model as ``config`` says; returns where the checkpoints went.

    ``callbacks`` are extra Lightning callbacks (tests use them to interrupt a run);
    ``cache_images`` keeps decoded scene images in memory (small datasets).
    Raises ``KeyboardInterrupt`` if the run was interrupted (its state is in
    ``OUT/lightning/on_exception.ckpt`` and ``--resume`` continues it).
    """
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint

    from fvitgrasp import __version__
    from fvitgrasp.data.cornell import CornellDataset
    from fvitgrasp.training.data import (
        GraspEvaluationSet,
        GraspTrainingSet,
        InputGeometry,
        make_loader,
        split_indices,
    )
    from fvitgrasp.training.export import (
        ExceptionCheckpoint,
        ExportCheckpoints,
        TrainingClock,
        atomic_checkpoint_io,
    )
    from fvitgrasp.training.module import GraspLitModule

    from fvitgrasp.atomic import lock_folder

    out_dir = config.out_dir
    with lock_folder(out_dir, "train"):  # released when the run ends, however it ends
        resume_path = find_resume_checkpoint(out_dir, config.resume)
        if config.resume == "auto" and resume_path is None:
            print(f"fvitgrasp train: nothing to resume in {out_dir / 'lightning'}; starting fresh")
        elif config.resume is None and any((out_dir / "lightning" / n).is_file() for n in ("last.ckpt", "on_exception.ckpt")):
            if not overwrite:
                raise ValueError(f"{out_dir} already holds a run; pass --resume to continue it or --overwrite "
                                 "to start a fresh one over it")
            warnings.warn(f"{out_dir}: --overwrite: starting a fresh run over the one there", stacklevel=2)
        if resume_path is not None:
            check_resume_settings(out_dir, config)
        out_dir.mkdir(parents=True, exist_ok=True)
        L.seed_everything(config.seed, workers=True, verbose=False)

        cornell = CornellDataset(config.dataset, object_ids_path=config.object_ids)
        train_idx, test_idx = split_indices(
            cornell, config.split, config.fold, config.folds, config.split_seed
        )
        if config.skip_ungraspable:
            train_idx = drop_ungraspable(cornell, train_idx)
        # The test fold is never seen here: validation (and so best.safetensors) uses a part
        # carved out of the training folds, or another folder.
        val_cornell, fit_idx, val_idx = validation_scenes(cornell, train_idx, config)
        geometry = InputGeometry(config.img_size, config.crop_size, config.crop_centre)
        train_set = GraspTrainingSet(
            cornell, fit_idx, geometry, config.head, config.augment, config.positive, cache_images
        )
        train_loader = make_loader(train_set, config.batch_size, train=True,
                                   num_workers=config.num_workers, seed=config.seed,
                                   weights=train_set.draw_weights(config.weight_by_positives))
        val_loader = None
        if len(val_idx):
            val_set = GraspEvaluationSet(val_cornell, val_idx, geometry, cache_images,
                                         centre_offset_px=config.augment.max_translation_px
                                         if config.augment.enabled else 0.0)
            val_loader = make_loader(val_set, config.batch_size, train=False,
                                     num_workers=config.num_workers, seed=config.seed)

        module = GraspLitModule(
            model_name=config.model,
            head_type=config.head,
            img_size=config.img_size,
            lr=config.lr,
            weight_decay=config.weight_decay,
            warmup_steps=config.warmup_steps,
            loss=config.loss,
            pretrained=None if resume_path else config.pretrained,
            deform_impl=config.deform_impl,
        )
        if resume_path is None and config.init:
            init_from_checkpoint(module.model, config.init)
        elif resume_path is None:
            init_output_bias(module.model, cornell, fit_idx, geometry, config.head)
        else:
            check_checkpoint_fits(module, resume_path)
        metadata = {
            "fvitgrasp_version": __version__,
            "model_name": config.model,
            "head_type": config.head,
            "img_size": config.img_size,
            "crop_size": config.crop_size,
            "crop_centre": config.crop_centre,
            "split": {
                "mode": config.split,
                "fold": config.fold,
                "folds": config.folds,
                "seed": config.split_seed,
                # absolute, so evaluate finds the table from any working directory
                "object_ids": str(Path(config.object_ids).resolve()) if config.object_ids else None,
                "dataset_size": len(cornell),
                "test_scene_ids": [cornell[int(i)].scene_id for i in test_idx],
                "val_fraction": config.val_fraction,
                "val_dataset": str(Path(config.val_dataset).resolve()) if config.val_dataset else None,
                "val_scene_ids": [val_cornell[int(i)].scene_id for i in val_idx],
            },
            # what best.safetensors was chosen on: never the test fold
            "selection": "validation" if len(val_idx) else "last",
            "train_config": config.to_dict(),
        }
        write_json_atomic(out_dir / "train_config.json", config.to_dict())

        ckpt_dir = out_dir / "lightning"
        exporter = ExportCheckpoints(out_dir, metadata)
        all_callbacks = [
            ModelCheckpoint(dirpath=str(ckpt_dir), save_top_k=0, save_last=True,
                            every_n_train_steps=config.checkpoint_every, enable_version_counter=False),
            ExceptionCheckpoint(ckpt_dir / "on_exception.ckpt"),
            exporter,
            TrainingClock(),
            *callbacks,
        ]
        precision = resolve_precision(config.precision, config.accelerator)
        slow = precision_warning(precision, config.accelerator)
        if slow:
            warnings.warn(slow, stacklevel=2)
        trainer = L.Trainer(
            plugins=[atomic_checkpoint_io()],
            max_epochs=config.epochs if config.epochs > 0 else -1,
            max_steps=config.max_steps,
            accelerator=config.accelerator,
            devices=_parse_devices(config.devices),
            strategy=config.strategy,
            num_nodes=config.num_nodes,
            precision=precision,
            logger=_loggers(out_dir),
            callbacks=all_callbacks,
            check_val_every_n_epoch=config.val_every,
            num_sanity_val_steps=0,
            log_every_n_steps=max(1, min(50, len(train_loader))),
            enable_progress_bar=config.progress_bar,
            enable_model_summary=False,
            default_root_dir=str(out_dir),
        )
        sigint = signal.getsignal(signal.SIGINT)
        try:
            trainer.fit(module, train_loader, val_loader,
                        ckpt_path=str(resume_path) if resume_path else None)
        except SystemExit as exc:  # Lightning turns Ctrl-C into sys.exit(1) after saving state
            if sigint is not None and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, sigint)  # Lightning ignores SIGINT from then on
            if trainer.interrupted:
                raise KeyboardInterrupt(
                    f"training interrupted at step {trainer.global_step}; "
                    f"continue with --resume (state in {ckpt_dir})"
                ) from exc
            raise
        # Lightning's own resume checkpoint at the very end, so a finished run can be extended.
        trainer.save_checkpoint(str(ckpt_dir / "last.ckpt"), weights_only=False)
        if trainer.is_global_zero:  # finished: an older interruption's state is stale now
            (ckpt_dir / "on_exception.ckpt").unlink(missing_ok=True)
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
        log_dir = Path(trainer.loggers[0].log_dir) if trainer.loggers else None
        return TrainResult(
            out_dir=out_dir,
            best_path=exporter.best_path,
            last_path=exporter.last_path,
            global_step=int(trainer.global_step),
            best_val_accuracy=exporter.best_score,
            metrics=metrics,
            log_dir=log_dir,
            is_global_zero=trainer.is_global_zero,
        )
