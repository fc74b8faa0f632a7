"""The batched vector env: parity with the single env, Gymnasium's vector-env contract, the
analytic ray caster against PyBullet."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import jitgym  # noqa: F401
from jitgym.envs.vector import FollowVectorEnv
from jitgym.sim.scenarios import scenario_names


def _run(venv, actions, seed):
    obs, info = venv.reset(seed=seed)
    out = {"obs": [obs], "rew": [], "term": [], "trunc": [], "success": [], "reset_seed": []}
    for a in actions:
        obs, rew, term, trunc, info = venv.step(a)
        out["obs"].append(obs)
        out["rew"].append(rew)
        out["term"].append(term)
        out["trunc"].append(trunc)
        out["success"].append(info["success"] & info["_success"])
        out["reset_seed"].append(info.get("_scenario_seed", np.zeros(len(a), bool)))
    return {k: np.array(v) for k, v in out.items()}


def _batched_and_single(env_id: str, n: int, **kwargs):
    """The batched env and Gymnasium's SyncVectorEnv of n single envs with the batched env's
    (analytic) ray caster, made with the same kwargs."""
    batched = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    single = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="sync", ray_caster="analytic", **kwargs
    )
    return batched, single


@pytest.mark.parametrize("scenario", scenario_names())
def test_batched_matches_single_env_episodes(scenario):
    """Episodes 1 and 2 of each of two envs (time limit 9 steps, so the next-step autoreset and a
    second episode are inside the horizon): the batched env against Gymnasium's SyncVectorEnv
    of single envs with the same (analytic) ray caster."""
    n, horizon, limit = 2, 20, 9
    kwargs = {"scenario": scenario, "perception": "oracle", "max_episode_steps": limit}
    actions = np.random.default_rng(7).uniform(-1, 1, (horizon, n, 4)).astype(np.float32)
    batched, single = _batched_and_single("jitgym/Follow-v0", n, **kwargs)
    assert isinstance(batched.unwrapped, FollowVectorEnv)
    got, want = _run(batched, actions, 11), _run(single, actions, 11)
    batched.close()
    single.close()
    np.testing.assert_array_equal(got["term"], want["term"])
    np.testing.assert_array_equal(got["trunc"], want["trunc"])
    np.testing.assert_array_equal(got["success"], want["success"])
    np.testing.assert_array_equal(got["reset_seed"], want["reset_seed"])
    assert want["reset_seed"].any()  # an autoreset happened inside the horizon
    np.testing.assert_allclose(got["obs"], want["obs"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got["rew"], want["rew"], rtol=0, atol=1e-5)


@pytest.mark.parametrize("perception", ["jittrack-pem", "motr-baseline-pem"])
def test_batched_matches_single_env_with_perception_error_model(perception):
    """The perception-error backends in the batched env: the same tracks (drawn from each env's
    own generator), hence the same episodes, as in single envs."""
    n, horizon, limit = 2, 40, 25
    kwargs = {"scenario": "occlusion", "perception": perception, "max_episode_steps": limit}
    actions = np.random.default_rng(7).uniform(-1, 1, (horizon, n, 4)).astype(np.float32)
    batched, single = _batched_and_single("jitgym/Follow-v0", n, **kwargs)
    got, want = _run(batched, actions, 11), _run(single, actions, 11)
    batched.close()
    single.close()
    for key in ("term", "trunc", "success", "obs", "rew"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


@pytest.mark.parametrize(
    "perception, ranges",
    [
        (
            "oracle",
            {
                "mass_scale": (0.7, 1.4),
                "drag_scale": (0.5, 2.0),
                "motor_constant_scale": (0.9, 1.3),
                "jitter_scale": (0.5, 3.0),
            },
        ),
        ("jittrack-pem", {"mass_scale": (0.8, 1.2), "perception_strength": (0.2, 3.0)}),
    ],
)
def test_batched_matches_single_env_with_domain_randomization(perception, ranges):
    """Per-episode airframes (one constants row per env), jitter and perception-error
    strength: the batched env against single envs, over two episodes of each env."""
    n, horizon, limit = 2, 20, 9
    kwargs = {
        "scenario": "occlusion",
        "perception": perception,
        "max_episode_steps": limit,
        "domain_randomization": ranges,
    }
    actions = np.random.default_rng(7).uniform(-1, 1, (horizon, n, 4)).astype(np.float32)
    batched, single = _batched_and_single("jitgym/Follow-v1", n, **kwargs)
    got, want = _run(batched, actions, 11), _run(single, actions, 11)
    from jitgym.sim import batched as B

    params = batched.unwrapped._params
    masses = [e.sim.config.quadrotor.mass_kg for e in batched.unwrapped.envs]
    np.testing.assert_array_equal(params[:, B.P_MASS], masses)  # each env its own airframe
    assert masses[0] != masses[1] and masses[0] != 1.5
    batched.close()
    single.close()
    for key in ("term", "trunc", "success", "reset_seed"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert want["reset_seed"].any()  # the second episodes drew their own domains
    np.testing.assert_allclose(got["obs"], want["obs"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got["rew"], want["rew"], rtol=0, atol=1e-5)


def test_batched_matches_single_env_with_sensor_faults():
    """Lost camera frames (the backend not stepped), lost LiDAR scans and a perception latency
    with a perception-error model: the batched env against single envs, two episodes each
    (19 steps: the second episodes end at the last one)."""
    n, horizon, limit = 2, 19, 9
    kwargs = {
        "scenario": "occlusion",
        "perception": "jittrack-pem",
        "max_episode_steps": limit,
        "camera_drop_prob": 0.3,
        "lidar_drop_prob": 0.3,
        "perception_latency_steps": 2,
    }
    actions = np.random.default_rng(7).uniform(-1, 1, (horizon, n, 4)).astype(np.float32)
    batched, single = _batched_and_single("jitgym/Follow-v1", n, **kwargs)
    got, want = _run(batched, actions, 11), _run(single, actions, 11)
    faults = [e.sensor_faults for e in batched.unwrapped.envs]
    assert all(f.camera_drops > 0 and f.lidar_drops > 0 for f in faults)  # in the 2nd episodes
    batched.close()
    single.close()
    for key in ("term", "trunc", "success", "reset_seed", "obs", "rew"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert want["reset_seed"].any()  # the second episodes drew their own faults


def test_batched_env_truncates_at_episode_s_as_the_single_env():
    """No max_episode_steps: both end their episodes at episode_s (4 steps here)."""
    n = 2
    kwargs = {"scenario": "straight", "perception": "oracle", "episode_s": 0.4}
    actions = np.zeros((9, n, 4), dtype=np.float32)
    batched, single = _batched_and_single("jitgym/Follow-v1", n, **kwargs)
    got, want = _run(batched, actions, 3), _run(single, actions, 3)
    batched.close()
    single.close()
    np.testing.assert_array_equal(got["trunc"], want["trunc"])
    # 4 steps, the next-step autoreset, 4 steps
    assert got["trunc"][:, 0].tolist() == [False] * 3 + [True] + [False] * 4 + [True]
    np.testing.assert_allclose(got["obs"], want["obs"], rtol=0, atol=1e-5)


@pytest.mark.parametrize("perception", ["jittrack", "motr-baseline"])
def test_batched_matches_single_env_with_camera_tracker(perception):
    """The camera backends in the batched env: each env renders its frame in its own client
    and steps its own tracker, one call per env per step; episodes 1 and 2 of each of two envs
    (time limit 12 steps) equal single envs' with the analytic caster."""
    n, horizon, limit = 2, 25, 12
    kwargs = {"scenario": "occlusion", "perception": perception, "max_episode_steps": limit}
    actions = np.random.default_rng(7).uniform(-0.5, 0.5, (horizon, n, 4)).astype(np.float32)
    batched, single = _batched_and_single("jitgym/Follow-v1", n, **kwargs)
    got, want = _run(batched, actions, 11), _run(single, actions, 11)
    tracked = [len(e.sensor_data().tracks) for e in batched.unwrapped.envs]
    batched.close()
    single.close()
    for key in ("term", "trunc", "success", "reset_seed"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert want["reset_seed"].any()  # an autoreset happened inside the horizon
    np.testing.assert_allclose(got["obs"], want["obs"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got["rew"], want["rew"], rtol=0, atol=1e-5)
    box_visible = batched.unwrapped.observation_layout["box_visible"]
    assert got["obs"][..., box_visible].any()  # the trackers locked on someone
    assert sum(tracked) > 0


def test_batched_env_batch_encode_tracks_as_the_single_env():
    """batch_encode=True: the N frames encoded in one call of the ONNX graph with a dynamic
    frame axis, whose floats round differently from the one-image graph's (about 1e-6 in the
    encoder's outputs); over the 25 steps the episodes agree with single envs' to 1e-5 and
    end at the same steps (a tracker decision at a threshold could flip over longer
    horizons). Parity with the default per-env calls is the test above."""
    n, horizon, limit = 2, 25, 12
    kwargs = {"scenario": "occlusion", "perception": "jittrack", "max_episode_steps": limit}
    actions = np.random.default_rng(7).uniform(-0.5, 0.5, (horizon, n, 4)).astype(np.float32)
    batched = gym.make_vec(
        "jitgym/Follow-v1",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        batch_encode=True,
        **kwargs,
    )
    single = gym.make_vec(
        "jitgym/Follow-v1", num_envs=n, vectorization_mode="sync", ray_caster="analytic", **kwargs
    )
    assert batched.unwrapped.batch_encode
    got, want = _run(batched, actions, 11), _run(single, actions, 11)
    batched.close()
    single.close()
    for key in ("term", "trunc", "success", "reset_seed"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    np.testing.assert_allclose(got["obs"], want["obs"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(got["rew"], want["rew"], rtol=0, atol=1e-5)
    box_visible = batched.unwrapped.observation_layout["box_visible"]
    assert got["obs"][..., box_visible].mean() > 0.5  # it tracks


def test_update_batch_equals_per_tracker_updates_on_torch():
    """update_batch on the torch module: the trackers' tracks as their own update calls give
    them, to float rounding (the batched convolutions may round differently)."""
    from jitgym.tracking.model.runtime import update_batch
    from jitgym.tracking.shipped import load_tracker

    env = FollowVectorEnv(2, scenario="occlusion", perception="oracle")
    env.reset(seed=3)
    frames = []
    for e in env.envs:
        pose = e.camera.pose(e.sim.drone.position, e.sim.drone.rotation)
        frames.append(FollowVectorEnv._render_frame(env, e, pose)[0].rgb)
    env.close()
    one = [load_tracker("jittrack", threads=None, backend="torch") for _ in frames]
    many = [load_tracker("jittrack", threads=None, backend="torch") for _ in frames]
    for _ in range(3):
        want = [t.update(f) for t, f in zip(one, frames, strict=True)]
        got = update_batch(many, frames)
        for a, b in zip(got, want, strict=True):
            assert [t.id for t in a] == [t.id for t in b]
            for ta, tb in zip(a, b, strict=True):
                np.testing.assert_allclose(ta.box_xywh_px, tb.box_xywh_px, rtol=0, atol=1e-3)
                assert abs(ta.score - tb.score) < 1e-4
    assert any(want)  # people were tracked
    with pytest.raises(ValueError, match="2 trackers for 1 frames"):
        update_batch(many, frames[:1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"perception": "oracle", "batch_encode": True}, "batch_encode=True.*perception='oracle'"),
        ({"perception": "jittrack", "batch_encode": 1}, "batch_encode must be a bool"),
    ],
)
def test_batched_env_refuses_bad_batch_encode(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        FollowVectorEnv(2, scenario="straight", **kwargs)


@pytest.mark.parametrize("perception", ["nonexistent", "jittrack-sim", 3])
def test_batched_env_refuses_other_perception(perception):
    with pytest.raises(ValueError, match="image-free perception backends.*camera backends"):
        FollowVectorEnv(2, scenario="straight", perception=perception)


def test_vector_env_contract():
    """Spaces, dtypes, the info masks, seeding determinism and the next-step autoreset."""
    n = 3
    venv = gym.make_vec(
        "jitgym/Follow-v0", num_envs=n, scenario="straight", perception="oracle",
        max_episode_steps=2,
    )  # fmt: skip
    env = venv.unwrapped
    assert isinstance(env, gym.vector.VectorEnv) and env.num_envs == n
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert env.observation_space.shape == (n, *env.single_observation_space.shape)
    assert env.action_space.shape == (n, 4)
    obs, info = venv.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["_scenario_seed"].all() and info["scenario_seed"].shape == (n,)
    obs2, info2 = venv.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_array_equal(info["scenario_seed"], info2["scenario_seed"])
    assert len(set(info["scenario_seed"].tolist())) == n  # per-env seeds
    a = env.action_space.sample()
    o, r, te, tr, inf = venv.step(a)
    assert o.shape == (n, 45) and r.shape == (n,) and te.dtype == bool and tr.dtype == bool
    assert env.observation_space.contains(o)
    assert inf["_distance_m"].all() and inf["distance_m"].dtype == np.float64
    assert inf["reward_terms"]["_track"].all()
    o, r, te, tr, inf = venv.step(a)
    assert tr.all()  # the time limit
    o, r, te, tr, inf = venv.step(a)  # the next step resets
    assert not te.any() and not tr.any() and (r == 0).all()
    assert inf["_scenario_seed"].all() and "termination_reason" not in inf  # reset infos
    venv.close()


def test_analytic_caster_matches_bullet():
    """LiDAR-like rays from a drone in each scenario: the same body as rayTestBatch but for
    grazing rays (Bullet's tolerance), the same range to Bullet's precision."""
    from jitgym.sensors.raycast import RayScene

    rng = np.random.default_rng(0)
    for scenario in scenario_names():
        env = gym.make("jitgym/Follow-v0", scenario=scenario, perception="oracle").unwrapped
        env.reset(seed=1)
        sim = env.sim
        scene = RayScene()
        scene.build(sim.world, sim.scenario.obstacles)
        scene.update(sim.people)
        origin = sim.drone.position
        d = rng.normal(size=(4000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        to = origin + 40.0 * d
        # Also rays at every person's sample points (the oracle's visibility rays).
        pts = np.vstack([p.sample_points() for p in sim.people])
        to = np.vstack([to, origin + (pts - origin) * 1.05])
        ref = sim.client.rayTestBatch([origin.tolist()] * len(to), to.tolist(), numThreads=1)
        ids_b = np.array([r[0] for r in ref])
        frac_b = np.array([r[2] for r in ref])
        ids_a, frac_a = scene.cast(origin, to - origin)
        same = ids_a == ids_b
        assert same.mean() >= 0.999, scenario
        length = np.linalg.norm(to - origin, axis=1)
        err = np.abs(frac_a - frac_b)[same] * length[same]
        # Bullet casts against convex shapes iteratively: mm-level, up to ~2 cm on far hits.
        assert np.median(err) < 1e-6 and np.max(err) < 0.03, scenario
        env.close()


def test_sb3_vecenv_contract_matches_dummy_vec_env():
    """The SB3 adapter against DummyVecEnv of single envs (same seeds, analytic caster): the
    same observations, rewards, dones, terminal observations and TimeLimit flags."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from jitgym.envs.sb3_vec import FollowSB3VecEnv

    n, limit = 2, 4
    kwargs = {"scenario": "straight", "perception": "oracle"}
    ours = FollowSB3VecEnv(n, max_episode_steps=limit, **kwargs)

    def make(rank):
        return lambda: gym.make(
            "jitgym/Follow-v0", max_episode_steps=limit, ray_caster="analytic", **kwargs
        )

    ref = DummyVecEnv([make(i) for i in range(n)])
    assert ours.num_envs == n and ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    ours.seed(5)
    ref.seed(5)
    np.testing.assert_allclose(ours.reset(), ref.reset(), atol=1e-5)
    acts = np.random.default_rng(1).uniform(-1, 1, (2 * limit + 1, n, 4)).astype(np.float32)
    seen_done = False
    for a in acts:
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        assert o1.shape == (n, 45) and r1.dtype == np.float32 and d1.dtype == bool
        assert isinstance(i1, list) and len(i1) == n
        np.testing.assert_allclose(o1, o2, atol=1e-5)
        np.testing.assert_allclose(r1, r2, atol=1e-5)
        np.testing.assert_array_equal(d1, d2)
        for k in np.nonzero(d1)[0]:
            seen_done = True
            np.testing.assert_allclose(
                i1[k]["terminal_observation"], i2[k]["terminal_observation"], atol=1e-5
            )
            assert i1[k]["TimeLimit.truncated"] == i2[k]["TimeLimit.truncated"]
            assert i1[k]["success"] == i2[k]["success"]
    assert seen_done
    assert ours.get_attr("config")[0].scenario == "straight"
    assert ours.env_is_wrapped(object) == [False, False]
    ours.close()
    ref.close()


def test_train_rl_batched_tiny_budget(tmp_path):
    """train_rl.py --vec-env batched --n-envs 4 trains (a tiny budget) and saves a policy."""
    import importlib.util
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("train_rl", root / "train_rl.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_rl"] = mod
    spec.loader.exec_module(mod)
    args = mod.Args(
        scenario="straight", total_timesteps=64, n_envs=4, vec_env="batched", n_steps=16,
        batch_size=32, eval_freq=10_000_000, checkpoint_freq=10_000_000,
        out=str(tmp_path / "run"), progress_bar=False,
    )  # fmt: skip
    folder, model = mod.main(args)
    assert model.num_timesteps >= 64
    assert (folder / "policy.pt").exists() and (folder / "policy.json").exists()
