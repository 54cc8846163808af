"""``fvitgrasp predict``: the grasp rectangle of one image, printed and drawn."""

from __future__ import annotations

import argparse

from fvitgrasp.cli.refiner import add_refiner_argument


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "predict",
        help="predict the grasp rectangle of one RGB image",
        description="Run a trained checkpoint on one RGB image (PNG / JPEG): prints the "
        "rectangle (cx, cy, theta in degrees, w, h, in the image's pixels) and, with --out, "
        "writes the image with the rectangle drawn in red (closing edges darker). "
        "Example: fvitgrasp predict runs/s/best.safetensors scene.png --out scene_grasp.png",
    )
    p.add_argument("checkpoint", metavar="CHECKPOINT",
                   help="a .safetensors checkpoint written by train, or a shipped name (drake-bin)")
    p.add_argument("image", metavar="IMAGE", help="RGB image file")
    p.add_argument("--out", default=None, metavar="X.png", help="write the drawn image here (default: none)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    add_refiner_argument(p)
    p.add_argument("--json", action="store_true",
                   help="print the rectangle as one JSON object {cx, cy, theta, w, h} (theta in "
                   "radians, the rest in image pixels) instead of text (default: text)")
    p.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "file")
    import json
    import math
    from pathlib import Path

    from PIL import Image

    from fvitgrasp.atomic import atomic_output
    from fvitgrasp.data.draw import draw_rects
    from fvitgrasp.data.images import read_rgb
    from fvitgrasp.inference import GraspDetector

    from fvitgrasp.devices import check_device

    check_device(args.device)
    rgb = read_rgb(args.image)
    detector = GraspDetector.from_checkpoint(args.checkpoint, device=args.device,
                                             refiner=args.refiner)
    rect = detector.predict(rgb)
    cx, cy, theta, w, h = (float(v) for v in rect.array[0])
    if args.json:
        print(json.dumps({"cx": cx, "cy": cy, "theta": theta, "w": w, "h": h}))
    else:
        print(f"grasp: cx={cx:.1f} cy={cy:.1f} theta={math.degrees(theta):.1f}deg w={w:.1f} h={h:.1f}")
    if args.out:
        out = Path(args.out)
        drawn = draw_rects(rgb, rect, color=(230, 0, 0), thickness=2)
        with atomic_output(out, suffix=out.suffix or ".png") as tmp:
            try:
                Image.fromarray(drawn).save(tmp)
            except (ValueError, KeyError) as exc:  # Pillow: unknown extension
                raise ValueError(f"--out {out}: cannot write this image format ({exc}); use .png") from None
        print(f"drawn: {out}")
    return 0
