"""A stable-baselines3 ``VecEnv`` over the batched :class:`~jitgym.envs.vector.FollowVectorEnv`.

SB3 resets an env in the step that ends its episode (the returned observation is the new
episode's first, ``infos[i]["terminal_observation"]`` the last one, ``"TimeLimit.truncated"``
set when the time limit ended it); the batched env resets on the next step, so this adapter
resets the finished envs at once through ``reset(options={"reset_mask": ...})``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from jitgym.envs.vector import FollowVectorEnv


def _split_infos(infos: dict, n: int) -> list[dict]:
    """Gymnasium's vector info (arrays with ``_key`` masks) as SB3's list of dicts."""
    out: list[dict] = [{} for _ in range(n)]
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key)
        if isinstance(value, dict):
            parts = _split_infos(value, n)
            for i in range(n):
                if mask is None or mask[i]:
                    out[i][key] = parts[i]
            continue
        vals = value.tolist() if isinstance(value, np.ndarray) else value
        for i in range(n):
            if mask is None or mask[i]:
                out[i][key] = vals[i]
    return out


class FollowSB3VecEnv(VecEnv):
    """``FollowSB3VecEnv(num_envs, **env_kwargs)`` or ``FollowSB3VecEnv(venv=FollowVectorEnv)``."""

    def __init__(self, num_envs: int = 1, venv: FollowVectorEnv | None = None, **kwargs) -> None:
        self.venv = venv if venv is not None else FollowVectorEnv(num_envs=num_envs, **kwargs)
        v = self.venv
        super().__init__(v.num_envs, v.single_observation_space, v.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self):
        seeds = self._seeds
        seed = None if all(s is None for s in seeds) else [s for s in seeds]
        obs, infos = self.venv.reset(seed=seed)
        self.reset_infos = _split_infos(infos, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, rew, term, trunc, infos = self.venv.step(self._actions)
        done = term | trunc
        info_list = _split_infos(infos, self.num_envs)
        if done.any():
            idx = np.nonzero(done)[0]
            for i in idx:
                info_list[i]["terminal_observation"] = obs[i].copy()
                info_list[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            new_obs, reset_infos = self.venv.reset(options={"reset_mask": done})
            obs = obs.copy()
            obs[idx] = new_obs[idx]
            split = _split_infos(reset_infos, self.num_envs)
            for i in idx:
                self.reset_infos[i] = split[i]
        return obs, rew.astype(np.float32), done, info_list

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for i in self._get_indices(indices):
            setattr(self.venv.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        return [
            getattr(self.venv.envs[i], method_name)(*method_args, **method_kwargs)
            for i in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return [None for _ in range(self.num_envs)]
