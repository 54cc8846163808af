"""Tests of image-wise, object-wise and k-fold splits."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.data.splits import (
    align_object_ids,
    image_wise_split,
    kfold_splits,
    load_object_ids,
    normalise_scene_id,
    object_wise_split,
)


def assert_partition(n, train, test):
    assert train.dtype.kind == "i" and test.dtype.kind == "i"
    assert len(np.intersect1d(train, test)) == 0
    np.testing.assert_array_equal(np.union1d(train, test), np.arange(n))
    assert len(train) + len(test) == n


def objects_intact(object_ids, train, test):
    ids = np.asarray(object_ids)
    return not set(ids[train]) & set(ids[test])


# Cornell-like: objects with 2-6 consecutive images each
OBJECT_IDS = np.repeat(np.arange(25), np.random.default_rng(3).integers(2, 7, 25))
N_OBJ = len(OBJECT_IDS)


def test_image_wise_is_a_seeded_partition():
    train, test = image_wise_split(100, test_fraction=0.2, seed=4)
    assert_partition(100, train, test)
    assert len(test) == 20
    again = image_wise_split(100, test_fraction=0.2, seed=4)
    np.testing.assert_array_equal(test, again[1])
    other = image_wise_split(100, test_fraction=0.2, seed=5)
    assert not np.array_equal(test, other[1])
    assert not np.array_equal(test, np.arange(80, 100))  # shuffled, not a block


def test_object_wise_contiguous_block():
    train, test = object_wise_split(50, test_fraction=0.2)
    assert_partition(50, train, test)
    np.testing.assert_array_equal(test, np.arange(40, 50))
    _, test_seeded = object_wise_split(50, test_fraction=0.2, seed=1)
    assert len(test_seeded) == 10 and np.all(np.diff(test_seeded) == 1)  # still one block
    np.testing.assert_array_equal(test_seeded, object_wise_split(50, 0.2, seed=1)[1])


@pytest.mark.parametrize("seed", [None, 0, 1, 2])
def test_object_wise_with_ids_never_splits_an_object(seed):
    train, test = object_wise_split(N_OBJ, test_fraction=0.2, object_ids=OBJECT_IDS, seed=seed)
    assert_partition(N_OBJ, train, test)
    assert objects_intact(OBJECT_IDS, train, test)
    assert len(test) >= round(0.2 * N_OBJ)
    assert len(test) < round(0.2 * N_OBJ) + 7  # at most one object beyond the target


def test_object_wise_needs_two_objects():
    with pytest.raises(ValueError, match="at least 2 distinct objects"):
        object_wise_split(5, object_ids=[1, 1, 1, 1, 1])


@pytest.mark.parametrize("mode", ["image", "object"])
def test_kfold_test_sets_partition_everything(mode):
    folds = kfold_splits(53, k=5, seed=0, mode=mode)
    assert len(folds) == 5
    tests = np.concatenate([t for _, t in folds])
    np.testing.assert_array_equal(np.sort(tests), np.arange(53))  # every scene tested once
    for train, test in folds:
        assert_partition(53, train, test)
        assert len(test) in (10, 11)


def test_kfold_image_is_reproducible_from_the_seed():
    a = kfold_splits(40, k=5, seed=9)
    b = kfold_splits(40, k=5, seed=9)
    c = kfold_splits(40, k=5, seed=10)
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    assert not all(np.array_equal(x[1], y[1]) for x, y in zip(a, c))


def test_kfold_object_without_ids_is_contiguous_blocks():
    folds = kfold_splits(20, k=5, mode="object")
    for i, (_, test) in enumerate(folds):
        np.testing.assert_array_equal(test, np.arange(4 * i, 4 * i + 4))


def test_kfold_object_with_ids_keeps_objects_whole_and_balanced():
    folds = kfold_splits(N_OBJ, k=5, seed=3, mode="object", object_ids=OBJECT_IDS)
    tests = np.concatenate([t for _, t in folds])
    np.testing.assert_array_equal(np.sort(tests), np.arange(N_OBJ))
    sizes = [len(t) for _, t in folds]
    for train, test in folds:
        assert objects_intact(OBJECT_IDS, train, test)
    assert max(sizes) - min(sizes) <= 6  # greedy balance: within one object's size
    again = kfold_splits(N_OBJ, k=5, seed=3, mode="object", object_ids=OBJECT_IDS)
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(folds, again))


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda: image_wise_split(1), "at least 2 scenes"),
        (lambda: image_wise_split(10, test_fraction=1.0), "test_fraction"),
        (lambda: kfold_splits(10, k=11), "k must be"),
        (lambda: kfold_splits(10, k=5, mode="scene"), "mode must be"),
        (lambda: kfold_splits(4, k=3, mode="object", object_ids=[0, 0, 1, 1]), "at least 3 objects"),
        (lambda: kfold_splits(4, k=2, mode="object", object_ids=[0, 1]), "one id per scene"),
        (lambda: kfold_splits(4, k=2, object_ids=[0, 0, 1, 1]), "only apply to mode='object'"),
    ],
)
def test_bad_arguments(call, words):
    with pytest.raises(ValueError) as info:
        call()
    assert words in str(info.value)


def test_load_object_ids_and_align(tmp_path):
    path = tmp_path / "z.txt"
    path.write_text("# comment\r\npcd0100 3 mug\r\n\r\n0101 3\r\n102 4 bg_0001.png\r\n")
    mapping = load_object_ids(path)
    assert mapping == {"pcd0100": "3", "pcd0101": "3", "pcd0102": "4"}
    ids = align_object_ids(mapping, ["pcd0102", "pcd0100"])
    assert ids.tolist() == ["4", "3"]
    with pytest.raises(ValueError, match="pcd0103"):
        align_object_ids(mapping, ["pcd0103"])


@pytest.mark.parametrize(
    "text, words",
    [
        ("pcd0100 1\npcd0100 2\n", "line 2: scene pcd0100 already listed at line 1"),
        ("pcd0100\n", "line 1: expected 'scene_id object_id'"),
        ("apple 1\n", "line 1: not a Cornell scene id: 'apple'"),
        ("\n# nothing\n", "no 'scene_id object_id' lines"),
    ],
)
def test_load_object_ids_bad_lines(tmp_path, text, words):
    path = tmp_path / "ids.txt"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_object_ids(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_load_object_ids_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="ids.txt"):
        load_object_ids(tmp_path / "ids.txt")


def test_normalise_scene_id():
    assert normalise_scene_id("pcd0100") == normalise_scene_id("0100") == normalise_scene_id("100") == "pcd0100"
    assert normalise_scene_id("pcd0100r.png") == "pcd0100"
