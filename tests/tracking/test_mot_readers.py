"""Readers and writers: round trips on small files, and malformed input naming file + line."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from jitgym.tracking.data.motchallenge import (
    SeqInfo,
    read_mot_file,
    read_motchallenge_sequence,
    read_motchallenge_split,
    read_seqinfo,
    read_shake_file,
    write_mot_results,
    write_motchallenge_sequence,
    write_seqinfo,
    write_shake_file,
)
from jitgym.tracking.data.sequence import MotSequence, box_fraction_in_regions
from jitgym.tracking.data.uavdt import read_uavdt_sequence, write_uavdt_annotations
from jitgym.tracking.data.visdrone import read_visdrone_sequence, write_visdrone_annotations


def assert_same_annotations(a: MotSequence, b: MotSequence) -> None:
    assert (a.length, a.width, a.height) == (b.length, b.width, b.height)
    for t in a.frames:
        order_a, order_b = np.argsort(a.ids[t]), np.argsort(b.ids[t])
        np.testing.assert_array_equal(a.ids[t][order_a], b.ids[t][order_b])
        np.testing.assert_allclose(a.boxes[t][order_a], b.boxes[t][order_b], atol=1e-4)
        np.testing.assert_allclose(a.visibility[t][order_a], b.visibility[t][order_b], atol=1e-4)
        np.testing.assert_array_equal(a.classes[t][order_a], b.classes[t][order_b])
        np.testing.assert_allclose(a.ignore_regions[t], b.ignore_regions[t], atol=1e-4)


def write_tiny_images(folder: Path, names: list[str], size: tuple[int, int] = (64, 48)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        cv2.imwrite(str(folder / name), np.zeros((size[1], size[0], 3), np.uint8))


# --- MotSequence -------------------------------------------------------------------------


def test_sequence_fills_every_frame_and_is_read_only(make_sequence):
    seq = make_sequence(length=5, num_objects=2)
    assert list(seq.boxes) == [1, 2, 3, 4, 5]
    assert seq.num_boxes == 10
    with pytest.raises(ValueError):
        seq.boxes[1][0, 0] = 3.0  # read-only array
    with pytest.raises(TypeError):
        seq.boxes[1] = np.zeros((0, 4))  # type: ignore[index]


def test_sequence_rejects_inconsistent_annotations():
    with pytest.raises(ValueError, match="2 boxes but 1 ids"):
        MotSequence(
            name="bad",
            frame_rate=30,
            length=2,
            width=10,
            height=10,
            image_paths=(),
            boxes={1: np.zeros((2, 4))},
            ids={1: np.array([1])},
            visibility={1: np.ones(2)},
            classes={1: np.ones(2)},
            ignore_regions={},
        )
    with pytest.raises(ValueError, match="outside 1..2"):
        MotSequence(
            name="bad",
            frame_rate=30,
            length=2,
            width=10,
            height=10,
            image_paths=(),
            boxes={3: np.zeros((0, 4))},
            ids={},
            visibility={},
            classes={},
            ignore_regions={},
        )
    with pytest.raises(ValueError, match="repeats an identity"):
        MotSequence.from_flat(
            name="bad",
            frame_rate=30,
            length=1,
            width=10,
            height=10,
            image_paths=(),
            frame=np.array([1, 1]),
            track_id=np.array([4, 4]),
            box_xywh=np.zeros((2, 4)),
            visibility=np.ones(2),
            category=np.ones(2),
        )


def test_box_fraction_in_regions():
    boxes = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [100, 100, 4, 4]], dtype=np.float32)
    regions = np.array([[0, 0, 10, 10]], dtype=np.float32)
    np.testing.assert_allclose(box_fraction_in_regions(boxes, regions), [1.0, 0.5, 0.0])


# --- MOTChallenge ------------------------------------------------------------------------


def test_motchallenge_round_trip(tmp_path, make_sequence, write_images):
    original = make_sequence(length=6, num_objects=2)
    read_back = write_images(original, tmp_path / "seq01")
    assert_same_annotations(original, read_back)
    np.testing.assert_allclose(read_back.shake_deg, original.shake_deg, atol=1e-6)
    np.testing.assert_allclose(read_back.shake_px, original.shake_px, atol=1e-4)
    assert read_back.image_paths[0] == tmp_path / "seq01" / "img1" / "000001.jpg"
    assert read_back.frame_rate == 30.0
    # Writing what was read gives byte-identical files.
    write_motchallenge_sequence(read_back, tmp_path / "again")
    for name in ("gt/gt.txt", "seqinfo.ini", "shake.txt"):
        assert (tmp_path / "again" / name).read_bytes() == (tmp_path / "seq01" / name).read_bytes()
    [split_seq] = read_motchallenge_split(tmp_path, require_images=False)[:1]
    assert split_seq.name == "again"


def test_motchallenge_filters_zero_marked_and_classes(tmp_path):
    seq_dir = tmp_path / "s"
    write_seqinfo(seq_dir / "seqinfo.ini", SeqInfo("s", 25.0, 2, 100, 50))
    (seq_dir / "gt").mkdir()
    (seq_dir / "gt" / "gt.txt").write_text(
        "1,1,1,2,3,4,1,1,0.5\n1,2,1,2,3,4,0,1,1\n2,3,5,5,5,5,1,7,1\n2,1,1,2,3,4,1,1\n"
    )
    seq = read_motchallenge_sequence(seq_dir, require_images=False)
    assert seq.ids[1].tolist() == [1] and seq.ids[2].tolist() == [1]
    assert seq.visibility[1].tolist() == [0.5] and seq.visibility[2].tolist() == [1.0]
    assert seq.image_paths == () and seq.shake_deg is None
    everything = read_motchallenge_sequence(
        seq_dir, require_images=False, classes=None, include_zero_marked=True
    )
    assert everything.num_boxes == 4


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("2,1,1,2,three,4,1,1,1", "column 5 .* must be a finite number"),
        ("2,1,1,2,3,4,1", "expected at least 8"),
        ("2,-1,1,2,3,4,1,1,1", "id must be ≥ 0"),
        ("2.5,1,1,2,3,4,1,1,1", "frame must be a whole number"),
        ("0,1,1,2,3,4,1,1,1", "frame must be ≥ 1"),
        ("2,1,1,2,-3,4,1,1,1", "width must be ≥ 0"),
        ("1,1,9,9,3,4,1,1,1", "identity 1 appears twice in frame 1 .also on line 1"),
    ],
)
def test_motchallenge_malformed_gt_names_file_and_line(tmp_path, line, message):
    path = tmp_path / "gt.txt"
    path.write_text(f"1,1,1,2,3,4,1,1,1\n\n{line}\n")
    with pytest.raises(ValueError, match=rf"gt\.txt:3: .*{message}"):
        read_mot_file(path, "gt")


def test_motchallenge_missing_parts_raise_with_path(tmp_path, make_sequence):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        read_motchallenge_sequence(tmp_path / "nowhere")
    seq_dir = tmp_path / "s"
    write_motchallenge_sequence(make_sequence(length=3), seq_dir)
    with pytest.raises(FileNotFoundError, match="img1"):
        read_motchallenge_sequence(seq_dir)  # images required by default
    (seq_dir / "seqinfo.ini").write_text("[Sequence]\nname=s\nframeRate=30\n")
    with pytest.raises(ValueError, match="lacks imDir, seqLength"):
        read_seqinfo(seq_dir / "seqinfo.ini")


def test_gt_frame_beyond_length_is_an_error(tmp_path):
    seq_dir = tmp_path / "s"
    write_seqinfo(seq_dir / "seqinfo.ini", SeqInfo("s", 30.0, 2, 100, 50))
    (seq_dir / "gt").mkdir()
    (seq_dir / "gt" / "gt.txt").write_text("1,1,1,2,3,4,1,1,1\n3,1,1,2,3,4,1,1,1\n")
    with pytest.raises(ValueError, match=r"gt\.txt:2: frame 3 is beyond the sequence length 2"):
        read_motchallenge_sequence(seq_dir, require_images=False)


def test_shake_file_round_trip_and_errors(tmp_path):
    path = tmp_path / "shake.txt"
    write_shake_file(path, np.array([0.0, 1.25, 0.5]), np.array([0.0, 12.5, 5.0]))
    assert path.read_text().splitlines()[0] == "frame,rotation_deg,displacement_px"
    rotation, displacement = read_shake_file(path, 3)
    np.testing.assert_allclose(rotation, [0.0, 1.25, 0.5])
    np.testing.assert_allclose(displacement, [0.0, 12.5, 5.0])
    with pytest.raises(ValueError, match=r"no row for frames \[4\]"):
        read_shake_file(path, 4)
    path.write_text("1,0,0\n2,x,1\n")
    with pytest.raises(ValueError, match=r"shake\.txt:2: column 2"):
        read_shake_file(path, 2)
    path.write_text("1,0,0\n1,0,0\n")
    with pytest.raises(ValueError, match=r"shake\.txt:2: frame 1 appears twice"):
        read_shake_file(path, 2)


def test_result_file_round_trip(tmp_path):
    path = tmp_path / "res" / "s.txt"
    boxes = np.array([[1.5, 2.25, 3, 4], [10, 20, 30, 40], [0, 0, 1, 1]])
    write_mot_results(path, [2, 1, 1], [7, 9, 3], boxes, [0.5, 1.0, 0.25])
    assert path.read_text().splitlines() == [
        "1,3,0,0,1,1,0.25,-1,-1,-1",
        "1,9,10,20,30,40,1,-1,-1,-1",
        "2,7,1.5,2.25,3,4,0.5,-1,-1,-1",
    ]
    rows = read_mot_file(path, "result")
    assert rows.frame.tolist() == [1, 1, 2] and rows.track_id.tolist() == [3, 9, 7]
    assert rows.category.tolist() == [-1, -1, -1]
    write_mot_results(tmp_path / "empty.txt", [], [], np.zeros((0, 4)))
    assert (tmp_path / "empty.txt").read_bytes() == b""
    assert len(read_mot_file(tmp_path / "empty.txt", "result")) == 0


# --- VisDrone ----------------------------------------------------------------------------

VISDRONE_ROWS = """\
1,1,10,10,8,16,1,1,0,0
1,2,30,10,8,16,1,4,0,1
1,3,40,30,8,8,1,2,0,0
1,4,50,30,8,8,0,1,0,0
1,0,0,30,20,18,0,0,0,0
1,5,2,32,8,8,1,1,0,2
2,1,11,10,8,16,1,1,0,2
2,0,40,0,24,20,0,11,0,0
"""


def test_visdrone_reads_classes_ignores_and_occlusion(tmp_path):
    write_tiny_images(tmp_path / "sequences" / "uav01", ["0000001.jpg", "0000002.jpg"])
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "uav01.txt").write_text(VISDRONE_ROWS)
    seq = read_visdrone_sequence(tmp_path, "uav01")
    assert (seq.length, seq.width, seq.height) == (2, 64, 48)
    # Class 2 ("people") and the score-0 row are dropped; id 5 lies inside the ignore region.
    assert seq.ids[1].tolist() == [1, 2]
    assert seq.classes[1].tolist() == [1, 4]
    assert seq.visibility[1].tolist() == [1.0, 0.75]
    assert seq.visibility[2].tolist() == [0.25]
    np.testing.assert_array_equal(seq.ignore_regions[1], [[0, 30, 20, 18]])
    np.testing.assert_array_equal(seq.ignore_regions[2], [[40, 0, 24, 20]])
    everything = read_visdrone_sequence(tmp_path, "uav01", classes=None, ignore_overlap=None)
    assert everything.ids[1].tolist() == [1, 2, 3, 5]


def test_visdrone_round_trip(tmp_path):
    write_tiny_images(tmp_path / "sequences" / "uav01", ["0000001.jpg", "0000002.jpg"])
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "uav01.txt").write_text(VISDRONE_ROWS)
    first = read_visdrone_sequence(tmp_path, "uav01")
    write_visdrone_annotations(first, tmp_path / "annotations" / "uav01.txt")
    assert_same_annotations(first, read_visdrone_sequence(tmp_path, "uav01"))


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1,1,10,10,8,16,1,1,0", "expected at least 10"),
        ("1,1,10,10,8,16,1,1,0,5", "occlusion must be 0, 1 or 2"),
        ("1,1,10,10,8,16,1,12,0,0", "category 12 is not in 0..11"),
        ("1,1,10,ten,8,16,1,1,0,0", "column 4"),
        ("3,1,10,10,8,16,1,1,0,0", "frame 3 is beyond the 2 images"),
    ],
)
def test_visdrone_malformed_line_names_file_and_line(tmp_path, line, message):
    write_tiny_images(tmp_path / "sequences" / "uav01", ["0000001.jpg", "0000002.jpg"])
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "uav01.txt").write_text(f"2,9,1,1,4,4,1,1,0,0\n{line}\n")
    with pytest.raises(ValueError, match=rf"uav01\.txt:2: .*{message}"):
        read_visdrone_sequence(tmp_path, "uav01")


def test_visdrone_missing_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"annotations.uav01\.txt"):
        read_visdrone_sequence(tmp_path, "uav01")
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "uav01.txt").write_text("1,1,10,10,8,16,1,1,0,0\n")
    with pytest.raises(FileNotFoundError, match=r"sequences.uav01"):
        read_visdrone_sequence(tmp_path, "uav01")
    seq = read_visdrone_sequence(tmp_path, "uav01", require_images=False, image_size=(64, 48))
    assert seq.length == 1 and not seq.has_images


# --- UAVDT -------------------------------------------------------------------------------

UAVDT_WHOLE = """\
1,1,10,10,20,10,1,1,1
1,2,40,10,20,10,1,2,2
1,3,2,30,8,8,1,3,1
2,1,12,10,20,10,1,4,3
"""
UAVDT_IGNORE = "1,-1,0,28,20,20,-1,-1,-1\n"


def write_uavdt(root: Path) -> None:
    write_tiny_images(root / "M0101", ["img000001.jpg", "img000002.jpg"], size=(96, 54))
    (root / "GT").mkdir(parents=True, exist_ok=True)
    (root / "GT" / "M0101_gt_whole.txt").write_text(UAVDT_WHOLE)
    (root / "GT" / "M0101_gt_ignore.txt").write_text(UAVDT_IGNORE)


def test_uavdt_reads_ignore_regions_and_occlusion(tmp_path):
    write_uavdt(tmp_path)
    seq = read_uavdt_sequence(tmp_path, "M0101")
    assert (seq.length, seq.width, seq.height) == (2, 96, 54)
    assert seq.ids[1].tolist() == [1, 2]  # id 3 lies inside the ignore region
    assert seq.visibility[1].tolist() == pytest.approx([1.0, 0.15])
    assert seq.visibility[2].tolist() == pytest.approx([0.85])
    assert seq.classes[2].tolist() == [3]
    np.testing.assert_array_equal(seq.ignore_regions[1], [[0, 28, 20, 20]])
    cars = read_uavdt_sequence(tmp_path, "M0101", classes=(1,), ignore_overlap=None)
    assert cars.ids[1].tolist() == [1, 3] and cars.num_boxes == 2


def test_uavdt_round_trip(tmp_path):
    write_uavdt(tmp_path)
    first = read_uavdt_sequence(tmp_path, "M0101")
    write_uavdt_annotations(first, tmp_path / "GT2")
    assert_same_annotations(first, read_uavdt_sequence(tmp_path, "M0101", gt_dir=tmp_path / "GT2"))


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("2,2,1,1,5,5,1,1", "expected at least 9"),
        ("2,2,1,1,5,5,1,0,1", "occlusion must be 1..4"),
        ("2,2,1,1,5,5,1,1,4", "category must be 1..3"),
        ("2,1,1,1,5,5,1,1,1", "identity 1 appears twice in frame 2"),
    ],
)
def test_uavdt_malformed_line_names_file_and_line(tmp_path, line, message):
    write_uavdt(tmp_path)
    (tmp_path / "GT" / "M0101_gt_whole.txt").write_text(f"2,1,12,10,20,10,1,4,3\n{line}\n")
    with pytest.raises(ValueError, match=rf"M0101_gt_whole\.txt:2: .*{message}"):
        read_uavdt_sequence(tmp_path, "M0101")


def test_uavdt_malformed_ignore_file(tmp_path):
    write_uavdt(tmp_path)
    (tmp_path / "GT" / "M0101_gt_ignore.txt").write_text("1,-1,0,28,20,20\n1,-1,0,28\n")
    with pytest.raises(ValueError, match=r"M0101_gt_ignore\.txt:2: expected at least 6"):
        read_uavdt_sequence(tmp_path, "M0101")
