"""The follow benchmark's episodes through the batched vector env (``--vec-env batched``).

Episodes of one (policy, scenario, perception, time limit, env setting) group fly in the slots
of one :class:`~jitgym.envs.vector.FollowVectorEnv`: slot ``i`` starts the next seed of the
group with ``reset(seed=…, options={"reset_mask": …})`` as soon as its episode ends, so
episode ``k`` is ``reset(seed=k)`` of a single env with the analytic ray caster, whatever slot
flies it (a single env's episode depends on its seed only, and the batched env's episode ``k``
is the single env's to 1e-5 with the same terminations). Each slot has its own policy object; the
planner reads its slot's sensor accessor (``venv.sensor_data(i)``, the slot env's
``sensor_data()``).

The episodes' ground truth is read from the vector env's ``info`` arrays as the single env's
benchmark reads it from ``info``; :mod:`jitgym.bench.follow` turns them into its rows.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from jitgym.envs.vector import IMAGE_FREE_PERCEPTION

BATCHED_PERCEPTIONS = frozenset(IMAGE_FREE_PERCEPTION)
"""Perception backends the batched env runs (the others fly single envs)."""


def _slot_info(infos: dict, i: int) -> dict[str, Any]:
    """Env ``i``'s ``info`` from the vector env's arrays (nested dicts left out)."""
    out = {}
    for key, value in infos.items():
        if key.startswith("_") or isinstance(value, dict):
            continue
        if not infos.get("_" + key, np.ones(i + 1, bool))[i]:
            continue
        v = value[i]
        out[key] = v.item() if isinstance(v, np.generic) else v
    return out


def run_batched_episodes(
    specs: Sequence[Any],
    make_kwargs: Callable[[Any], dict[str, Any]],
    num_envs: int = 16,
    on_done: Callable[[], None] | None = None,
) -> Iterator[tuple[Any, dict[str, Any], str, dict[str, Any]]]:
    """Fly ``specs`` (:class:`~jitgym.bench.follow.EpisodeSpec`; grouped here by policy,
    scenario, perception, time limit and env setting) in batched envs of up to ``num_envs``
    slots.

    ``make_kwargs(spec)``: the ``gymnasium.make_vec`` keywords of a spec's env. Yields per
    episode (spec, last step's info, termination reason, measured fields) in completion order.
    """
    groups: dict[tuple, list[Any]] = {}
    for spec in specs:
        key = (
            spec.policy,
            spec.scenario,
            spec.perception,
            spec.max_episode_steps,
            getattr(spec, "env_setting", None),
        )
        groups.setdefault(key, []).append(spec)
    for group in groups.values():
        yield from _fly_group(group, make_kwargs(group[0]), num_envs, on_done)


def _fly_group(
    group: list[Any],
    kwargs: dict[str, Any],
    num_envs: int,
    on_done: Callable[[], None] | None,
) -> Iterator[tuple[Any, dict[str, Any], str, dict[str, Any]]]:
    """The episodes of one group in one batched env (see :func:`run_batched_episodes`)."""
    import gymnasium as gym

    import jitgym  # noqa: F401  (registers the ids)
    from jitgym.envs.registration import LATEST_ID
    from jitgym.policies import load_policy

    n = max(1, min(num_envs, len(group)))
    venv = gym.make_vec(
        LATEST_ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs
    )
    u = venv.unwrapped
    try:
        d_star = u.config.follow_distance_m
        trust = bool(getattr(group[0], "trust_files", False))
        policies = [load_policy(group[0].policy, u.envs[i], trust=trust) for i in range(n)]
        queue = list(group)
        slot_spec: list[Any] = [None] * n
        acc: list[dict[str, Any]] = [{} for _ in range(n)]

        def start(slots: list[int], obs: np.ndarray | None) -> np.ndarray:
            """Reset ``slots`` with the next seeds (every slot when ``obs`` is None)."""
            seeds: list[int | None] = [None] * n
            mask = np.zeros(n, dtype=bool)
            for i in slots:
                spec = queue.pop(0)
                slot_spec[i] = spec
                seeds[i] = int(spec.seed)
                mask[i] = True
            if obs is None:
                obs, _ = venv.reset(seed=seeds)
            else:
                obs, _ = venv.reset(seed=seeds, options={"reset_mask": mask})
            for i in slots:
                policies[i].reset()
                acc[i] = {"reward": 0.0, "dist": 0.0, "view": 0, "locked": 0, "steps": 0}
                acc[i]["predict_ms"] = []
                acc[i]["t0"] = time.perf_counter()
            return obs

        obs = start(list(range(n)), None)
        shape = u.single_action_space.shape
        while any(s is not None for s in slot_spec):
            actions = np.zeros((n, *shape), dtype=np.float32)
            for i in range(n):
                if slot_spec[i] is None:
                    continue  # no seed left for this slot: it idles (autoresets, unread)
                t0 = time.perf_counter()
                actions[i] = policies[i].predict(obs[i].copy())
                acc[i]["predict_ms"].append((time.perf_counter() - t0) * 1e3)
            obs, rewards, terms, truncs, infos = venv.step(actions)
            finished = []
            for i in range(n):
                spec = slot_spec[i]
                if spec is None:
                    continue
                a = acc[i]
                a["reward"] += float(rewards[i])
                a["dist"] += abs(float(infos["distance_m"][i]) - d_star)
                a["view"] += int(bool(infos["target_in_view"][i]))
                a["locked"] += int(bool(infos["locked_is_target"][i]))
                a["steps"] += 1
                if not (terms[i] or truncs[i]):
                    continue
                info = _slot_info(infos, i)
                reason = info.get("termination_reason") or ("time_limit" if truncs[i] else "")
                steps = max(a["steps"], 1)
                measured = {
                    "mean_distance_error_m": a["dist"] / steps,
                    "fraction_in_view": a["view"] / steps,
                    "fraction_locked_on_target": a["locked"] / steps,
                    "total_reward": a["reward"],
                    "length": a["steps"],
                    "policy_ms_median": float(np.median(a["predict_ms"])),
                    "wall_s": time.perf_counter() - a["t0"],
                }
                yield spec, info, reason, measured
                if on_done is not None:
                    on_done()
                slot_spec[i] = None
                finished.append(i)
            if finished and queue:
                obs = start(finished[: len(queue)], obs)
    finally:
        venv.close()
