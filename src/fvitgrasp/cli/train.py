"""``fvitgrasp train``: fit a grasp detector on a Cornell-layout dataset."""

from __future__ import annotations

import argparse

from fvitgrasp.training.config import (
    CROP_CENTRES,
    HEAD_TYPES,
    LOSSES,
    POSITIVE_MODES,
    SPLIT_MODES,
    AugmentConfig,
    TrainConfig,
)

DESCRIPTION = """\
Train a grasp-rectangle detector (FViT-Grasp: LITv2 backbone + regression head) on a dataset
in the Cornell layout, with the Cornell protocol: k-fold cross-validation (image-wise or
object-wise), one random positive rectangle per image per epoch, random joint
augmentation, validation with the rectangle metric on un-augmented centre crops of a
validation part carved out of the training folds (--val-fraction); the held-out test fold
is never seen, not even to pick the best checkpoint.

Writes OUT/best.safetensors (best validation accuracy) and OUT/last.safetensors (each with
a .json config), Lightning state in OUT/lightning/ for --resume, and CSV logs in OUT/logs/.
With --fold all, every fold is trained into OUT/fold<K>/ (what `fvitgrasp evaluate OUT
--split kfold` reads).

examples:
  fvitgrasp train --dataset /data/cornell --out runs/s --pretrained litv2_s.pth --precision mixed
  fvitgrasp train --dataset /data/cornell --out runs/s5 --fold all      # 5-fold cross-validation
  fvitgrasp train --dataset ROOT --out /tmp/smoke --model fvit_grasp_tiny --img-size 64 --max-steps 2
"""


def _fold(text: str) -> int | str:
    if text == "all":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--fold must be an integer or 'all', found {text!r}") from None


def register(subparsers) -> None:
    defaults = TrainConfig(dataset="", out="")
    aug = AugmentConfig()
    p = subparsers.add_parser(
        "train",
        help="train a grasp detector on a Cornell-layout dataset",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--dataset", required=True, metavar="ROOT",
                   help="dataset folder in the Cornell layout (flat or numbered sub-folders)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder for checkpoints and logs")
    g = p.add_argument_group("model")
    g.add_argument("--model", default=defaults.model,
                   help="registered model name: fvit_grasp_s / _m / _b (LITv2-S/M/B), fvit_grasp_xs "
                   "(the shipped drake-bin detector's), fvit_grasp_tiny (tests), resnet50 (baseline with the same head); an unknown name lists the "
                   f"registered ones (default: {defaults.model})")
    g.add_argument("--head", choices=HEAD_TYPES, default=defaults.head,
                   help="head / target encoding: rect (x, y, theta, w, h), rect_cossin "
                   "(cos 2theta, sin 2theta), polygon (4 corners), rect_cossin_mh (4 rect_cossin hypotheses "
                   "and a score each, trained winner-takes-all; the best-scored is the answer) "
                   f"(default: {defaults.head})")
    g.add_argument("--img-size", type=int, default=defaults.img_size,
                   help=f"square model input side in pixels, a multiple of 32 (default: {defaults.img_size})")
    g.add_argument("--crop-size", type=int, default=defaults.crop_size,
                   help="side of the square crop of the scene that is resized to the input (centred as "
                   "--crop-centre says), "
                   f"in scene pixels (default: {defaults.crop_size})")
    g.add_argument("--crop-centre", choices=CROP_CENTRES, default=defaults.crop_centre,
                   help="where that crop is centred: image (a detector on its own) or grasp (a zoom "
                   "model that refines a first stage: crops about a random positive, shifted by "
                   "--max-translation; give it to a detector as its refiner, e.g. `fvitgrasp evaluate "
                   f"COARSE --refiner ZOOM`) (default: {defaults.crop_centre})")
    g.add_argument("--pretrained", default=None, metavar="PATH",
                   help="official LITv2 ImageNet checkpoint (litv2_s.pth) to initialise the "
                   "backbone (default: train from scratch)")
    g.add_argument("--init", default=None, metavar="CKPT",
                   help="fvitgrasp checkpoint (a .safetensors path or a shipped name such as drake-bin) "
                   "whose weights start the run, to fine-tune it; it must have this run's --model, "
                   "--head and --img-size (a rect_cossin one may start --head rect_cossin_mh: its "
                   "rectangle starts all four) (default: none)")
    g.add_argument("--deform-impl", choices=("gather", "torchvision"), default=defaults.deform_impl,
                   help="deformable token merging: gather (grid_sample + matmul, exact, ~2x faster to "
                   f"train on a CPU) or torchvision's deform_conv2d (default: {defaults.deform_impl})")
    g = p.add_argument_group("protocol")
    g.add_argument("--split", choices=SPLIT_MODES, default=defaults.split,
                   help="cross-validation split: image-wise, object-wise, or all (every scene trains, "
                   f"no test fold: the test set is another folder) (default: {defaults.split})")
    g.add_argument("--fold", type=_fold, default=defaults.fold,
                   help=f"held-out fold index, or 'all' to train every fold (default: {defaults.fold})")
    g.add_argument("--folds", type=int, default=defaults.folds,
                   help=f"number of cross-validation folds (default: {defaults.folds})")
    g.add_argument("--split-seed", type=int, default=defaults.split_seed,
                   help=f"seed of the fold assignment (default: {defaults.split_seed})")
    g.add_argument("--val-fraction", type=float, default=None,
                   help="share of the training folds held out for validation, which picks "
                   "best.safetensors (objects stay whole under --split object); 0 = no "
                   f"validation, best = last (default: {defaults.val_fraction:g}, or 0 with "
                   "--val-dataset)")
    g.add_argument("--val-dataset", default=None, metavar="DIR",
                   help="validate on every scene of this folder instead of a part of the training "
                   "folds: scenes of other seeds, which neither this run nor the --init weights "
                   "trained on (default: none)")
    g.add_argument("--object-ids", default=None, metavar="PATH",
                   help="Cornell object-id table for --split object (default: contiguous "
                   "blocks of scenes stand in for objects)")
    g.add_argument("--skip-ungraspable", action="store_true",
                   help="leave out (of training and validation) the scenes a synthetic dataset's "
                   "manifest marks graspable: false, e.g. a cracker box lying flat (default: keep them)")
    g.add_argument("--positive", choices=POSITIVE_MODES, default=defaults.positive,
                   help="which positive rectangle the loss uses: a random one per image per epoch "
                   "(Cornell protocol), the one nearest to the prediction (scenes with many valid "
                   f"grasps, e.g. synthetic ones), or always the first (default: {defaults.positive})")
    g.add_argument("--weight-by-positives", type=float, default=defaults.weight_by_positives, metavar="P",
                   help="draw training scenes with probability proportional to (their positive "
                   "rectangles)^-P, with replacement: scenes with few valid grasps (a box against a "
                   "bin wall, only grasps along the wall) come up more often; 0 = shuffled epochs, "
                   f"every scene once (default: {defaults.weight_by_positives:g})")
    g.add_argument("--colour-jitter", type=float, default=aug.colour_jitter,
                   help="random brightness / contrast / saturation factors in [1-j, 1+j] and hue in "
                   f"[-j/4, j/4] (default: {aug.colour_jitter:g}, off)")
    g.add_argument("--max-translation", type=float, default=aug.max_translation_px, metavar="PX",
                   help="random shift of the crop window, uniform in +-PX scene pixels on each axis "
                   f"(default: {aug.max_translation_px:g})")
    g.add_argument("--no-augment", action="store_true",
                   help="train on the deterministic crop (default: random rotation, "
                   f"translation, zoom: +-{aug.max_rotation_deg:g} deg, "
                   f"+-(--max-translation) px, {aug.zoom_range})")
    g = p.add_argument_group("optimisation")
    g.add_argument("--epochs", type=int, default=None,
                   help=f"epochs (default: {defaults.epochs}, or unlimited when --max-steps is given)")
    g.add_argument("--max-steps", type=int, default=defaults.max_steps,
                   help="stop after this many optimiser steps (default: -1, no limit)")
    g.add_argument("--batch-size", type=int, default=defaults.batch_size,
                   help=f"batch size per device (default: {defaults.batch_size})")
    g.add_argument("--lr", type=float, default=defaults.lr,
                   help=f"AdamW peak learning rate (default: {defaults.lr:g})")
    g.add_argument("--weight-decay", type=float, default=defaults.weight_decay,
                   help=f"AdamW weight decay, not applied to biases / norms (default: {defaults.weight_decay:g})")
    g.add_argument("--warmup-steps", type=int, default=defaults.warmup_steps,
                   help=f"linear warm-up steps before the cosine decay (default: {defaults.warmup_steps})")
    g.add_argument("--loss", choices=LOSSES, default=defaults.loss,
                   help=f"regression loss on the normalised targets (default: {defaults.loss})")
    g.add_argument("--seed", type=int, default=defaults.seed,
                   help=f"seed of initialisation, sampling and augmentation (default: {defaults.seed})")
    g = p.add_argument_group("trainer")
    g.add_argument("--precision", choices=("32-true", "bf16-mixed", "16-mixed", "mixed"),
                   default=defaults.precision,
                   help="numeric precision; 'mixed' = 16-mixed on a GPU, bf16-mixed on a CPU "
                   "with native bf16 (AVX512-BF16 or AMX), else 32-true (emulated bf16 trains ~10x "
                   f"slower than fp32; bf16-mixed there warns) (default: {defaults.precision})")
    g.add_argument("--accelerator", default=defaults.accelerator,
                   help=f"cpu, gpu, cuda, mps or auto (default: {defaults.accelerator})")
    g.add_argument("--devices", default=defaults.devices,
                   help=f"devices per node: a count, a list '0,1' or auto (default: {defaults.devices})")
    g.add_argument("--strategy", default=defaults.strategy,
                   help=f"Lightning strategy, e.g. ddp, ddp_spawn, fsdp (default: {defaults.strategy})")
    g.add_argument("--num-nodes", type=int, default=defaults.num_nodes,
                   help=f"number of nodes for multi-node DDP (default: {defaults.num_nodes})")
    g.add_argument("--num-workers", type=int, default=defaults.num_workers,
                   help=f"DataLoader worker processes (default: {defaults.num_workers})")
    g.add_argument("--val-every", type=int, default=defaults.val_every,
                   help=f"validate (on the --val-fraction part or --val-dataset) every N epochs (default: {defaults.val_every})")
    g.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every,
                   help="write the Lightning resume checkpoint every N steps "
                   f"(default: {defaults.checkpoint_every}; also at the end and on interruption)")
    g.add_argument("--resume", nargs="?", const="auto", default=None, metavar="CKPT",
                   help="resume: without a value, from OUT/lightning (whichever of last.ckpt / "
                   "on_exception.ckpt got furthest, the newer on a tie, skipping one that does not "
                   "load; fresh start if none); or from the given .ckpt file")
    g.add_argument("--overwrite", action="store_true",
                   help="start a fresh run in an --out that holds one (default: refuse; --resume continues it)")
    g.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=handle)


def config_from_args(args: argparse.Namespace, fold: int, out: str) -> TrainConfig:
    """The TrainConfig of one fold from parsed arguments."""
    epochs = args.epochs
    if epochs is None:
        epochs = -1 if args.max_steps > 0 else TrainConfig.epochs
    return TrainConfig(
        dataset=args.dataset,
        out=out,
        model=args.model,
        head=args.head,
        split=args.split,
        fold=fold,
        folds=args.folds,
        split_seed=args.split_seed,
        val_fraction=(args.val_fraction if args.val_fraction is not None
                      else 0.0 if args.val_dataset else TrainConfig.val_fraction),
        val_dataset=args.val_dataset,
        object_ids=args.object_ids,
        skip_ungraspable=args.skip_ungraspable,
        positive=args.positive,
        weight_by_positives=args.weight_by_positives,
        augment=AugmentConfig(enabled=not args.no_augment, colour_jitter=args.colour_jitter,
                              max_translation_px=args.max_translation),
        img_size=args.img_size,
        crop_size=args.crop_size,
        crop_centre=args.crop_centre,
        pretrained=args.pretrained,
        init=args.init,
        deform_impl=args.deform_impl,
        epochs=epochs,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        lr=args.lr,
        weight_decay=args.weight_decay,
        warmup_steps=args.warmup_steps,
        loss=args.loss,
        seed=args.seed,
        precision=args.precision,
        accelerator=args.accelerator,
        devices=args.devices,
        strategy=args.strategy,
        num_nodes=args.num_nodes,
        num_workers=args.num_workers,
        val_every=args.val_every,
        checkpoint_every=args.checkpoint_every,
        progress_bar=not args.no_progress,
        resume=args.resume,
    )


def handle(args: argparse.Namespace) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "dir")
    from pathlib import Path

    from fvitgrasp.devices import check_accelerator
    from fvitgrasp.training.trainer import train

    check_accelerator(args.accelerator)
    if args.fold == "all":
        if args.resume not in (None, "auto"):
            raise ValueError("--fold all resumes each fold from its own folder: use --resume without a path")
        runs = [(k, str(Path(args.out) / f"fold{k}")) for k in range(args.folds)]
    else:
        runs = [(args.fold, args.out)]
    for fold, out in runs:
        result = train(config_from_args(args, fold, out), overwrite=args.overwrite)
        if not result.is_global_zero:
            continue
        acc = result.best_val_accuracy
        print(
            f"fold {fold}: {result.global_step} steps, best val accuracy "
            f"{'n/a' if acc is None else f'{acc:.4f}'}; best: {result.best_path}, last: {result.last_path}"
        )
    return 0
