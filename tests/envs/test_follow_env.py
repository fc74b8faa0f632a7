import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import jitgym  # noqa: F401  (registers the ids)
from jitgym.envs.config import FollowConfig
from jitgym.envs.follow_env import lidar_sectors
from jitgym.envs.registration import ENV_IDS
from jitgym.envs.task import FollowTask, TruthStep


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_checkers_pass_for_every_registered_id(env_id):
    env = gym.make(env_id, perception="oracle")
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


def test_default_perception_is_the_frozen_jittrack_tracker():
    """Without a perception argument the env runs the shipped JitTrack checkpoint on the
    rendered camera frame, and its observations come from that tracker's tracks."""
    from jitgym.perception.tracker_backend import TrackerBackend

    env = gym.make("jitgym/Follow-v0")
    u = env.unwrapped
    assert u.config.perception == "jittrack" and isinstance(u.backend, TrackerBackend)
    assert not any(p.requires_grad for p in u.backend.tracker.model.parameters())
    assert not u.backend.tracker.model.training
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    for _ in range(15):
        obs, _, term, trunc, _ = env.step(np.zeros(4, dtype=np.float32))
        assert env.observation_space.contains(obs)
        assert not term and not trunc
    assert u.backend.tracker.num_live_tracks > 0  # it found the people in view
    assert u.backend.tracker.backend == "onnx"  # ONNX Runtime, installed with the package
    # Torch runs the step's rest on one thread fewer than the graphs, during the step only.
    import torch

    assert u.backend.tracker.torch_threads == max(1, torch.get_num_threads() - 1)
    env.close()


def test_perception_kwargs_choose_the_tracker_backend():
    env = gym.make("jitgym/Follow-v0", perception_kwargs={"backend": "torch"})
    assert env.unwrapped.backend.tracker.backend == "torch"
    env.close()
    with pytest.raises(ValueError, match="backend='tflite' is not one of"):
        gym.make("jitgym/Follow-v0", perception_kwargs={"backend": "tflite"})


def test_make_with_module_prefix_and_kwargs():
    env = gym.make(
        "jitgym:jitgym/Follow-v0", scenario="turning", follow_distance_m=5.0, perception="oracle"
    )
    assert env.unwrapped.config.scenario == "turning"
    assert env.unwrapped.config.follow_distance_m == 5.0
    assert env.spec.max_episode_steps == 500
    env.close()


def rollout(seed, steps=200, env_id="jitgym/FollowOcclusion-v0"):
    env = gym.make(env_id, perception="oracle")
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [(obs, 0.0, info)]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
        out.append((obs, r, info))
        if term or trunc:
            obs, info = env.reset()
    env.close()
    return out


def test_same_seed_identical_different_seed_different():
    a, b, c = rollout(7), rollout(7), rollout(8)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        assert np.array_equal(oa, ob) and ra == rb
        assert ia == ib
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=True))


def test_env_pickles_and_runs_in_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = gym.make("jitgym/FollowStraight-v0", perception="oracle")
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env.unwrapped))
    obs, _ = clone.reset(seed=0)
    assert obs.shape == env.observation_space.shape
    clone.close()
    env.close()
    # Workers start fresh (forkserver): the "jitgym:" prefix imports the package there.
    vec = SubprocVecEnv(
        [lambda: gym.make("jitgym:jitgym/FollowStraight-v0", perception="oracle")] * 2
    )
    vec.seed(3)
    obs = vec.reset()
    for _ in range(5):
        obs, rew, done, infos = vec.step(np.zeros((2, 4), dtype=np.float32))
    assert obs.shape == (2, 45) and np.all(np.isfinite(obs)) and len(infos) == 2
    vec.close()


@pytest.mark.parametrize(
    "scenario", ["straight", "turning", "aggressive", "occlusion", "cluttered", "crowd"]
)
def test_observations_finite_and_in_bounds_with_random_actions(scenario):
    env = gym.make("jitgym/Follow-v0", scenario=scenario, perception="oracle")
    space = env.observation_space
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    seen = [obs]
    for _ in range(120):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        assert np.all(np.isfinite(obs)) and space.contains(obs) and np.isfinite(r)
        seen.append(obs)
        if term or trunc:
            assert info["termination_reason"] in ("collision", "lost", "mislead", "")
            obs, _ = env.reset()
    assert np.ptp(np.array(seen), axis=0).max() > 0  # not a constant observation
    env.close()


def test_out_of_range_actions_are_clipped():
    env = gym.make("jitgym/FollowStraight-v0", perception="oracle")
    env.reset(seed=2)
    _, _, _, _, info = env.step(np.array([5.0, -7.0, 0.0, 0.0], dtype=np.float32))
    assert np.allclose(env.unwrapped._prev_action, [1.0, -1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="4 values"):
        env.step(np.zeros(3))
    env.close()


def _truth(distance, bearing, height):
    return TruthStep(distance, bearing, height, True, None, True, "target", 1)


def test_reward_terms_match_hand_computation():
    cfg = FollowConfig(follow_distance_m=4.0, follow_height_m=3.0)
    task = FollowTask(cfg)
    a, prev = np.array([1.0, 0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.0, 0.5])
    # θ = 15°, FOV/2 = 45°, d = 5 m: 1 − 15/45 − 1/4 = 0.41667
    total, terms = task.reward(_truth(5.0, math.radians(15), 3.6), a, prev, collided=False)
    assert math.isclose(terms["track"], 1 - 1 / 3 - 0.25)
    assert math.isclose(terms["altitude"], -0.2 * 0.6 / 3.0)
    assert math.isclose(terms["smoothness"], -0.05 * 1.0 / 4.0)
    assert terms["collision"] == 0.0
    assert math.isclose(total, sum(terms.values()))
    # Far off and behind: the tracking term clips at −1; a collision costs the weight.
    _, terms = task.reward(_truth(20.0, math.pi, 3.0), a, a, collided=True)
    assert terms["track"] == -1.0 and terms["collision"] == -10.0 and terms["smoothness"] == 0.0


def test_proximity_term_is_off_by_default_and_linear_under_the_margin():
    a = np.zeros(4)
    near = TruthStep(4.0, 0.0, 3.0, True, None, True, "target", 1, obstacle_distance_m=0.5)
    _, terms = FollowTask(FollowConfig()).reward(near, a, a, collided=False)
    assert terms["proximity"] == 0.0  # weight 0: the registered ids' reward is unchanged
    cfg = FollowConfig(reward_weights={"proximity": 2.0}, proximity_margin_m=2.0)
    task = FollowTask(cfg)
    assert math.isclose(task.reward(near, a, a, False)[1]["proximity"], -2.0 * (1 - 0.5 / 2.0))
    far = TruthStep(4.0, 0.0, 3.0, True, None, True, "target", 1, obstacle_distance_m=2.5)
    assert task.reward(far, a, a, False)[1]["proximity"] == 0.0
    inside = TruthStep(4.0, 0.0, 3.0, True, None, True, "target", 1, obstacle_distance_m=-0.1)
    assert task.reward(inside, a, a, False)[1]["proximity"] == -2.0
    with pytest.raises(ValueError, match="proximity_margin_m"):
        FollowConfig(proximity_margin_m=0.0)


def test_cluttered_info_reports_the_obstacle_clearance():
    env = gym.make("jitgym/FollowCluttered-v1", perception="oracle")
    _, info = env.reset(seed=2)
    assert 0 < info["obstacle_distance_m"] < 60
    _, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
    summary = info["follow_summary"]
    assert summary["min_obstacle_distance_m"] <= info["obstacle_distance_m"]
    env.close()


def test_termination_rules():
    cfg = FollowConfig()
    task = FollowTask(cfg)
    lost = TruthStep(4.0, 0.0, 3.0, False, None, False, "none", None)
    for _ in range(50):
        term, reason = task.step(lost, False, 0.1)
        assert not term
    term, reason = task.step(lost, False, 0.1)
    assert term and reason == "lost" and not task.success
    task.reset()
    misled = TruthStep(4.0, 0.0, 3.0, True, None, False, "distractor", 2)
    results = [task.step(misled, False, 0.1) for _ in range(21)]
    assert results[19] == (False, "") and results[20] == (True, "mislead")


def test_v1_success_asks_the_distance_band():
    """v1: a follow that hangs back (8 m for a 4 m follow distance) on more than 20 % of the
    steps fails; v0 keeps the old rule."""
    in_band = TruthStep(5.5, 0.0, 3.0, True, None, True, "target", 1)
    far = TruthStep(8.0, 0.0, 3.0, True, None, True, "target", 1)
    v1 = FollowConfig(**{k: v for k, v in ENV_IDS["jitgym/Follow-v1"].items()})
    assert v1.follow_band_m == 2.0 and v1.follow_band_fraction == 0.8
    for cfg, want in ((v1, [True, False]), (FollowConfig(), [True, True])):
        task = FollowTask(cfg)
        for _ in range(8):
            task.step(in_band, False, 0.1)
        task.step(far, False, 0.1)
        task.step(far, False, 0.1)  # 8 of 10 in the band: still a success
        got = [task.success]
        task.step(far, False, 0.1)  # 8 of 11
        got.append(task.success)
        assert got == want
        if cfg is v1:
            assert task.summary()["fraction_in_band"] == pytest.approx(8 / 11)
    env = gym.make("jitgym/FollowOcclusion-v1", perception="oracle")
    assert env.unwrapped.config.follow_band_m == 2.0
    assert env.unwrapped.config.scenario == "occlusion"
    env.close()


def test_lidar_sectors_geometry():
    pts = np.array([[3.0, 0.0, 3.0], [0.0, 2.0, 3.2], [-5.0, 0.0, 1.0]])  # ahead, left, below band
    s = lidar_sectors(pts, np.array([0.0, 0.0, 3.0]), 0.0, 4, 10.0)
    assert np.allclose(s, [0.3, 0.2, 1.0, 1.0])
    s = lidar_sectors(pts, np.array([0.0, 0.0, 3.0]), math.pi / 2, 4, 10.0)  # facing north
    assert np.allclose(s, [0.2, 1.0, 1.0, 0.3])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"scenario": "moon"}, "scenario must be one of"),
        ({"perception": "yolo"}, "perception must be one of"),
        ({"camera_hfov_deg": 200.0}, "camera_hfov_deg"),
        ({"camera_width": 8}, "camera_width"),
        ({"control_hz": 7.0}, "integer multiple"),
        ({"control_hz": 0.0}, "control_hz"),
        ({"follow_distance_m": 0.1}, "follow_distance_m"),
        ({"render_mode": "depth"}, "render_mode"),
        ({"reward_weights": {"track": -1.0}}, "reward weight track"),
        ({"reward_weights": {"speed": 1.0}}, "unknown reward_weights fields"),
        ({"action_limits": {"max_up_mps": 0.0}}, "max_up_mps"),
        ({"wind": 3.0}, "unknown FollowEnv arguments"),
        ({"lidar_rays": 5}, "lidar_rays"),
    ],
)
def test_bad_kwargs_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("jitgym/Follow-v0", **kwargs)


def test_render_rgb_array_draws_the_lock():
    env = gym.make("jitgym/FollowStraight-v0", render_mode="rgb_array", perception="oracle")
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    frame = env.render()
    assert frame.shape == (288, 512, 3) and frame.dtype == np.uint8
    blue = (frame[:, :, 2] > 200) & (frame[:, :, 0] < 80) & (frame[:, :, 1] > 120)
    assert blue.sum() > 20  # the locked box outline
    env.close()


def test_perception_kwargs_the_backend_does_not_take_raise_a_clear_error():
    with pytest.raises(ValueError, match=r"'jittrack' takes no perception_kwargs \['miss_rate'\]"):
        gym.make("jitgym/Follow-v0", perception_kwargs={"miss_rate": 0.0})
    with pytest.raises(ValueError, match=r"'oracle' takes no perception_kwargs \['threads'\]"):
        gym.make("jitgym/Follow-v0", perception="oracle", perception_kwargs={"threads": 1})


def test_render_rgb_array_lock_label_and_locked_id_do_not_overprint():
    """The locked track's id and its LOCK label, as ``render`` draws them, cover disjoint
    rectangles, and each is drawn where the layout puts it."""
    from jitgym.viz import ROLE_COLORS, box_label_layout, rects_overlap

    env = gym.make("jitgym/FollowStraight-v0", render_mode="rgb_array", perception="oracle")
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    frame = env.render()
    locked = env.unwrapped.sensor_data().locked
    assert locked is not None
    layout = box_label_layout(locked.box_xywh_px, frame.shape, str(locked.id), "LOCK", scale=2)
    above, below = layout["label"][1], layout["label_below"][1]
    assert not rects_overlap(above, below)
    colour = np.all(frame == np.array(ROLE_COLORS["locked"], np.uint8), axis=2)
    for x0, y0, x1, y1 in (above, below):
        assert colour[max(y0, 0) : y1, max(x0, 0) : x1].any()  # text of the locked colour
    env.close()


def test_eval_callback_records_success(tmp_path):
    """``info["is_success"]`` is what SB3's EvalCallback reads: its evaluations.npz gets the
    episodes' successes, equal to the env's ``info["success"]``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.monitor import Monitor

    def make():
        return Monitor(
            gym.make(
                "jitgym/Follow-v0", scenario="straight", perception="oracle", max_episode_steps=8
            )
        )

    model = PPO("MlpPolicy", make(), n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    callback = EvalCallback(
        make(), n_eval_episodes=2, eval_freq=16, log_path=str(tmp_path), verbose=0
    )
    model.learn(total_timesteps=16, callback=callback)
    data = np.load(tmp_path / "evaluations.npz")
    assert "successes" in data.files and data["successes"].shape == (1, 2)
    assert data["successes"].dtype == bool or set(np.unique(data["successes"])) <= {0, 1}
