"""The ``--refiner`` option of the commands that run a detector (evaluate, predict, and the
hybrid's ``--detector-refiner``): which zoom model refines the detector's rectangle. The
text goes as it is to :func:`fvitgrasp.pretrained.resolve_refiner` (through ``GraspDetector``
and ``evaluate``), which reads ``auto`` and ``none``."""

from __future__ import annotations

import argparse

REFINER_HELP = ("a zoom checkpoint (trained with --crop-centre grasp) that refines the detector's "
                "rectangle on a crop about its centre, a shipped name, 'auto' (the shipped refiner of a "
                "shipped detector: drake-bin-zoom for drake-bin; none for other checkpoints) or 'none' "
                "(the first stage alone) (default: auto)")


def add_refiner_argument(p: argparse.ArgumentParser, flag: str = "--refiner", prefix: str = "") -> None:
    p.add_argument(flag, default="auto", metavar="CKPT", help=prefix + REFINER_HELP)
