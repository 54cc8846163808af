"""Tests of the Cornell loader on the real sample and on generated fixtures."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from fvitgrasp.data.cornell import CornellDataset, CornellFormatError, CornellWarning, read_rectangle_file

# Counted once by hand from ../shared/cornell_sample (lines / 4; no NaN lines there).
SAMPLE_POSITIVES = {
    "pcd0100": 4, "pcd0101": 4, "pcd0102": 4, "pcd0103": 4, "pcd0104": 4,
    "pcd0105": 6, "pcd0106": 3, "pcd0107": 5, "pcd0108": 8, "pcd0109": 2,
}  # fmt: skip
SAMPLE_NEGATIVES = {
    "pcd0100": 3, "pcd0101": 1, "pcd0102": 3, "pcd0103": 3, "pcd0104": 3,
    "pcd0105": 3, "pcd0106": 3, "pcd0107": 3, "pcd0108": 3, "pcd0109": 3,
}  # fmt: skip


# ------------------------------------------------------------------ the real sample


def test_sample_counts_per_file(cornell_sample_dir):
    ds = CornellDataset(cornell_sample_dir)
    assert ds.scene_ids == sorted(SAMPLE_POSITIVES)
    for scene in ds:
        assert len(scene.positives) == SAMPLE_POSITIVES[scene.scene_id], scene.scene_id
        assert len(scene.negatives) == SAMPLE_NEGATIVES[scene.scene_id], scene.scene_id
    stats = ds.stats()
    assert stats["images"] == 10
    assert stats["positives"] == 44
    assert stats["negatives"] == 28
    assert stats["dropped_nan_rectangles"] == 0
    assert stats["depth_images"] == 10


def test_sample_first_rectangle_of_pcd0100(cornell_sample_dir):
    # the same hand-worked numbers as tests/geometry/test_rects.py, read through the loader
    scene = CornellDataset(cornell_sample_dir)[0]
    assert scene.scene_id == "pcd0100"
    cx, cy, theta, w, h = scene.positives.array[0]
    assert (cx, cy) == pytest.approx((280.0, 334.85))
    assert theta == pytest.approx(math.atan2(4.3, 56.0))
    assert w == pytest.approx(math.sqrt(3154.49))
    assert h == pytest.approx(math.sqrt(680.0))


def test_sample_images_load_with_the_right_shapes(cornell_sample_dir):
    scene = CornellDataset(cornell_sample_dir)[3]
    rgb = scene.load_rgb()
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert rgb.std() > 5  # a real photograph, not a blank
    depth = scene.load_depth()
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    finite = depth[np.isfinite(depth)]
    assert finite.size > 0 and 0.1 < np.median(finite) < 5.0  # metres


# ------------------------------------------------------------------ layouts


def test_flat_layout(tmp_path, cornell):
    for n in (102, 100, 101):
        cornell.write_scene(tmp_path, n)
    ds = CornellDataset(tmp_path)
    assert ds.scene_ids == ["pcd0100", "pcd0101", "pcd0102"]
    assert len(ds) == 3 and ds.index_of("pcd0101") == 1
    assert len(ds[0].positives) == 2 and len(ds[0].negatives) == 1
    assert ds[0].depth_path is None and ds[0].load_depth() is None


def test_foldered_layout_and_depth(tmp_path, cornell):
    cornell.write_scene(tmp_path / "01", 100, depth=True)
    cornell.write_scene(tmp_path / "01", 101)
    cornell.write_scene(tmp_path / "02", 200)
    (tmp_path / "backgrounds").mkdir()  # not a numbered folder: ignored
    cornell.write_scene(tmp_path / "backgrounds", 999)
    ds = CornellDataset(tmp_path)
    assert ds.scene_ids == ["pcd0100", "pcd0101", "pcd0200"]
    assert ds[0].rgb_path.parent.name == "01" and ds[2].rgb_path.parent.name == "02"
    depth = ds[0].load_depth()
    assert depth.dtype == np.float32 and depth.shape == (380, 400)
    assert np.allclose(depth, 0.7)
    assert ds.stats()["depth_images"] == 1
    assert ds[1].load_rgb().shape == (380, 400, 3)


def test_scene_found_twice_is_an_error(tmp_path, cornell):
    cornell.write_scene(tmp_path / "01", 100)
    cornell.write_scene(tmp_path / "02", 100)
    with pytest.raises(CornellFormatError, match="pcd0100 found twice"):
        CornellDataset(tmp_path)


@pytest.mark.parametrize("newline", ["\r\n", "\n"])
def test_crlf_and_trailing_spaces(tmp_path, cornell, newline):
    cornell.write_scene(tmp_path, 100, positives=cornell.RECT_A + [""] + cornell.RECT_B, newline=newline)
    raw = (tmp_path / "pcd0100cpos.txt").read_bytes()
    assert (b"\r\n" in raw) == (newline == "\r\n") and b"319.7 " in raw
    scene = CornellDataset(tmp_path)[0]
    assert len(scene.positives) == 2
    np.testing.assert_allclose(scene.positives.array[1], [20.0, 15.0, 0.0, 20.0, 10.0])


def test_missing_negative_file_means_no_negatives(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100, negatives=False)
    assert len(CornellDataset(tmp_path)[0].negatives) == 0


# ------------------------------------------------------------------ NaN rectangles


def test_nan_rectangle_is_dropped_with_a_counted_warning(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100, positives=cornell.RECT_A + cornell.NAN_RECT + cornell.RECT_B)
    cornell.write_scene(tmp_path, 101, negatives=cornell.NAN_RECT)
    with pytest.warns(CornellWarning, match=r"dropped 2 rectangle\(s\) with NaN") as record:
        ds = CornellDataset(tmp_path)
    message = str(record[0].message)
    assert "pcd0100cpos.txt line 5" in message and "pcd0101cneg.txt line 1" in message
    assert len(ds[0].positives) == 2  # the file is kept, only the NaN rectangle goes
    np.testing.assert_allclose(ds[0].positives.cx, [280.0, 20.0])
    assert ds[0].dropped_nan == 1 and ds[1].dropped_nan == 1
    assert len(ds[1].negatives) == 0
    assert ds.stats()["dropped_nan_rectangles"] == 2


def test_nan_in_a_middle_line_drops_that_rectangle(tmp_path):
    path = tmp_path / "pcd0100cpos.txt"
    path.write_text("1 1\n5 1\n5 3\n1 3\n1 1\n5 nan\n5 3\n1 3\n")
    rf = read_rectangle_file(path)
    assert len(rf.rects) == 1 and rf.dropped_lines == (5,)


def test_scene_with_only_nan_positives_is_skipped(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100)
    cornell.write_scene(tmp_path, 101, positives=cornell.NAN_RECT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = CornellDataset(tmp_path)
    messages = " | ".join(str(w.message) for w in caught)
    assert "skipped 1 scene(s)" in messages and "pcd0101" in messages
    assert ds.scene_ids == ["pcd0100"]
    assert ds.stats()["skipped_scenes"] == 1


# ------------------------------------------------------------------ bad input


def test_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere: dataset folder not found"):
        CornellDataset(tmp_path / "nowhere")


def test_no_scenes(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(CornellFormatError, match="no Cornell scenes found"):
        CornellDataset(tmp_path)


def test_missing_positive_file(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100)
    (tmp_path / "pcd0100cpos.txt").unlink()
    with pytest.raises(FileNotFoundError, match="pcd0100cpos.txt: positive rectangle file missing"):
        CornellDataset(tmp_path)


def test_empty_positive_file(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100, positives=[])
    with pytest.raises(CornellFormatError, match=r"pcd0100cpos\.txt: empty rectangle file"):
        CornellDataset(tmp_path)


def test_empty_negative_file_is_fine(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100, negatives=[])
    assert len(CornellDataset(tmp_path)[0].negatives) == 0


def test_line_count_not_a_multiple_of_four(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100, positives=cornell.RECT_A + ["1 2", "3 4", "5 6"])
    with pytest.raises(CornellFormatError) as info:
        CornellDataset(tmp_path)
    msg = str(info.value)
    assert "pcd0100cpos.txt, line 5" in msg
    assert "7 coordinate lines, not a multiple of 4" in msg
    assert "last complete rectangle ends at line 4" in msg


@pytest.mark.parametrize("bad", ["12 abc", "12", "1 2 3", "x y"])
def test_non_numeric_or_misshaped_line(tmp_path, cornell, bad):
    cornell.write_scene(tmp_path, 100, negatives=cornell.RECT_B[:2] + [bad] + cornell.RECT_B[3:])
    with pytest.raises(CornellFormatError) as info:
        CornellDataset(tmp_path)
    msg = str(info.value)
    assert "pcd0100cneg.txt, line 3" in msg and repr(bad) in msg and "expected two numbers" in msg


def test_unreadable_image(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100)
    (tmp_path / "pcd0100r.png").write_bytes(b"this is not a png")
    scene = CornellDataset(tmp_path)[0]  # images are read lazily
    with pytest.raises(CornellFormatError, match=r"pcd0100r\.png: cannot read image"):
        scene.load_rgb()


def test_unreadable_depth(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100)
    (tmp_path / "pcd0100d.tiff").write_bytes(b"not a tiff")
    with pytest.raises(CornellFormatError, match=r"pcd0100d\.tiff: cannot read depth"):
        CornellDataset(tmp_path)[0].load_depth()


def test_index_out_of_range_names_the_count(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100)
    ds = CornellDataset(tmp_path)
    with pytest.raises(IndexError, match="has 1 scenes"):
        ds[1]
    with pytest.raises(KeyError, match="pcd0999"):
        ds.index_of("pcd0999")


def test_object_ids_from_a_mapping_file(tmp_path, cornell):
    for n in (100, 101, 102):
        cornell.write_scene(tmp_path / "data", n)
    mapping = tmp_path / "objects.txt"
    mapping.write_text("# scene object\npcd0100 7\n0101 7 extra column\n102 9\n")
    ds = CornellDataset(tmp_path / "data", object_ids_path=mapping)
    assert ds.object_ids.tolist() == ["7", "7", "9"]
    assert CornellDataset(tmp_path / "data").object_ids is None
    mapping.write_text("pcd0100 7\n")
    with pytest.raises(ValueError, match=r"no object id for 2 scene\(s\): pcd0101, pcd0102"):
        CornellDataset(tmp_path / "data", object_ids_path=mapping)


def test_scene_without_image_and_rectangles_outside_the_image_are_named(tmp_path, cornell):
    cornell.write_scene(tmp_path, 100)
    cornell.write_scene(tmp_path, 101, size=(64, 48))  # RECT_A's centre (280, 335) is outside
    cornell.write_scene(tmp_path, 102)
    (tmp_path / "pcd0102r.png").unlink()
    with pytest.warns(CornellWarning) as caught:
        ds = CornellDataset(tmp_path)
    text = " | ".join(str(w.message) for w in caught)
    assert "1 scene(s) have rectangles but no RGB image (pcdXXXXr.png), not used: pcd0102" in text
    assert "pcd0101cpos.txt line 1: centre (280, 335) outside the 64x48 image" in text
    assert ds.scene_ids == ["pcd0100", "pcd0101"]


def test_16_bit_grey_png_is_scaled_not_clipped(tmp_path):
    from PIL import Image

    from fvitgrasp.data.images import read_rgb

    values = (np.arange(32 * 32).reshape(32, 32) * 64).astype(np.uint16)  # 0 .. 65472
    Image.fromarray(values).save(tmp_path / "g.png")
    rgb = read_rgb(tmp_path / "g.png")
    assert rgb.shape == (32, 32, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[..., 0], np.round(values / 65535 * 255).astype(np.uint8))
    assert 100 < rgb.mean() < 155  # not the all-white image Pillow's own conversion gives
