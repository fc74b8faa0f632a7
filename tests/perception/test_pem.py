"""The perception-error model: fitting recovers a known model, the backend is seeded and
deterministic, bad files are refused by name."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import jitgym  # noqa: F401
from jitgym.perception.pem.backend import PemBackend, shipped_pem
from jitgym.perception.pem.fit import DEFAULT_BINS, fit_pem
from jitgym.perception.pem.model import PemModel, PemSampler, Table
from jitgym.perception.pem.validate import validate

WIDTH, HEIGHT = 256, 144
P_DETECT_BY_VISIBILITY = np.array([0.15, 0.3, 0.5, 0.7, 0.85, 0.95])


def known_model() -> PemModel:
    rng = np.random.default_rng(5)
    # False positives in the top strip, away from the people (who walk in the lower part).
    fp = np.column_stack(
        [
            rng.uniform(0.1, 0.9, 200),
            rng.uniform(0.05, 0.12, 200),
            rng.uniform(0.02, 0.05, 200),
            rng.uniform(0.05, 0.1, 200),
            rng.uniform(0.4, 0.6, 200),
        ]
    )
    return PemModel(
        tracker="known",
        image_size=(WIDTH, HEIGHT),
        bins=DEFAULT_BINS,
        p_detect=Table(("visibility",), P_DETECT_BY_VISIBILITY.copy()),
        box_mean=Table((), np.array([0.03, -0.02, 0.05, -0.04])),
        box_scale=Table((), np.array([0.04, 0.03, 0.06, 0.05])),
        box_family="gaussian",
        box_ar=np.array([0.5, 0.5, 0.7, 0.7]),
        p_switch=Table((), np.array(0.02)),
        swap_share=0.0,
        p_keep=np.full((2, len(DEFAULT_BINS.unseen)), 0.6),
        score_quantiles=np.tile(np.linspace(0.5, 1.0, 21), (len(DEFAULT_BINS.visibility), 1)),
        fp_birth=Table((), np.array(0.3)),
        fp_survival=Table((), np.array(0.5)),
        fp_boxes=fp,
        min_box_height_px=4.0,
        quality={},
    )


def simulated_records(model: PemModel, episodes: int = 16, frames: int = 150) -> list[dict]:
    """Episodes of six people in separate columns of the image's lower part (boxes 40–60 px
    tall, visibility redrawn every 10 frames), tracked by ``model``'s sampler."""
    out = []
    for e in range(episodes):
        rng = np.random.default_rng(100 + e)
        sampler = PemSampler(model)
        sampler.reset(e)
        n = 6
        heights = rng.uniform(40, 60, n)
        xs = 10 + 40 * np.arange(n) + rng.uniform(0, 5, n)
        vis = rng.uniform(0, 1, n)
        people, tracks, frame_rows = [], [], []
        for t in range(1, frames + 1):
            if t % 10 == 1:
                vis = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0.05, 1.0, n))
            xs = xs + rng.normal(0, 0.3, n)
            boxes = np.column_stack([xs, np.full(n, 140 - heights), heights * 0.4, heights])
            shake = float(rng.uniform(0, 3))
            frame_rows.append([t, shake])
            for i in range(n):
                visible = boxes[i] if vis[i] > 0 else np.full(4, np.nan)
                people.append([t, i + 1, 2, vis[i], *boxes[i], *visible, 8.0])
            for tid, box, score in sampler.step(np.arange(1, n + 1), boxes, vis, shake):
                tracks.append([t, tid, *box, score])
        out.append(
            {
                "people": np.array(people),
                "tracks": np.array(tracks),
                "frames": np.array(frame_rows),
                "meta": {},
            }
        )
    return out


@pytest.fixture(scope="module")
def known_fit() -> tuple[PemModel, PemModel, list[dict]]:
    model = known_model()
    records = simulated_records(model)
    return model, fit_pem(records, "known", (WIDTH, HEIGHT)), records


def test_fit_recovers_known_detection_and_box_error(known_fit) -> None:
    truth, fitted, _ = known_fit
    q = fitted.quality
    assert "visibility" in q["detection"]["factors"], q["detection"]
    assert "shake" not in q["detection"]["factors"], "shake plays no part in the known model"
    # Detection probability per visibility bin, averaged over any other factor kept.
    vis_axis = fitted.p_detect.factors.index("visibility")
    other = tuple(i for i in range(fitted.p_detect.values.ndim) if i != vis_axis)
    recovered = fitted.p_detect.values.mean(axis=other) if other else fitted.p_detect.values
    np.testing.assert_allclose(recovered, P_DETECT_BY_VISIBILITY, atol=0.06)
    assert fitted.box_family == "gaussian"
    mean = fitted.box_mean.values.reshape(-1, 4).mean(axis=0)
    scale = fitted.box_scale.values.reshape(-1, 4).mean(axis=0)
    np.testing.assert_allclose(mean, truth.box_mean.values, atol=0.01)
    np.testing.assert_allclose(scale, truth.box_scale.values, rtol=0.15)
    np.testing.assert_allclose(fitted.box_ar, truth.box_ar, atol=0.1)


def test_fit_recovers_identity_and_false_positive_rates(known_fit) -> None:
    _, fitted, _ = known_fit
    assert fitted.p_switch.values.mean() == pytest.approx(0.02, rel=0.35)
    assert fitted.p_keep.mean() == pytest.approx(0.6, abs=0.1)
    assert fitted.fp_birth.values.mean() == pytest.approx(0.3, rel=0.2)
    assert fitted.fp_survival.values.mean() == pytest.approx(0.5, abs=0.06)


def test_validation_of_a_model_against_its_own_records(known_fit) -> None:
    _, fitted, records = known_fit
    result = validate(fitted, records[:6], replicates=2)
    for check in result["checks"]:
        assert check["recall_ok"], check
        assert check["median_centre_error_px_ok"], check
    oracle = result["rows"]["oracle"][0]["recall_by_visibility"]
    low = [v for v in list(oracle.values())[:2] if v is not None]
    assert all(v == 0.0 for v in low), "the oracle drops people below 25 % visibility"


def test_file_round_trip_and_refusals(tmp_path, known_fit) -> None:
    _, fitted, _ = known_fit
    path = fitted.save(tmp_path / "m.json")
    again = PemModel.load(path)
    assert again.p_detect.factors == fitted.p_detect.factors
    np.testing.assert_array_equal(again.p_detect.values, fitted.p_detect.values)
    (tmp_path / "garbage.json").write_bytes(b"\x00\x01 not json")
    with pytest.raises(ValueError, match="garbage.json.*not a perception-error model"):
        PemModel.load(tmp_path / "garbage.json")
    (tmp_path / "foreign.json").write_text(json.dumps({"format": "something-else/2"}))
    with pytest.raises(ValueError, match="format 'something-else/2'"):
        PemModel.load(tmp_path / "foreign.json")
    broken = json.loads(path.read_text())
    broken["p_detect"]["values"] = [2.0] * len(DEFAULT_BINS.visibility)
    (tmp_path / "broken.json").write_text(json.dumps(broken))
    with pytest.raises(ValueError, match="broken.json is a corrupt.*outside"):
        PemModel.load(tmp_path / "broken.json")
    truncated = path.read_text()[: len(path.read_text()) // 2]
    (tmp_path / "truncated.json").write_text(truncated)
    with pytest.raises(ValueError, match="truncated.json"):
        PemModel.load(tmp_path / "truncated.json")
    with pytest.raises(ValueError, match="perception_kwargs"):
        PemBackend()


def _episode(perception: str, **kwargs) -> tuple[np.ndarray, slice]:
    env = gym.make("jitgym/Follow-v0", scenario="occlusion", perception=perception, **kwargs)
    obs, _ = env.reset(seed=11)
    rows = [obs]
    for _ in range(25):
        obs, *_ = env.step(np.array([0.3, 0.0, 0.0, 0.1], dtype=np.float32))
        rows.append(obs)
    visible = env.unwrapped.observation_layout["box_visible"]
    env.close()
    return np.array(rows), visible


@pytest.mark.parametrize("name", ["jittrack-pem", "motr-baseline-pem"])
def test_shipped_pem_backend_is_seeded_and_deterministic(name: str) -> None:
    a, visible = _episode(name)
    b, _ = _episode(name)
    np.testing.assert_array_equal(a, b)
    assert a[:, visible].any(), "the shipped model should report the target in an easy episode"
    user, _ = _episode(
        "pem", perception_kwargs={"path": str(shipped_pem(name.removesuffix("-pem")))}
    )
    np.testing.assert_array_equal(a, user)


def _ids_over_frames(model: PemModel, targets, frames: int = 400) -> np.ndarray:
    """(frames, 2) ids of two fully visible, overlapping people, always detected."""
    sampler = PemSampler(model)
    sampler.reset(3)
    boxes = np.array([[100.0, 40.0, 30.0, 80.0], [110.0, 42.0, 30.0, 80.0]])
    out = []
    for _ in range(frames):
        tracks = sampler.step(np.array([1, 2]), boxes, np.ones(2), 1.0, targets)
        by_box = sorted(tracks, key=lambda tr: tr[1][0])[:2]  # left person first
        out.append([tid for tid, _, _ in by_box])
    return np.array(out)


def test_an_id_exchange_fires_at_the_smaller_of_the_two_hazards() -> None:
    """A passer-by with a high switch hazard next to the followed person, whose fitted hazard
    is 0: the followed person keeps its id (an exchange would change two ids at the passer-by's
    rate). Two passers-by with the same hazard h exchange at about h per frame."""
    model = known_model()
    model.p_detect = Table((), np.array(1.0))
    model.fp_birth = Table((), np.array(0.0))
    model.box_scale = Table((), np.full(4, 1e-4))
    model.p_switch = Table(("target",), np.array([0.2, 0.0]))
    model.swap_share = 1.0
    ids = _ids_over_frames(model, np.array([False, True]))
    assert len(set(ids[:, 1])) == 1  # the followed person's id never changes
    both = _ids_over_frames(model, None)
    changes = np.mean(both[1:, 0] != both[:-1, 0])
    assert 0.12 < changes < 0.28  # ≈ 0.2: swaps per frame at one member's hazard
    assert np.all(both[:, 0] != both[:, 1])
