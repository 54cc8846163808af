"""Trained checkpoints shipped inside the package, found by name.

``drake-bin``: FViT-Grasp (``fvit_grasp_xs``, ``rect_cossin`` head) trained on scenes
rendered in Drake (one YCB object dropped anywhere in the station's source bin, seen by
that bin's camera); its model card is ``docs/drake-bin.md``. ``drake-bin-zoom``: its
second stage, the same model trained on crops about a grasp at the camera's full
resolution, which refines ``drake-bin``'s rectangle (loaded with it by default, see
:data:`REFINERS`). Stored as fp16 safetensors with the config in the header (a JSON copy
beside it), loaded as float32.

Wherever the command line takes a checkpoint path it also takes one of these names
(``fvitgrasp evaluate drake-bin``, ``predict drake-bin``, ``simulate --detector drake-bin``);
in Python: ``GraspDetector.from_pretrained("drake-bin")``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["PRETRAINED", "REFINERS", "default_refiner", "pretrained_path", "resolve_checkpoint", "resolve_refiner"]

PRETRAINED: dict[str, str] = {
    "drake-bin": "drake-bin.safetensors",
    "drake-bin-zoom": "drake-bin-zoom.safetensors",
}
"""Shipped checkpoints: name -> file in this package folder."""

REFINERS: dict[str, str] = {
    "drake-bin": "drake-bin-zoom",
}
"""Shipped first-stage checkpoint -> the shipped zoom model that refines its predictions
(:class:`fvitgrasp.inference.GraspDetector`'s ``refiner``)."""


def pretrained_path(name: str) -> Path:
    """The file of shipped checkpoint ``name``; a ``ValueError`` listing the known names
    for any other name, ``FileNotFoundError`` when the package was installed without it."""
    if name not in PRETRAINED:
        raise ValueError(f"unknown pretrained checkpoint {name!r}; known: {', '.join(sorted(PRETRAINED))}")
    path = Path(str(resources.files(__name__).joinpath(PRETRAINED[name])))
    if not path.is_file():
        raise FileNotFoundError(f"pretrained checkpoint {name!r} is missing from the installed package ({path})")
    return path


def default_refiner(name_or_path: str | Path) -> str | None:
    """The shipped refiner of a shipped checkpoint (given by name or by its file's path),
    ``None`` for any other checkpoint."""
    text = str(name_or_path)
    for name, refiner in REFINERS.items():
        if text == name:
            return refiner
        try:
            if Path(text).resolve() == pretrained_path(name).resolve():
                return refiner
        except (FileNotFoundError, OSError):
            continue
    return None


def resolve_refiner(detector: str | Path, refiner: str | Path | None) -> str | Path | None:
    """The refiner a detector runs with: ``refiner`` itself (a zoom checkpoint's path or
    shipped name), ``None`` for ``None`` / ``"none"``, and for ``"auto"`` the shipped refiner
    of a shipped ``detector`` (:func:`default_refiner`)."""
    if refiner is None or str(refiner).lower() == "none":
        return None
    if str(refiner) == "auto":
        return default_refiner(detector)
    return refiner


def resolve_checkpoint(name_or_path: str | Path) -> Path:
    """A checkpoint path from a path or a shipped name.

    An existing path wins; a bare word without a folder or a suffix is taken as a name
    (an unknown one lists the known names); anything else is returned as a path, for the
    loader to report.
    """
    path = Path(name_or_path)
    if path.exists():
        return path
    text = str(name_or_path)
    if text in PRETRAINED or (len(path.parts) == 1 and not path.suffix):
        return pretrained_path(text)
    return path
