import filecmp
from pathlib import Path

import numpy as np
import pytest

from jitgym.tracking.data.motchallenge import read_motchallenge_sequence
from jitgym.tracking.data.synthetic import DatasetSpec, flight, make_dataset


def _files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_generator_is_deterministic_and_splits_differ(tmp_path):
    a = DatasetSpec(out=tmp_path / "a", split="test", sequences=2, frames=6, seed=3)
    b = DatasetSpec(out=tmp_path / "b", split="test", sequences=2, frames=6, seed=3)
    make_dataset(a, workers=2, progress=False)
    make_dataset(b, workers=1, progress=False)
    fa, fb = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert fa == fb and len(fa) == 2 * (6 + 3) + 1  # + the manifest, dataset.json
    for rel in fa:
        assert filecmp.cmp(tmp_path / "a" / rel, tmp_path / "b" / rel, shallow=False), rel
    c = DatasetSpec(out=tmp_path / "c", split="train", sequences=1, frames=6, seed=3)
    make_dataset(c, workers=1, progress=False)
    img_a = (tmp_path / "a/test/jit-test-000/img1/000003.jpg").read_bytes()
    img_c = (tmp_path / "c/train/jit-train-000/img1/000003.jpg").read_bytes()
    assert img_a != img_c


def test_written_boxes_match_the_segmentation(tmp_path):
    spec = DatasetSpec(out=tmp_path, split="val", sequences=1, frames=12, seed=5, jitter="high")
    make_dataset(spec, workers=1, progress=False)
    seq = read_motchallenge_sequence(tmp_path / "val" / "jit-val-000")
    assert seq.length == 12 and seq.shake_deg is not None and seq.shake_deg[1:].max() > 0.3
    checked = 0
    for t, _, seg, gts, _, _ in flight(spec, 0):
        rows = {
            int(i): (b, v)
            for i, b, v in zip(seq.ids[t], seq.boxes[t], seq.visibility[t], strict=True)
        }
        for k, g in enumerate(gts):
            if g.visible_box is None:
                assert k + 1 not in rows
                continue
            box, vis = rows[k + 1]
            assert np.allclose(box, g.full_box, atol=0.01) and np.isclose(
                vis, g.visibility, atol=1e-4
            )
            ys, xs = np.nonzero(seg == g.body_id)
            assert len(xs) > 0
            if g.visibility > 0.9 and box[3] > 10:  # unoccluded: mask bbox ≈ silhouette box
                mask_box = [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
                assert np.all(np.abs(np.array(mask_box) - box) <= 2.0), (mask_box, box)
                checked += 1
    assert checked >= 5


def test_bad_spec_raises():
    with pytest.raises(ValueError, match="split"):
        DatasetSpec(out=Path("x"), split="dev", sequences=1, frames=5, seed=0)
    with pytest.raises(ValueError, match="jitter"):
        DatasetSpec(out=Path("x"), split="train", sequences=1, frames=5, seed=0, jitter="extreme")
    with pytest.raises(ValueError, match="valid names"):
        DatasetSpec(out=Path("x"), split="train", sequences=1, frames=5, seed=0, scenario="moon")
