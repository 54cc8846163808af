"""``fvitgrasp dataset``: look at a dataset in the Cornell layout.

- ``fvitgrasp dataset show ROOT --index 3 --out x.png``: one scene's image with its ground
  truth drawn (positives green, negatives red);
- ``fvitgrasp dataset stats ROOT [--json]``: counts of images, positive and negative
  rectangles and dropped NaN rectangles;
- ``fvitgrasp dataset merge DIR``: join the shard manifests of a synthetic dataset rendered
  with ``simulate --generate-dataset DIR --shard i/K`` into ``DIR/manifest.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "dataset",
        help="look at a grasp dataset in the Cornell layout (draw a scene, count rectangles)",
        description="Inspect a dataset in the Cornell layout: numbered folders 01..10 or one "
        "flat folder of pcdXXXXr.png / pcdXXXXcpos.txt / pcdXXXXcneg.txt files. "
        "Examples: fvitgrasp dataset stats ROOT; fvitgrasp dataset show ROOT --index 3 --out x.png",
    )
    actions = parser.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)

    show = actions.add_parser(
        "show",
        help="draw one scene's ground-truth rectangles on its image and save a PNG",
        description="Draw one scene's ground truth (positives green, negatives red; the "
        "thicker, darker edges run along the gripper's closing direction) and save it as PNG.",
    )
    show.add_argument("root", metavar="ROOT", help="dataset folder")
    which = show.add_mutually_exclusive_group()
    which.add_argument(
        "--index", type=int, default=0, help="scene position in id order (default: 0, the first scene)"
    )
    which.add_argument("--scene", metavar="ID", default=None, help="scene id, e.g. pcd0103 (instead of --index)")
    show.add_argument("--out", required=True, metavar="PNG",
                      help="output image path; the format follows the extension, PNG without one "
                      "(written atomically)")
    show.add_argument(
        "--no-negatives", action="store_true", help="draw only the positive rectangles (default: draw both)"
    )
    show.add_argument("--thickness", type=int, default=2, help="line width in pixels (default: 2)")
    show.set_defaults(func=_show)

    stats = actions.add_parser(
        "stats",
        help="print counts: images, positive / negative rectangles, dropped NaN rectangles",
        description="Count the images and rectangles of a dataset in the Cornell layout.",
    )
    stats.add_argument("root", metavar="ROOT", help="dataset folder")
    stats.add_argument("--json", action="store_true", help="print the counts as one JSON object (default: text)")
    stats.set_defaults(func=_stats)

    merge = actions.add_parser(
        "merge",
        help="join the shard manifests of a synthetic dataset (simulate --generate-dataset --shard i/K)",
        description="K shards of 'fvitgrasp simulate --generate-dataset DIR --shard i/K' write their "
        "scenes into DIR (disjoint file names) and one manifest.shard-i-of-K.json each; this joins "
        "them into DIR/manifest.json after checking that all K are there, that they were written "
        "with the same settings and that no scene is in two. Shards rendered into separate folders "
        "are copied into one first (e.g. rsync -a shard*/ DIR/). "
        "Example: fvitgrasp dataset merge data/synth",
    )
    merge.add_argument("root", metavar="DIR", help="dataset folder holding the shard manifests")
    merge.set_defaults(func=_merge)


def _open(root: str):
    import warnings

    from fvitgrasp.data.cornell import CornellDataset, CornellWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CornellWarning)
        dataset = CornellDataset(root)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return dataset


def _show(args: argparse.Namespace) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "file")
    from PIL import Image

    from fvitgrasp.atomic import atomic_output
    from fvitgrasp.cli.main import UserError
    from fvitgrasp.data.draw import draw_scene

    dataset = _open(args.root)
    if args.scene is not None:
        try:
            index = dataset.index_of(args.scene)
        except KeyError as exc:
            raise UserError(str(exc.args[0])) from None
    else:
        index = args.index
        if not 0 <= index < len(dataset):
            raise UserError(f"--index {index} out of range: {args.root} has {len(dataset)} scenes (0..{len(dataset) - 1})")
    if args.thickness < 1:
        raise UserError(f"--thickness must be >= 1, found {args.thickness}")
    scene = dataset[index]
    image = draw_scene(
        scene.load_rgb(),
        positives=scene.positives,
        negatives=None if args.no_negatives else scene.negatives,
        thickness=args.thickness,
    )
    out = Path(args.out)
    if not out.parent.exists():
        raise UserError(f"--out {out}: folder {out.parent} does not exist")
    # the format follows the extension (x.jpg is a JPEG), PNG when there is none
    with atomic_output(out, suffix=out.suffix or ".png") as tmp:
        try:
            Image.fromarray(image).save(tmp)
        except (ValueError, KeyError) as exc:  # Pillow: unknown extension
            raise UserError(f"--out {out}: cannot write this image format ({exc}); use .png") from None
    print(
        f"{scene.scene_id}: {len(scene.positives)} positive, {len(scene.negatives)} negative "
        f"rectangles -> {out}"
    )
    return 0


def _stats(args: argparse.Namespace) -> int:
    stats = _open(args.root).stats()
    if args.json:
        print(json.dumps(stats, indent=2))
        return 0
    print(f"dataset:                 {stats['root']}")
    print(f"images:                  {stats['images']}")
    print(f"positive rectangles:     {stats['positives']}")
    print(f"negative rectangles:     {stats['negatives']}")
    print(f"dropped NaN rectangles:  {stats['dropped_nan_rectangles']}")
    print(f"skipped scenes:          {stats['skipped_scenes']}")
    print(f"depth images:            {stats['depth_images']}")
    return 0


def _merge(args: argparse.Namespace) -> int:
    from fvitgrasp.sim.synthetic import merge_shards

    merged = merge_shards(args.root)
    n = len(merged["scenes"])
    n_ok = sum("skipped" not in info for info in merged["scenes"].values())
    print(f"{args.root}/manifest.json: {n} scenes from {len(merged['merged_from'])} shards "
          f"({n_ok} written, {n - n_ok} skipped)")
    return 0
