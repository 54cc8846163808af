"""Fixtures for data tests: writers of small synthetic scenes in the Cornell layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

# Two well-formed rectangles (8 lines) as the real files write them: CRLF, trailing spaces.
RECT_A = ["253 319.7 ", "309 324 ", "307 350 ", "251 345.7"]
RECT_B = ["10 10 ", "30 10 ", "30 20 ", "10 20"]
NAN_RECT = ["NaN NaN ", "309 324 ", "307 350 ", "251 345.7"]


def write_lines(path: Path, lines: list[str], newline: str = "\r\n") -> Path:
    path.write_bytes((newline.join(lines) + newline).encode() if lines else b"")
    return path


def write_scene(
    folder: Path,
    number: int,
    positives: list[str] | None = None,
    negatives: list[str] | None | bool = None,
    size: tuple[int, int] = (400, 380),  # holds RECT_A and RECT_B
    depth: bool = False,
    newline: str = "\r\n",
) -> str:
    """Write ``pcdNNNNr.png`` (+ cpos/cneg, optional depth) into ``folder``; return the id.

    ``positives`` / ``negatives`` are the files' lines (default: 2 positives, 1 negative);
    ``negatives=False`` writes no negative file.
    """
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    scene_id = f"pcd{number:04d}"
    rng = np.random.default_rng(number)
    image = rng.integers(0, 255, size=(size[1], size[0], 3), dtype=np.uint8)
    Image.fromarray(image).save(folder / f"{scene_id}r.png")
    write_lines(folder / f"{scene_id}cpos.txt", RECT_A + RECT_B if positives is None else positives, newline)
    if negatives is not False:
        write_lines(folder / f"{scene_id}cneg.txt", RECT_B if negatives is None else negatives, newline)
    if depth:
        import tifffile

        tifffile.imwrite(folder / f"{scene_id}d.tiff", np.full((size[1], size[0]), 0.7, np.float32))
    return scene_id


class _Writers:
    """The writers above, as one fixture object."""

    RECT_A = RECT_A
    RECT_B = RECT_B
    NAN_RECT = NAN_RECT
    write_lines = staticmethod(write_lines)
    write_scene = staticmethod(write_scene)


@pytest.fixture
def cornell() -> type[_Writers]:
    """Writers of synthetic Cornell-layout scenes (``cornell.write_scene(folder, number, ...)``)."""
    return _Writers
