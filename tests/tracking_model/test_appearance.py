"""The appearance (re-ID) head (run time v1.5): the loss, the head, its fit, the run time."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch

from jitgym.tracking.appearance_fit import (
    AppearanceSamples,
    collect_appearance,
    roc_auc,
    train_appearance_head,
    verification,
    with_appearance_head,
)
from jitgym.tracking.model.appearance import (
    CROP_HEIGHT,
    CROP_MARGIN,
    CROP_WIDTH,
    AppearanceHead,
    CropEncoder,
    box_crops,
    supervised_contrastive_loss,
)
from jitgym.tracking.model.association import UNKNOWN_EMBEDDING, embedding_distance
from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint
from jitgym.tracking.model.config import REVIVAL_FEATURE_CATALOGUE
from jitgym.tracking.model.runtime import JitTrackTracker

from .synthetic import gate_network, render, rgb_uint8
from .test_association import _gap_and_return, _write_gap_sequence, revival_pairs
from .test_runtime import OFFSETS, REPORT

F = {name: k for k, name in enumerate(REVIVAL_FEATURE_CATALOGUE)}


def test_supervised_contrastive_loss_by_hand() -> None:
    # Two people, two identical unit embeddings each, orthogonal to the other person's. At
    # temperature 1 every anchor sees logits (1, 0, 0) for (its twin, the others): the loss is
    # −log(e / (e + 2)) = log(e + 2) − 1.
    e = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    labels = torch.tensor([0, 0, 1, 1])
    loss = supervised_contrastive_loss(e, labels, temperature=1.0)
    assert float(loss) == pytest.approx(math.log(math.e + 2) - 1)
    # Mixed-up labels make it larger; no positive at all gives 0.
    assert float(supervised_contrastive_loss(e, torch.tensor([0, 1, 0, 1]), 1.0)) > float(loss)
    assert float(supervised_contrastive_loss(e, torch.arange(4), 1.0)) == 0.0


def test_head_gives_unit_embeddings_and_reads_unknown_colours() -> None:
    torch.manual_seed(0)
    head = AppearanceHead(d_model=8, dim=4).eval()
    hidden = torch.randn(3, 8)
    colours = torch.rand(3, 6)
    e = head(hidden, colours)
    np.testing.assert_allclose(e.norm(dim=1).detach().numpy(), 1.0, rtol=1e-6)
    unknown = colours.clone()
    unknown[0] = float("nan")
    half = colours.clone()
    half[0] = 0.5
    torch.testing.assert_close(head(hidden, unknown), head(hidden, half))
    with pytest.raises(ValueError, match=r"colours \(N, 6\)"):
        head(hidden, colours[:, :3])
    d = embedding_distance(e.detach().numpy(), e.detach().numpy())
    np.testing.assert_allclose(np.diag(d), 0.0, atol=1e-6)
    assert embedding_distance(np.zeros((2, 0)), np.zeros((3, 0))) is None


def test_roc_auc_by_hand() -> None:
    assert roc_auc(np.array([1, 1, 0, 0], bool), np.array([4.0, 3.0, 2.0, 1.0])) == 1.0
    assert roc_auc(np.array([1, 0, 1, 0], bool), np.array([4.0, 3.0, 2.0, 1.0])) == 0.75
    assert roc_auc(np.array([1, 0], bool), np.array([1.0, 1.0])) == 0.5  # a tie counts half
    with pytest.raises(ValueError, match="needs both classes"):
        roc_auc(np.ones(3, bool), np.arange(3.0))


def _samples(
    seed: int, people: int = 6, per_person: int = 40, signature_in: str = "hidden"
) -> AppearanceSamples:
    """People with a fixed random signature each (plus noise) and one shared mean colour (so
    colour cannot tell them apart), standing within a box size of each other. The signature
    is in the decoder state (``signature_in="hidden"``; grey crops) or only in the crops
    (``"crops"``: each person's lower half has its own colour, the decoder states are
    noise)."""
    signature = np.random.default_rng(99).normal(size=(people, 8))  # the same people always
    legs = np.random.default_rng(98).integers(40, 216, size=(people, 3))
    rng = np.random.default_rng(seed)
    person = np.repeat(np.arange(people), per_person)
    n = person.size
    frame = np.tile(np.arange(1, per_person + 1), people)
    boxes = np.tile([0.5, 0.5, 0.05, 0.2], (n, 1)) + rng.normal(0, 0.005, (n, 4)) * [1, 1, 0, 0]
    crops = np.full((n, CROP_HEIGHT, CROP_WIDTH, 3), 128, dtype=np.uint8)
    hidden = rng.normal(0, 0.7, (n, 8))
    if signature_in == "hidden":
        hidden += signature[person]
    else:
        noisy = legs[person][:, None, None, :] + rng.normal(0, 12, (n, 1, 1, 3))
        crops[:, CROP_HEIGHT // 2 :] = np.clip(noisy, 0, 255).astype(np.uint8)
    return AppearanceSamples(
        hidden=hidden.astype(np.float32),
        colours=np.full((n, 6), 0.4, dtype=np.float32) + rng.normal(0, 0.01, (n, 6)),
        boxes=boxes,
        person=person,
        sequence=np.zeros(n, dtype=np.int64),
        frame=frame,
        crops=crops,
    )


def test_trained_head_tells_people_apart() -> None:
    head, losses = train_appearance_head(_samples(0), d_model=8, dim=8, steps=150, progress=False)
    assert np.mean(losses[-20:]) < 0.8 * np.mean(losses[:20])
    scores = verification(head, _samples(1), aspect=1.0, max_gap=30, max_distance=3.0)
    assert scores["pairs"] > 1000
    assert scores["auc_embedding"] > 0.9  # held-out samples of the same people
    assert abs(scores["auc_colour"] - 0.5) < 0.1  # one shared colour: chance
    with pytest.raises(ValueError, match="steps must be an int >= 1"):
        train_appearance_head(_samples(0), d_model=8, steps=0)


def test_cosine_schedule_falls_to_zero_and_still_learns(monkeypatch) -> None:
    """``schedule="cosine"``: the step learning rates fall from ``lr`` along a half cosine to
    near 0; the head it trains still tells held-out samples apart."""
    rates: list[float] = []
    step = torch.optim.Adam.step

    def recording_step(self, *args, **kwargs):
        rates.append(self.param_groups[0]["lr"])
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", recording_step)
    steps = 150
    head, _ = train_appearance_head(
        _samples(0), d_model=8, dim=8, steps=steps, lr=1e-3, schedule="cosine", progress=False
    )
    assert len(rates) == steps
    expected = 1e-3 * 0.5 * (1 + np.cos(np.pi * np.arange(steps) / steps))
    np.testing.assert_allclose(rates, expected, rtol=1e-6, atol=1e-12)
    assert verification(head, _samples(1), aspect=1.0)["auc_embedding"] > 0.9
    rates.clear()
    train_appearance_head(_samples(0), d_model=8, dim=8, steps=5, lr=1e-3, progress=False)
    assert rates == [1e-3] * 5  # constant (v1.7)
    with pytest.raises(ValueError, match="schedule must be one of .* got 'linear'"):
        train_appearance_head(_samples(0), d_model=8, steps=5, schedule="linear")


def test_box_crops_sample_the_box_with_its_margin() -> None:
    # A horizontal ramp image (value = 2 · x + 10 at pixel centre x) and a red rectangle.
    height, width = 144, 256
    rgb = np.zeros((height, width, 3), dtype=np.uint8)
    rgb[:, :, 1] = (2 * np.arange(width) + 10).clip(0, 255).astype(np.uint8)[None, :]
    rgb[40:80, 100:120, 0] = 200
    # The box is the rectangle exactly (pixel edges 100..120, 40..80) in normalised cxcywh.
    box = np.array([[110 / width, 60 / height, 20 / width, 40 / height]])
    crop = box_crops(rgb, box)
    assert crop.shape == (1, CROP_HEIGHT, CROP_WIDTH, 3) and crop.dtype == np.uint8
    # Crop pixel j samples x = x0 + (j + 0.5) / sx − 0.5 with the box widened by the margin:
    # x0 = 100 − 0.15 · 20 = 97, sx = 16 / 26.
    sx = CROP_WIDTH / (20 * (1 + 2 * CROP_MARGIN[0]))
    x = 97 + (np.arange(CROP_WIDTH) + 0.5) / sx - 0.5
    row = crop[0, CROP_HEIGHT // 2, :, 1].astype(float)
    np.testing.assert_allclose(row, 2 * x + 10, atol=1.0)
    # Red fills the box part (rows of the box, away from its edges) and not the margin.
    margin_rows = int(CROP_HEIGHT * CROP_MARGIN[1] / (1 + 2 * CROP_MARGIN[1]))
    inner = crop[0, margin_rows + 2 : CROP_HEIGHT - margin_rows - 2, 4:-4, 0]
    assert inner.min() == 200
    assert crop[0, 0, :, 0].max() == 0 and crop[0, :, 0, 0].max() == 0
    # A box half outside the image replicates the border; no box gives no crop.
    edge = box_crops(rgb, np.array([[0.0, 0.5, 0.05, 0.2]]))
    assert np.all(edge[0, :, : CROP_WIDTH // 2 - 1, 1] == rgb[0, 0, 1])
    assert box_crops(rgb, np.zeros((0, 4))).shape == (0, CROP_HEIGHT, CROP_WIDTH, 3)
    with pytest.raises(ValueError, match=r"uint8 \(H, W, 3\)"):
        box_crops(rgb.astype(np.float32), box)


def test_crop_head_needs_crops_and_gives_unit_embeddings() -> None:
    torch.manual_seed(0)
    head = AppearanceHead(d_model=8, dim=4, crop=True).eval()
    assert head.reads_crops and not AppearanceHead(8, 4).reads_crops
    hidden, colours = torch.randn(3, 8), torch.rand(3, 6)
    crops = torch.randint(0, 255, (3, CROP_HEIGHT, CROP_WIDTH, 3), dtype=torch.uint8)
    e = head(hidden, colours, crops)
    np.testing.assert_allclose(e.norm(dim=1).detach().numpy(), 1.0, rtol=1e-6)
    # The crop changes the embedding.
    assert not torch.allclose(e, head(hidden, colours, crops.flip(0)[[2, 1, 0]] // 2))
    with pytest.raises(ValueError, match="this head reads box crops"):
        head(hidden, colours)
    with pytest.raises(ValueError, match="crops must be"):
        CropEncoder()(crops[:, :16])


def test_crop_batch_stats_normalise_by_the_crops_and_store_nothing() -> None:
    """``batch_stats``: the training-mode normalisation (the crops' own statistics) in eval
    mode, with the running statistics neither read nor moved."""
    torch.manual_seed(0)
    enc = CropEncoder()
    for m in enc.modules():  # fitted-looking running statistics, far from the batch's
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-2, 2)
            m.running_var.uniform_(0.5, 4)
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    crops = torch.randint(0, 255, (5, CROP_HEIGHT, CROP_WIDTH, 3), dtype=torch.uint8)
    enc.eval()
    with torch.no_grad():
        fitted, own = enc(crops), enc(crops, batch_stats=True)
    assert all(torch.equal(v, enc.state_dict()[k]) for k, v in before.items())
    assert not torch.allclose(fitted, own, atol=1e-3)
    train_mode = copy.deepcopy(enc).train()
    with torch.no_grad():
        torch.testing.assert_close(own, train_mode(crops), rtol=1e-5, atol=1e-5)
    # A crop's features now depend on the other crops of its frame.
    with torch.no_grad():
        alone = enc(crops[:2], batch_stats=True)
    assert not torch.allclose(alone, own[:2], atol=1e-3)
    with pytest.raises(ValueError, match="crop_batch_stats=1 must be a bool"):
        dataclasses.replace(REPORT, crop_batch_stats=1)


def test_trained_crop_head_tells_people_apart_by_their_crops() -> None:
    """The people differ only in their crops' lower half: the crop head learns it, the plain
    head cannot (its decoder states are noise)."""
    train, held_out = _samples(0, signature_in="crops"), _samples(1, signature_in="crops")
    head, _ = train_appearance_head(
        train, d_model=8, dim=8, steps=60, batch_size=64, progress=False, crop=True
    )
    assert verification(head, held_out, aspect=1.0)["auc_embedding"] > 0.95
    plain, _ = train_appearance_head(train, d_model=8, dim=8, steps=60, progress=False)
    assert verification(plain, held_out, aspect=1.0)["auc_embedding"] < 0.7


def test_head_joins_a_checkpoint_without_changing_the_tracker(trained_tiny, tmp_path) -> None:
    model = trained_tiny.model
    head = AppearanceHead(model.d_model, 4)
    joined = with_appearance_head(model, head)
    assert joined.config.model.appearance_dim == 4 and model.appearance is None
    path = save_checkpoint(tmp_path / "app.pt", joined)
    loaded = load_checkpoint(path).model
    torch.testing.assert_close(loaded.appearance.net[0].weight, head.net[0].weight)
    image = torch.as_tensor(rgb_uint8(render(OFFSETS[0])[0])).permute(2, 0, 1)[None] / 255.0
    with torch.inference_mode():
        a = model.decode_frame(model.encode(image), 0, None)
        b = loaded.decode_frame(loaded.encode(image), 0, None)
    torch.testing.assert_close(a.boxes, b.boxes)
    torch.testing.assert_close(a.hidden, b.hidden)


@pytest.fixture(scope="module")
def tiny_with_head(trained_tiny, tmp_path_factory):
    """The tiny tracker with a head fitted on the gap sequence's frames (three rectangles of
    three colours)."""
    root = tmp_path_factory.mktemp("appearance")
    _write_gap_sequence(root)
    samples = collect_appearance(trained_tiny.model, [root / "gap-000"], progress=False)
    assert sorted(set(samples.person.tolist())) == [1, 2, 3]
    head, _ = train_appearance_head(
        samples, trained_tiny.model.d_model, dim=8, steps=60, batch_size=32, progress=False
    )
    return with_appearance_head(trained_tiny.model, head)


@pytest.fixture(scope="module")
def tiny_with_crop_head(trained_tiny, tmp_path_factory):
    """As :func:`tiny_with_head`, with the crop branch (run time v1.7)."""
    root = tmp_path_factory.mktemp("appearance_crop")
    _write_gap_sequence(root)
    samples = collect_appearance(trained_tiny.model, [root / "gap-000"], progress=False)
    head, _ = train_appearance_head(
        samples,
        trained_tiny.model.d_model,
        dim=8,
        steps=60,
        batch_size=32,
        progress=False,
        crop=True,
    )
    return with_appearance_head(trained_tiny.model, head)


def test_crop_head_checkpoint_round_trip(tiny_with_crop_head, tmp_path) -> None:
    model = tiny_with_crop_head
    assert model.config.model.appearance_crop and model.appearance.reads_crops
    loaded = load_checkpoint(save_checkpoint(tmp_path / "crop.pt", model)).model
    assert loaded.config.model.appearance_crop
    rgb = rgb_uint8(render(OFFSETS[0])[0])
    reads = dataclasses.replace(REPORT, match_appearance=1.0)  # embeddings are read
    a, b = JitTrackTracker(model, reads), JitTrackTracker(loaded, reads)
    for tracker in (a, b):
        tracker.update(rgb)
    emb_a, emb_b = (np.stack([t.embedding for t in x.tracklets]) for x in (a, b))
    np.testing.assert_allclose(emb_a, emb_b, rtol=1e-5, atol=1e-6)
    assert emb_a.shape == (3, 8)
    np.testing.assert_allclose(np.linalg.norm(emb_a, axis=1), 1.0, rtol=1e-5)


def test_track_free_states_are_the_run_time_ones(tiny_with_head) -> None:
    """The samples come from a track-free decoding; the run time embeds the track-free half of
    its joint pass, which is the same computation."""
    model = tiny_with_head
    rgb = rgb_uint8(render(OFFSETS[0])[0])
    tracker = JitTrackTracker(model, REPORT)
    tracker.update(rgb)  # tracks exist now: the joint pass decodes them beside
    image = tracker.network.preprocess(rgb)
    with torch.inference_mode():
        enc = model.encode(image)
        _, src = model.decode_frame_checked(enc, 0, tracker._queries())
        alone = model.decode_frame(enc, 0, None)
    torch.testing.assert_close(src.hidden, alone.hidden, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("with_crops", [False, True], ids=["head", "crop-head"])
def test_revival_by_appearance(with_crops, request) -> None:
    """A score reading only the embedding distance gives each returning rectangle its own id
    back; the tracks carry unit embeddings, and the log records the distances."""
    tiny_with_head = request.getfixturevalue(
        "tiny_with_crop_head" if with_crops else "tiny_with_head"
    )
    runtime = dataclasses.replace(REPORT, **gate_network("embedding_distance", 0.3, below=True))
    tracker = JitTrackTracker(tiny_with_head, runtime)
    events = revival_pairs(tracker)
    first, back = _gap_and_return(tracker)
    assert sorted(first) == [1, 2, 3] and sorted(back) == [1, 2, 3]
    for tid, box in back.items():
        np.testing.assert_allclose(box[0] - first[tid][0], 12.0, atol=3.0)
    embedding = np.stack([t.embedding for t in tracker.tracklets])
    np.testing.assert_allclose(np.linalg.norm(embedding, axis=1), 1.0, rtol=1e-6)
    (event,) = events
    dist = event.revival.features[..., F["embedding_distance"]]
    # Each birth is nearest to a different lost track, within the gate; the others are beyond.
    assert sorted(dist.argmin(1).tolist()) == [0, 1, 2] and dist.min(1).max() < 0.3
    assert np.sort(dist, axis=1)[:, 1].min() > 0.3


def test_no_head_means_unknown_embeddings(trained_tiny) -> None:
    tracker = JitTrackTracker(trained_tiny.model, REPORT)
    events = revival_pairs(tracker)
    _gap_and_return(tracker)
    (event,) = events
    assert np.all(event.revival.features[..., F["embedding_distance"]] == UNKNOWN_EMBEDDING)
    assert np.stack([t.embedding for t in tracker.tracklets]).shape == (3, 0)
