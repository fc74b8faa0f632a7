import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import jitgym  # noqa: F401
from jitgym.perception.fusion import FusionConfig, Measurement, TargetFusion, range_clusters
from jitgym.perception.oracle import OracleBackend, OracleConfig
from jitgym.perception.target_lock import TargetLock
from jitgym.policies import load_policy
from jitgym.sensors.camera import Camera
from jitgym.types import box_iou

CLEAN = {"miss_rate": 0.0, "id_swap_prob": 0.0, "box_noise_frac": 0.03}


def test_kalman_filter_tracks_constant_velocity_exactly():
    fusion = TargetFusion(Camera())
    cov = np.eye(3) * 0.01
    for k in range(40):
        fusion.predict(0.1)
        p = np.array([1.0 + 1.2 * 0.1 * k, 2.0 - 0.5 * 0.1 * k, 0.9])
        assert fusion.update(Measurement(p, cov, "lidar", 10))
    est = fusion.estimate()
    assert np.allclose(est.velocity[:2], [1.2, -0.5], atol=0.05)
    # A jump of 5 m is gated out and the filter coasts; after the timeout it resets.
    fusion.predict(0.1)
    assert not fusion.update(Measurement(est.position + [5.0, 0, 0], cov, "lidar", 10))
    for _ in range(int(fusion.config.coast_timeout_s / 0.1) + 1):
        fusion.predict(0.1)
    assert not fusion.initialized


def test_range_clusters_split_on_gaps():
    ranges = np.array([4.0, 4.1, 4.05, 7.0, 7.2, 7.1, 7.15, 12.0])
    clusters = range_clusters(ranges, gap=0.4, min_points=3)
    assert [sorted(ranges[c].tolist()) for c in clusters] == [
        [4.0, 4.05, 4.1],
        [7.0, 7.1, 7.15, 7.2],
    ]


def test_box_range_fallback_recovers_distance():
    cam = Camera()
    fusion = TargetFusion(cam, FusionConfig(person_height_m=1.75))
    pose = cam.pose(np.array([0.0, 0.0, 1.0]), np.eye(3))
    pose = dataclasses.replace(pose, rotation=np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float))
    # A 1.75 m person 7 m ahead spans f · 1.75 / 7 = 32 px.
    h = cam.K[1, 1] * 1.75 / 7.0
    m = fusion.box_range_measurement(np.array([128 - 5, 72 - h / 2, 10, h]), pose)
    assert np.allclose(m.position, pose.position + [7.0, 0.0, 0.0], atol=0.05)
    assert m.covariance[0, 0] > m.covariance[1, 1]  # range is the uncertain direction


def _follow(env_id, steps, hide=None, seed=3):
    env = gym.make(env_id, perception="oracle", perception_kwargs=CLEAN)
    u = env.unwrapped
    policy = load_policy("pursuit", env)
    obs, _ = env.reset(seed=seed)
    backend = u.backend
    original = backend.update

    def update(frame):  # hide the target from the tracker while hide(t) is true
        if hide is not None and hide(frame.time_s):
            gts = [
                dataclasses.replace(g, visible_box=None, visibility=0.0)
                if g.role == "target"
                else g
                for g in frame.ground_truth
            ]
            frame = dataclasses.replace(frame, ground_truth=gts)
        return original(frame)

    backend.update = update
    log = []
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy.predict(obs))
        est = u.sensor_data().estimate
        people = {p.role: p.position[:2] for p in u.sim.people if p.role != "bystander"}
        log.append((u.sim.time, est.initialized, est.position[:2].copy(), people, info))
        assert not term, info["termination_reason"]
    env.close()
    return log


def test_fusion_converges_on_a_walking_target():
    log = _follow("jitgym/FollowStraight-v0", 100)
    err = [np.linalg.norm(p - ppl["target"]) for t, ok, p, ppl, _ in log if t > 3.0 and ok]
    assert len(err) > 60
    assert np.median(err) < 0.3 and np.percentile(err, 95) < 0.5


def test_fusion_survives_a_3s_occlusion_without_jumping_to_the_distractor():
    hide = lambda t: 6.0 <= t < 9.0  # noqa: E731
    log = _follow("jitgym/FollowOcclusion-v0", 140, hide=hide)
    for t, ok, p, ppl, info in log:
        if ok:  # the estimate never sides with the distractor
            assert np.linalg.norm(p - ppl["target"]) < np.linalg.norm(p - ppl["distractor"]) or (
                np.linalg.norm(ppl["target"] - ppl["distractor"]) < 0.6
            )
        if 6.2 <= t < 9.0:
            assert info["locked_on"] != "distractor"
    after = [
        (info["locked_on"], np.linalg.norm(p - ppl["target"]))
        for t, ok, p, ppl, info in log
        if t >= 10.5
    ]
    assert sum(lk == "target" for lk, _ in after) >= 0.8 * len(after)
    assert np.median([e for _, e in after]) < 0.4


def test_oracle_swaps_ids_and_renews_after_max_age():
    from jitgym.types import Frame, PersonGroundTruth

    def gt(body, box, vis=1.0):
        return PersonGroundTruth(
            body,
            "bystander",
            None if box is None else np.array(box, np.float32),
            None,
            None,
            vis,
            5.0,
        )

    oracle = OracleBackend(
        OracleConfig(miss_rate=0.0, id_swap_prob=1.0, box_noise_frac=0.0, max_age_frames=2)
    )
    oracle.reset(0)
    frame = lambda gts: Frame(0.0, None, None, gts)  # noqa: E731
    t1 = oracle.update(frame([gt(1, [10, 10, 20, 40]), gt(2, [100, 10, 20, 40])]))
    ids = {round(float(t.box_xywh_px[0])): t.id for t in t1}
    assert ids == {10: 1, 100: 2}
    t2 = oracle.update(frame([gt(1, [10, 10, 20, 40]), gt(2, [12, 10, 20, 40])]))  # overlap: swap
    ids2 = {round(float(t.box_xywh_px[0])): t.id for t in t2}
    assert ids2 == {10: 2, 12: 1}
    for _ in range(3):
        oracle.update(frame([gt(1, None, 0.0), gt(2, None, 0.0)]))
    t3 = oracle.update(frame([gt(1, [10, 10, 20, 40])]))
    assert t3[0].id == 3  # a new identity after more than max_age frames unseen
    assert box_iou(t3[0].box_xywh_px, np.array([10, 10, 20, 40])) == 1.0


def test_lock_requires_designation_and_reacquires_same_id():
    lock = TargetLock()
    fusion = TargetFusion(Camera())
    from jitgym.types import Track

    tr = [Track(4, np.array([50, 50, 10, 30]), 0.9), Track(5, np.array([150, 50, 10, 30]), 0.9)]
    got = lock.select(
        tr, fusion, None, np.zeros((0, 3)), designation_box=np.array([151, 50, 10, 30])
    )
    assert got.id == 5
    assert lock.select(tr[:1], fusion, None, np.zeros((0, 3))) is None  # missed this frame
    assert lock.select(tr, fusion, None, np.zeros((0, 3))).id == 5  # same id back: relocked


@pytest.mark.parametrize("bad", [{"miss_rate": 1.5}, {"box_noise_frac": -1.0}])
def test_bad_oracle_config(bad):
    with pytest.raises(ValueError):
        OracleConfig(**bad)
