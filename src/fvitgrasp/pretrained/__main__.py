"""``python -m fvitgrasp.pretrained CHECKPOINT NAME``: store a trained checkpoint in this package
folder as shipped checkpoint ``NAME`` (fp16 weights, config in the header, JSON copy beside it).

This is how ``drake-bin`` was made from ``runs/drake_bin/best.safetensors`` (see docs/drake-bin.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import torch

    from fvitgrasp.models.checkpoint_io import load_checkpoint, save_checkpoint
    from fvitgrasp.pretrained import PRETRAINED

    p = argparse.ArgumentParser(prog="python -m fvitgrasp.pretrained", description=__doc__)
    p.add_argument("checkpoint", help="a .safetensors checkpoint written by fvitgrasp train")
    p.add_argument("name", choices=sorted(PRETRAINED), help="the shipped name it becomes")
    args = p.parse_args(argv)
    model, metadata = load_checkpoint(args.checkpoint)
    metadata = {**metadata, "exported_from": str(Path(args.checkpoint).resolve()), "stored_dtype": "float16"}
    dest = Path(__file__).with_name(PRETRAINED[args.name])
    path = save_checkpoint(dest, model, metadata, dtype=torch.float16)
    print(f"{args.name}: {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
