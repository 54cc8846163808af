"""The Cornell Grasp Dataset in the layout it ships in.

A scene ``pcdXXXX`` is:

- ``pcdXXXXr.png``: the RGB image (640x480 in the real dataset);
- ``pcdXXXXd.tiff``: optional float32 depth (metres), as made by the common Cornell
  depth-conversion step;
- ``pcdXXXXcpos.txt`` / ``pcdXXXXcneg.txt``: positive / negative grasp rectangles, 4 lines
  of ``x y`` per rectangle, in the Cornell corner order (see
  :meth:`fvitgrasp.geometry.rects.GraspRects.from_corners`). Files have CRLF line ends and
  trailing spaces; some rectangles have ``NaN NaN`` lines.

The scenes lie either in numbered folders (``01`` .. ``10``, the original download) or all
in one flat folder (the Kaggle mirror); both are found from the root. The synthetic scenes
of ``fvitgrasp.sim`` are written in the same layout.

Parsing rules (a user's broken file gets an error naming the file and line):

- blank lines are ignored; every other line must hold exactly two numbers;
- the number of coordinate lines must be a multiple of 4;
- a rectangle with a ``NaN`` in any of its 4 lines is dropped (the dataset itself has
  these), counted in :meth:`CornellDataset.stats` and reported in one warning per dataset;
- a positive file must hold at least one line; a negative file may be empty or absent;
- a scene whose positives were all ``NaN`` is skipped (also warned and counted), because
  every consumer of a scene expects at least one positive grasp.

Rectangles are parsed when the dataset is opened (small text files; errors surface at
once); images are read only by :meth:`CornellScene.load_rgb` / :meth:`load_depth`.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fvitgrasp.geometry.rects import GraspRects

__all__ = [
    "CornellScene",
    "CornellDataset",
    "CornellFormatError",
    "CornellWarning",
    "read_rectangle_file",
    "RectangleFile",
]

_RGB_RE = re.compile(r"^pcd(\d{4})r\.png$")
_FOLDER_RE = re.compile(r"^\d{1,3}$")


class CornellFormatError(ValueError):
    """A Cornell file that cannot be read as the dataset defines it (names file and line)."""


class CornellWarning(UserWarning):
    """Something the dataset itself does (NaN rectangles) that was handled by skipping."""


@dataclass(frozen=True)
class RectangleFile:
    """The rectangles of one ``cpos`` / ``cneg`` file and the ``NaN`` ones that were dropped.

    ``dropped_lines`` holds the first line number (1-based) of each dropped rectangle,
    ``lines`` that of each kept one (same order as ``rects``).
    """

    rects: GraspRects
    dropped_lines: tuple[int, ...]
    lines: tuple[int, ...] = ()


def read_rectangle_file(path: str | Path, allow_empty: bool = False) -> RectangleFile:
    """Read a Cornell rectangle file (4 lines of ``x y`` per rectangle).

    Raises :class:`CornellFormatError` naming the file (and line) for an unreadable file, a
    line that is not two numbers, a count of lines that is not a multiple of 4, or (unless
    ``allow_empty``) a file without any rectangle line.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: rectangle file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CornellFormatError(f"{path}: cannot read rectangle file ({exc})") from None
    points: list[tuple[float, float]] = []
    line_numbers: list[int] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) != 2:
            raise CornellFormatError(
                f"{path}, line {number}: expected two numbers 'x y', found {raw.strip()!r}"
            )
        try:
            x, y = float(tokens[0]), float(tokens[1])
        except ValueError:
            raise CornellFormatError(
                f"{path}, line {number}: expected two numbers 'x y', found {raw.strip()!r}"
            ) from None
        if math.isinf(x) or math.isinf(y):
            raise CornellFormatError(f"{path}, line {number}: infinite coordinate {raw.strip()!r}")
        points.append((x, y))
        line_numbers.append(number)
    if not points:
        if allow_empty:
            return RectangleFile(GraspRects.empty(), ())
        raise CornellFormatError(f"{path}: empty rectangle file (expected 4 lines of 'x y' per rectangle)")
    if len(points) % 4 != 0:
        complete = len(points) // 4
        last_good = line_numbers[4 * complete - 1] if complete else 0
        raise CornellFormatError(
            f"{path}, line {line_numbers[4 * complete]}: {len(points)} coordinate lines, not a "
            f"multiple of 4 (4 lines per rectangle); the last complete rectangle ends at line "
            f"{last_good}, lines {line_numbers[4 * complete]}-{line_numbers[-1]} are left over"
        )
    corners = np.asarray(points, dtype=np.float64).reshape(-1, 4, 2)
    has_nan = np.isnan(corners).any(axis=(1, 2))
    dropped = tuple(line_numbers[4 * i] for i in np.flatnonzero(has_nan))
    kept = tuple(line_numbers[4 * i] for i in np.flatnonzero(~has_nan))
    return RectangleFile(GraspRects.from_corners(corners[~has_nan]), dropped, kept)


@dataclass(frozen=True)
class CornellScene:
    """One scene: its files and its rectangles (images are read on demand)."""

    scene_id: str
    rgb_path: Path
    depth_path: Path | None
    positives: GraspRects
    negatives: GraspRects
    dropped_nan: int = 0

    def load_rgb(self) -> np.ndarray:
        """The RGB image, ``(H, W, 3)`` uint8 (any Pillow mode is converted to RGB)."""
        from fvitgrasp.data.images import ImageReadError, read_rgb

        try:
            return read_rgb(self.rgb_path)
        except ImageReadError as exc:
            raise CornellFormatError(str(exc)) from None

    def load_depth(self) -> np.ndarray | None:
        """The depth image ``(H, W)`` float32 in metres, or ``None`` when the scene has none."""
        if self.depth_path is None:
            return None
        import tifffile

        try:
            depth = tifffile.imread(self.depth_path)
        except FileNotFoundError:
            raise FileNotFoundError(f"{self.depth_path}: depth file not found") from None
        except Exception as exc:  # tifffile raises several private error types
            raise CornellFormatError(f"{self.depth_path}: cannot read depth image ({exc})") from None
        depth = np.squeeze(np.asarray(depth))
        if depth.ndim != 2:
            raise CornellFormatError(
                f"{self.depth_path}: expected a single-channel (H, W) depth image, found shape {depth.shape}"
            )
        return depth.astype(np.float32, copy=False)


def _scene_folders(root: Path) -> list[Path]:
    """The root itself (flat layout) and its numbered sub-folders (``01`` .. ``10``)."""
    folders = [root]
    folders += sorted(p for p in root.iterdir() if p.is_dir() and _FOLDER_RE.match(p.name))
    return folders


class CornellDataset:
    """The scenes under ``root`` in the Cornell layout, sorted by scene id.

    ``object_ids_path``, when given, is a text file mapping scenes to objects (see
    :func:`fvitgrasp.data.splits.load_object_ids`); :attr:`object_ids` then holds one id per
    scene, for object-wise splits. Without it :attr:`object_ids` is ``None`` and object-wise
    splits fall back to contiguous blocks of scenes (Cornell numbers the images of one
    object consecutively).
    """

    def __init__(self, root: str | Path, object_ids_path: str | Path | None = None):
        self.root = Path(root)
        if not self.root.exists():
            raise FileNotFoundError(f"{self.root}: dataset folder not found")
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: not a folder (expected the Cornell dataset folder)")
        scenes: dict[str, CornellScene] = {}
        dropped_where: list[str] = []
        self._dropped_nan = 0
        self._skipped: list[str] = []
        self._outside: list[str] = []
        for folder in _scene_folders(self.root):
            for rgb_path in sorted(folder.glob("pcd*r.png")):
                match = _RGB_RE.match(rgb_path.name)
                if match is None:
                    continue
                scene_id = f"pcd{match.group(1)}"
                if scene_id in scenes:
                    raise CornellFormatError(
                        f"scene {scene_id} found twice: {scenes[scene_id].rgb_path} and {rgb_path}"
                    )
                scene, where = self._read_scene(folder, scene_id, rgb_path)
                dropped_where += where
                if scene is None:
                    self._skipped.append(scene_id)
                    continue
                scenes[scene_id] = scene
        no_image = sorted({p.name[: -len("cpos.txt")] for folder in _scene_folders(self.root)
                           for p in folder.glob("pcd*cpos.txt")
                           if not (folder / p.name.replace("cpos.txt", "r.png")).exists()})
        if no_image:
            warnings.warn(
                f"{self.root}: {len(no_image)} scene(s) have rectangles but no RGB image "
                f"(pcdXXXXr.png), not used: {', '.join(no_image[:5])}" + (", ..." if len(no_image) > 5 else ""),
                CornellWarning,
                stacklevel=2,
            )
        if self._outside:
            warnings.warn(
                f"{self.root}: {len(self._outside)} positive rectangle(s) have their centre outside "
                f"the image ({'; '.join(self._outside[:3])}" + ("; ..." if len(self._outside) > 3 else "") + ")",
                CornellWarning,
                stacklevel=2,
            )
        if not scenes and not self._skipped:
            raise CornellFormatError(
                f"{self.root}: no Cornell scenes found (expected pcdXXXXr.png with "
                f"pcdXXXXcpos.txt, in this folder or in numbered sub-folders 01..10)"
            )
        if dropped_where:
            shown = ", ".join(dropped_where[:5]) + (", ..." if len(dropped_where) > 5 else "")
            warnings.warn(
                f"{self.root}: dropped {len(dropped_where)} rectangle(s) with NaN coordinates "
                f"({shown})",
                CornellWarning,
                stacklevel=2,
            )
        if self._skipped:
            warnings.warn(
                f"{self.root}: skipped {len(self._skipped)} scene(s) whose positive rectangles "
                f"were all NaN: {', '.join(self._skipped[:5])}"
                + (", ..." if len(self._skipped) > 5 else ""),
                CornellWarning,
                stacklevel=2,
            )
        if not scenes:
            raise CornellFormatError(f"{self.root}: every scene was skipped (no usable positives)")
        self._scenes = tuple(scenes[k] for k in sorted(scenes))
        self._index = {s.scene_id: i for i, s in enumerate(self._scenes)}
        self.object_ids_path = Path(object_ids_path) if object_ids_path is not None else None
        self._object_ids: np.ndarray | None = None
        if self.object_ids_path is not None:
            from fvitgrasp.data.splits import align_object_ids, load_object_ids

            mapping = load_object_ids(self.object_ids_path)
            self._object_ids = align_object_ids(mapping, self.scene_ids, source=self.object_ids_path)

    def _read_scene(
        self, folder: Path, scene_id: str, rgb_path: Path
    ) -> tuple[CornellScene | None, list[str]]:
        pos_path = folder / f"{scene_id}cpos.txt"
        neg_path = folder / f"{scene_id}cneg.txt"
        depth_path = folder / f"{scene_id}d.tiff"
        if not pos_path.exists():
            raise FileNotFoundError(f"{pos_path}: positive rectangle file missing for image {rgb_path.name}")
        pos = read_rectangle_file(pos_path)
        neg = (
            read_rectangle_file(neg_path, allow_empty=True)
            if neg_path.exists()
            else RectangleFile(GraspRects.empty(), ())
        )
        where = [f"{pos_path.name} line {n}" for n in pos.dropped_lines]
        where += [f"{neg_path.name} line {n}" for n in neg.dropped_lines]
        self._dropped_nan += len(where)
        pos = self._inside_image(pos, pos_path, rgb_path)
        if len(pos.rects) == 0:
            return None, where
        scene = CornellScene(
            scene_id=scene_id,
            rgb_path=rgb_path,
            depth_path=depth_path if depth_path.exists() else None,
            positives=pos.rects,
            negatives=neg.rects,
            dropped_nan=len(where),
        )
        return scene, where

    def _inside_image(self, rects: RectangleFile, path: Path, rgb_path: Path) -> RectangleFile:
        """Record (for one warning) positives whose centre lies outside the image: a label
        there cannot be learned from the image and likely belongs to another file. They are
        kept, as the file says; the warning names file and line."""
        if len(rects.rects) == 0:
            return rects
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(rgb_path) as image:  # reads the header only
                width, height = image.size
        except (UnidentifiedImageError, OSError):
            return rects  # reported when the image is loaded
        inside = rects.rects.frame_mask((width, height), "center")
        if inside.all():
            return rects
        lines = rects.lines or tuple(range(len(rects.rects)))
        for k in np.flatnonzero(~inside):
            cx, cy = rects.rects.centers[k]
            self._outside.append(f"{path.name} line {lines[k]}: centre ({cx:.0f}, {cy:.0f}) outside the "
                                 f"{width}x{height} image")
        return rects

    # ----------------------------------------------------------------- access
    def __len__(self) -> int:
        return len(self._scenes)

    def __getitem__(self, i: int) -> CornellScene:
        n = len(self._scenes)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"CornellDataset index must be an int, found {type(i).__name__}")
        if not -n <= int(i) < n:
            raise IndexError(f"scene index {int(i)} out of range: {self.root} has {n} scenes (0..{n - 1})")
        return self._scenes[int(i)]

    def __iter__(self):
        return iter(self._scenes)

    @property
    def scenes(self) -> tuple[CornellScene, ...]:
        return self._scenes

    @property
    def scene_ids(self) -> list[str]:
        return [s.scene_id for s in self._scenes]

    def index_of(self, scene_id: str) -> int:
        """Position of ``scene_id`` (``"pcd0100"``); ``KeyError`` naming the root if absent."""
        try:
            return self._index[scene_id]
        except KeyError:
            raise KeyError(f"scene {scene_id!r} not in {self.root}") from None

    @property
    def object_ids(self) -> np.ndarray | None:
        """One object id per scene (from ``object_ids_path``), or ``None``."""
        return self._object_ids

    def subset_ids(self, indices: Sequence[int]) -> list[str]:
        """Scene ids of the given positions (for split reports)."""
        return [self._scenes[int(i)].scene_id for i in indices]

    def stats(self) -> dict:
        """Counts: images, positive and negative rectangles, dropped NaN rectangles, etc."""
        return {
            "root": str(self.root),
            "images": len(self._scenes),
            "positives": int(sum(len(s.positives) for s in self._scenes)),
            "negatives": int(sum(len(s.negatives) for s in self._scenes)),
            "dropped_nan_rectangles": int(self._dropped_nan),
            "skipped_scenes": len(self._skipped),
            "depth_images": int(sum(s.depth_path is not None for s in self._scenes)),
        }
