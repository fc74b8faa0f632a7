"""The two run times: every config field is read on its rule's path, MOTR's rule on a simple
sequence, stored run times mapped onto the rules, and observers that change nothing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jitgym.tracking.model.config import (
    DetectionRuleConfig,
    MotrRuleConfig,
    TrackerConfig,
    runtime_from_stored_fields,
)
from jitgym.tracking.model.runtime import DetectionRuleTracker, JitTrackTracker, MotrRuleTracker

from .synthetic import HEIGHT, WIDTH, gate_network, render, rgb_uint8

OFFSETS = [(2 * t - 5, t - 2) for t in range(6)]
MOTR = MotrRuleConfig(birth_score=0.5, death_score=0.5, output_score=0.5, miss_tolerance=2)


def recording(config):
    """A copy of ``config`` whose class records the fields read (``reads``)."""
    cls = type(config)
    names = {f.name for f in dataclasses.fields(cls)}
    reads: set[str] = set()

    def getattribute(self, name):
        if name in names:
            reads.add(name)
        return object.__getattribute__(self, name)

    spy = type(f"Recording{cls.__name__}", (cls,), {"__getattribute__": getattribute})
    copy = spy(**{n: object.__getattribute__(config, n) for n in names})
    reads.clear()  # the checks at construction do not count
    return copy, reads


def _golden_frames(n: int) -> list[np.ndarray]:
    from pathlib import Path

    from jitgym.tracking.data.synthetic import DatasetSpec, flight

    spec = DatasetSpec(out=Path("unused"), split="test", sequences=1, frames=n, seed=4242,
                       jitter="high")  # fmt: skip
    return [rgb for _, rgb, *_ in flight(spec, 0)]


@pytest.mark.parametrize("rule", ["shipped", "motr"])
def test_every_field_of_the_shipped_run_times_is_read(rule) -> None:
    """The shipped file's run time (and MOTR's rule over the same weights) reads each of its
    config's fields on a stretch of the golden high-jitter sequence."""
    from jitgym.tracking.shipped import load_tracker

    tracker = load_tracker("jittrack", threads=1, backend="torch", rule=rule)
    assert type(tracker) is (DetectionRuleTracker if rule == "shipped" else MotrRuleTracker)
    tracker.runtime, reads = recording(tracker.runtime)
    every = {f.name for f in dataclasses.fields(tracker.runtime)}
    for rgb in _golden_frames(60):
        tracker.update(rgb)
        if reads == every:
            break
    assert sorted(every - reads) == []


def test_every_field_of_the_motr_rule_is_read_on_a_simple_sequence(trained_tiny) -> None:
    tracker = JitTrackTracker(trained_tiny.model, MOTR)
    tracker.runtime, reads = recording(MOTR)
    for offset in OFFSETS:
        tracker.update(rgb_uint8(render(offset)[0]))
    tracker.update(np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8))  # scores below death
    assert reads == {f.name for f in dataclasses.fields(MotrRuleConfig)}


def test_motr_rule_births_deaths_and_ids(trained_tiny) -> None:
    """Three objects are born with ids 1-3 and keep them while they move; gone for
    ``miss_tolerance`` frames they die; back, they are born again under new ids (MOTR has no
    lost-track memory). The reported boxes are the track queries' own."""
    tracker = JitTrackTracker(trained_tiny.model, MOTR)
    assert isinstance(tracker, MotrRuleTracker)
    for offset in OFFSETS:
        tracks = tracker.update(rgb_uint8(render(offset)[0]))
        assert sorted(t.id for t in tracks) == [1, 2, 3]
    assert sorted(t.id for t in tracker.tracklets) == [1, 2, 3]
    by_id = {t.id: t for t in tracker.tracklets}
    for tr in tracks:  # reported on the track's own box this frame
        cx, cy, w, h = by_id[tr.id].box * [WIDTH, HEIGHT, WIDTH, HEIGHT]
        np.testing.assert_allclose(tr.box_xywh_px, [cx - w / 2, cy - h / 2, w, h], atol=1e-3)
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    assert tracker.update(empty) == [] and tracker.num_live_tracks == 3
    assert tracker.update(empty) == [] and tracker.num_live_tracks == 0
    back = tracker.update(rgb_uint8(render(OFFSETS[-1])[0]))
    assert sorted(t.id for t in back) == [4, 5, 6]


def test_observer_sees_the_revival_pairs_and_changes_nothing(trained_tiny) -> None:
    runtime = DetectionRuleConfig(birth_score=0.5, miss_tolerance=2, revive_frames=5,
                                  **gate_network("iou", 0.3))  # fmt: skip
    frames = [rgb_uint8(render(OFFSETS[0])[0])]
    frames += [np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)] * 3 + frames
    plain = JitTrackTracker(trained_tiny.model, runtime)
    watched = JitTrackTracker(trained_tiny.model, runtime)
    events = []
    watched.observer = events.append
    for rgb in frames:
        assert plain.update(rgb) == watched.update(rgb)
    assert [e.frame for e in events] == [1, 2, 3, 4, 5]
    (last,) = [e for e in events if e.revival is not None]
    assert last.frame == 5 and sorted(last.revival.lost_ids) == [1, 2, 3]
    assert last.revival.features.shape[:2] == (3, 3)
    assert sorted(t.id for t in last.tracks) == [1, 2, 3]  # revived


def _stored(**changes) -> dict:
    """A run time as headers without ``rule`` store it (the shipped files' values)."""
    import torch

    from jitgym.tracking.shipped import shipped_checkpoint

    header = torch.load(shipped_checkpoint("jittrack"), map_location="cpu", weights_only=False)
    return {**header["config"]["runtime"], **changes}


def test_stored_run_times_map_onto_the_rules() -> None:
    shipped = runtime_from_stored_fields(_stored())
    assert isinstance(shipped, DetectionRuleConfig)
    assert (shipped.revive_hidden, shipped.camera_motion, shipped.report_score) == (64, True, 0.4)
    # A header with every field at its default (what training writes) is MOTR's rule.
    assert runtime_from_stored_fields({}) == MotrRuleConfig()
    assert runtime_from_stored_fields({"birth_score": 0.6}) == MotrRuleConfig(birth_score=0.6)
    for field, value in (
        ("coast_score", 0.5),
        ("revive_low_score", 0.3),
        ("report_track_blend", 0.2),
        ("report_centre_blend", 0.2),
        ("coast_report", True),
        ("match_weights", [1.0] * 8),
        ("revive_hidden", 0),
    ):
        name = "revive_weights" if field == "revive_hidden" else field
        with pytest.raises(ValueError, match=rf"stored runtime field {name}=.* which no tracker"):
            runtime_from_stored_fields(_stored(**{field: value}))
    with pytest.raises(ValueError, match=r"stored runtime field revive_frames=60 .*hand gates"):
        runtime_from_stored_fields(_stored(revive_weights=[]))
    with pytest.raises(ValueError, match=r"field detection_check=True .*detection check"):
        runtime_from_stored_fields({"detection_check": True})
    with pytest.raises(ValueError, match=r"field camera_motion=True .*camera-motion"):
        runtime_from_stored_fields({"camera_motion": True})
    with pytest.raises(ValueError, match=r"unknown runtime keys \['nope'\]"):
        runtime_from_stored_fields({"nope": 1})
    # The header form names its rule and round-trips.
    config = TrackerConfig(runtime=shipped)
    assert config.to_dict()["runtime"]["rule"] == "detections"
    assert TrackerConfig.from_dict(config.to_dict()) == config
    assert TrackerConfig.from_dict(TrackerConfig().to_dict()).runtime == MotrRuleConfig()
