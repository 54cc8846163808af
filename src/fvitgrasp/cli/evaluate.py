"""``fvitgrasp evaluate``: rectangle-metric accuracy of a trained checkpoint."""

from __future__ import annotations

import argparse

from fvitgrasp.cli.refiner import add_refiner_argument

DESCRIPTION = """\
Score a checkpoint with the Cornell rectangle metric (a prediction is correct when some
positive rectangle has an angle difference < 30 deg and an IoU > 0.25 with it), on the
deterministic centre crop the model was trained with (and, with a --refiner, the zoom
model's crop about that prediction's centre). Prints the accuracy; writes a JSON
report (--out) with per-image results and, with --figures, example grids (ground truth
green, prediction red) of successes and failures.

--split image|object scores the held-out test fold (by default the fold recorded in the
checkpoint; training never saw it, and picked best.safetensors on a validation part of
its training folds). --split kfold takes one checkpoint per fold (several paths, or a
folder of fold*/best.safetensors from `fvitgrasp train --fold all`) and reports the mean
over folds. --split all scores every scene; --split train the scenes the checkpoint
fitted (a fit diagnostic, not a result).

On a synthetic dataset (`fvitgrasp simulate --generate-dataset`) it also reports how
often the predicted centre lies on the object (from each scene's object mask) and a
table per object; the JSON report carries them as `centre_on_object` and `per_object`.

examples:
  fvitgrasp evaluate runs/s/best.safetensors --dataset /data/cornell --out report.json --figures fig/
  fvitgrasp evaluate runs/s5 --dataset /data/cornell --split kfold --out kfold.json
  fvitgrasp evaluate drake-bin --dataset data/synth_test --split all --out synth.json
  fvitgrasp evaluate drake-bin --refiner none --dataset data/synth_test --split all   # first stage alone
"""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="rectangle-metric accuracy of a checkpoint on a Cornell-layout dataset",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("checkpoint", nargs="+", metavar="CHECKPOINT",
                   help="a .safetensors checkpoint or a shipped name (drake-bin); several, or a "
                   "folder of fold*/, for --split kfold")
    p.add_argument("--dataset", required=True, metavar="ROOT", help="dataset folder in the Cornell layout")
    p.add_argument("--split", choices=("image", "object", "kfold", "all", "train"), default=None,
                   help="which scenes to score (default: the split recorded in the checkpoint)")
    p.add_argument("--fold", type=int, default=None,
                   help="held-out fold for --split image|object (default: the checkpoint's fold)")
    p.add_argument("--folds", type=int, default=None, help="number of folds (default: the checkpoint's)")
    p.add_argument("--split-seed", type=int, default=None, help="fold-assignment seed (default: the checkpoint's)")
    p.add_argument("--object-ids", default=None, metavar="PATH",
                   help="Cornell object-id table for object-wise splits (default: the one recorded "
                   "in the checkpoint, if that file exists)")
    p.add_argument("--batch-size", type=int, default=16, help="images per forward pass (default: 16)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--dtype", choices=("fp32", "bf16", "auto"), default="fp32",
                   help="arithmetic of the inference copy: fp32, bf16 (weights cast once), or auto "
                   "(bf16 where the device computes it natively); scores the precision a station "
                   "would run (default: fp32)")
    add_refiner_argument(p)
    p.add_argument("--out", default=None, metavar="REPORT.json", help="write the JSON report here (default: none)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="write successes.png / failures.png example grids here (default: none)")
    p.add_argument("--n-figures", type=int, default=8, help="tiles per grid (default: 8)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "file")
    from fvitgrasp.devices import check_device
    from fvitgrasp.evaluation.evaluate import evaluate, write_report

    check_device(args.device)

    checkpoint = args.checkpoint[0] if len(args.checkpoint) == 1 else args.checkpoint
    report = evaluate(
        checkpoint,
        args.dataset,
        split=args.split,
        fold=args.fold,
        folds=args.folds,
        split_seed=args.split_seed,
        object_ids=args.object_ids,
        batch_size=args.batch_size,
        device=args.device,
        dtype=args.dtype,
        refiner=args.refiner,
        figures_dir=args.figures,
        n_figures=args.n_figures,
        progress=not args.no_progress,
    )
    for fold in report["folds"]:
        if len(report["folds"]) > 1:
            print(f"fold {fold['fold']}: accuracy {fold['accuracy']:.4f} "
                  f"({fold['n_success']}/{fold['n_images']})")
    spread = f" +- {report['accuracy_std']:.4f} over {len(report['folds'])} folds" if len(report["folds"]) > 1 else ""
    if report.get("refiner"):
        print(f"refined by {report['refiner']}")
    print(f"split {report['split']}: accuracy {report['accuracy']:.4f}{spread} "
          f"({report['n_success']}/{report['n_images']} images)")
    if "centre_on_object" in report:
        print(f"centre on the object: {report['centre_on_object']:.4f}")
    if "accuracy_graspable" in report:
        print(f"over the {report['n_graspable']} graspable scenes: accuracy {report['accuracy_graspable']:.4f}, "
              f"centre on the object {report.get('centre_on_object_graspable', float('nan')):.4f}")
    for name, row in report.get("per_object", {}).items():
        on = f", centre on object {row['centre_on_object']:.3f}" if "centre_on_object" in row else ""
        print(f"  {name:<22} accuracy {row['accuracy']:.3f} ({row['n_images']} images){on}")
    if args.out:
        print(f"report: {write_report(report, args.out)}")
    for path in report["figures"]:
        print(f"figure: {path}")
    return 0
