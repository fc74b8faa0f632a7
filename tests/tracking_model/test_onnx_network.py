"""The ONNX Runtime backend: the same network outputs as the torch module, for the shipped
trackers, every track count and both decodings; backend choice and its errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from jitgym.tracking.model import onnx_network
from jitgym.tracking.model.appearance import CROP_HEIGHT, CROP_WIDTH
from jitgym.tracking.model.bench import bench_tracker, synthetic_frames
from jitgym.tracking.model.config import jittrack
from jitgym.tracking.model.model import JitTrackModel, TrackQueries
from jitgym.tracking.model.onnx_network import (
    BACKEND_ENV,
    OnnxNetwork,
    resolve_backend,
    weights_key,
)
from jitgym.tracking.model.runtime import JitTrackTracker
from jitgym.tracking.shipped import shipped_checkpoint

pytestmark = pytest.mark.skipif(
    not onnx_network.onnx_available(), reason="onnx / onnxruntime not installed"
)

TOL = 1e-4
FIELDS = ("logits", "boxes", "hidden", "query_content", "det_ref")


@pytest.fixture(scope="module", params=["jittrack", "motr-baseline"])
def shipped(request):
    """(torch tracker, its OnnxNetwork, a preprocessed frame) of a shipped file."""
    tracker = JitTrackTracker.from_checkpoint(shipped_checkpoint(request.param))
    frame = synthetic_frames(1, 256, 144, 6, np.random.default_rng(3))[0]
    return tracker, OnnxNetwork(tracker.model, threads=1), tracker.network.preprocess(frame)


def _tracks(n: int, d: int, seed: int) -> TrackQueries:
    g = torch.Generator().manual_seed(seed)
    boxes = torch.rand(n, 4, generator=g) * torch.tensor([0.6, 0.6, 0.1, 0.2]) + 0.2
    return TrackQueries(torch.randn(n, d, generator=g), boxes)


def test_encode_matches_the_module(shipped) -> None:
    tracker, net, image = shipped
    with torch.inference_mode():
        ref, out = tracker.model.encode(image), net.encode(image)
    assert torch.allclose(out.memory, ref.memory, atol=TOL)
    assert torch.equal(out.memory_pos, ref.memory_pos)
    for name in ("logits", "log_size", "offset", "features"):
        assert torch.allclose(getattr(out.heatmap, name), getattr(ref.heatmap, name), atol=TOL)


@pytest.mark.parametrize("shared", [False, True])
def test_checked_decoding_matches_the_module_for_any_track_count(shipped, shared) -> None:
    """One graph serves every track count (exported at 3 tracks), another none."""
    tracker, net, image = shipped
    model = tracker.model
    with torch.inference_mode():
        enc = model.encode(image)
        for n in (0, 1, 7, 23):
            tracks = _tracks(n, model.d_model, seed=n)
            ref = model.decode_frame_checked(enc, 0, tracks, shared_detections=shared)
            out = net.decode_frame_checked(enc, 0, tracks, shared_detections=shared)
            for r, o in zip(ref, out, strict=True):
                assert o.num_det == r.num_det and o.num_tracks == r.num_tracks
                for name in FIELDS:
                    assert torch.allclose(getattr(o, name), getattr(r, name), atol=TOL), (n, name)
                for name in ("motion_bias", "dilution"):
                    a, b = getattr(r, name), getattr(o, name)
                    assert (a is None) == (b is None), (n, name)
                    if a is not None:
                        assert torch.allclose(b, a, atol=TOL), (n, name)


@pytest.mark.parametrize("batch_stats", [False, True])
def test_crop_features_match_the_module_for_any_crop_count(shipped, batch_stats) -> None:
    tracker, net, _ = shipped
    crop = tracker.model.appearance.crop
    g = torch.Generator().manual_seed(4)
    with torch.inference_mode():
        for n in (1, 4, 13):
            crops = torch.randint(0, 256, (n, CROP_HEIGHT, CROP_WIDTH, 3), generator=g)
            crops = crops.to(torch.uint8)
            ref = crop(crops, batch_stats)
            assert torch.allclose(net.crop_features(crops, batch_stats), ref, atol=TOL), n
    with pytest.raises(ValueError, match="crops must be"):
        net.crop_features(crops[:, :8])


@pytest.mark.parametrize("batch_stats", [False, True])
def test_embedding_matches_the_appearance_head_for_any_box_count(shipped, batch_stats) -> None:
    """Crop CNN and MLP in one graph, unknown colours (NaN) included."""
    tracker, net, _ = shipped
    head = tracker.model.appearance
    g = torch.Generator().manual_seed(5)
    with torch.inference_mode():
        for n in (1, 4, 13):
            hidden = torch.randn(n, tracker.model.d_model, generator=g)
            colours = torch.rand(n, 6, generator=g)
            colours[0, 3:] = float("nan")
            crops = torch.randint(0, 256, (n, CROP_HEIGHT, CROP_WIDTH, 3), generator=g)
            crops = crops.to(torch.uint8)
            ref = head(hidden, colours, crops, batch_stats)
            assert torch.allclose(net.embed(hidden, colours, crops, batch_stats), ref, atol=TOL)
    with pytest.raises(ValueError, match="reads box crops"):
        net.embed(hidden, colours)
    with pytest.raises(ValueError, match="colours"):
        net.embed(hidden, colours[:, :3], crops)


def test_query_interaction_matches_qim_for_any_track_count(shipped) -> None:
    tracker, net, _ = shipped
    qim, d = tracker.model.qim, tracker.model.d_model
    g = torch.Generator().manual_seed(6)
    with torch.inference_mode():
        for n in (0, 1, 9):
            hidden, content = torch.randn(2, 1, n, d, generator=g)
            ref = qim(hidden, content)
            assert torch.allclose(net.query_interaction(hidden, content), ref, atol=TOL), n


def test_trackers_agree_over_the_first_frames() -> None:
    """The whole run time on either backend: the same ids and boxes (to 0.05 px) while no
    decision sits within float rounding of its threshold (the first frames here)."""
    frames = synthetic_frames(6, 256, 144, 5, np.random.default_rng(0))
    path = shipped_checkpoint("jittrack")
    a = JitTrackTracker.from_checkpoint(path, backend="torch")
    b = JitTrackTracker.from_checkpoint(path, backend="onnx", threads=1)
    assert (a.backend, b.backend) == ("torch", "onnx")
    for frame in frames:
        ta, tb = a.update(frame), b.update(frame)
        assert not b.model.training  # the torch parts (QIM, the crop CNN's norms) in eval
        assert [t.id for t in ta] == [t.id for t in tb]
        for x, y in zip(ta, tb, strict=True):
            np.testing.assert_allclose(x.box_xywh_px, y.box_xywh_px, atol=0.05)


def test_exports_are_shared_by_weights_and_frozen() -> None:
    torch.manual_seed(0)
    model = JitTrackModel(jittrack()).eval()
    key = weights_key(model)
    first = OnnxNetwork(model, threads=1)
    assert not model.training  # the exporter leaves the mode it found (the wrappers': eval)
    assert (key, "encode") in onnx_network._EXPORTS
    count = len(onnx_network._EXPORTS)
    OnnxNetwork(model, threads=1)  # the same weights: no new export
    assert len(onnx_network._EXPORTS) == count
    image = torch.rand(1, 3, 144, 256)
    with torch.inference_mode():
        before = first.encode(image).memory.clone()
        with torch.no_grad():
            model.backbone.stage2[0].weight.add_(0.05)  # (a scale the norm after it would undo)
        assert weights_key(model) != key
        # The graph keeps the weights it was exported with.
        assert torch.equal(first.encode(image).memory, before)
        assert not torch.allclose(model.encode(image).memory, before, atol=TOL)


def test_bad_inputs_and_backends_are_refused(monkeypatch) -> None:
    torch.manual_seed(0)
    net = OnnxNetwork(JitTrackModel(jittrack()), threads=1)
    with pytest.raises(ValueError, match=r"images must be \(1, 3, 144, 256\)"):
        net.encode(torch.rand(1, 3, 72, 128))
    with pytest.raises(ValueError, match="threads=0"):
        OnnxNetwork(net.model, threads=0)
    with pytest.raises(ValueError, match="threads=0 must be ≥ 1"):
        JitTrackTracker(net.model, backend="onnx", threads=0)
    with pytest.raises(ValueError, match="reads no box crops"):
        net.crop_features(torch.zeros(1, CROP_HEIGHT, CROP_WIDTH, 3, dtype=torch.uint8))
    with pytest.raises(ValueError, match="backend='tensorrt' is not one of"):
        resolve_backend("tensorrt")
    monkeypatch.delenv(BACKEND_ENV, raising=False)
    assert resolve_backend("auto") == "onnx"
    assert resolve_backend("torch") == "torch"
    monkeypatch.setenv(BACKEND_ENV, "torch")
    assert resolve_backend("auto") == "torch"
    assert resolve_backend("onnx") == "onnx"  # an explicit choice wins
    monkeypatch.setenv(BACKEND_ENV, "cuda")
    with pytest.raises(ValueError, match=f"{BACKEND_ENV}='cuda'"):
        resolve_backend("auto")
    monkeypatch.setattr(onnx_network, "onnx_available", lambda: False)
    monkeypatch.delenv(BACKEND_ENV)
    assert resolve_backend("auto") == "torch"
    with pytest.raises(ImportError, match="pip install onnx onnxruntime"):
        resolve_backend("onnx")


def test_bench_reports_the_backend_and_its_threads() -> None:
    result = bench_tracker(n_frames=3, warmup=1, threads=2, backend="onnx")
    assert result["backend"] == "onnx" and result["torch_threads"] == 1
    assert torch.get_num_threads() == 1  # restored (this folder's conftest sets 1)
    assert result["median_ms"] > 0
