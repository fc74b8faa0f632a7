"""`jitgym benchmark follow`: follow policies over seeds, scenarios and perception backends.

Every (policy, scenario, perception) combination flies the same episodes: episode ``k`` is
``env.reset(seed=k)`` for ``k = seed_start … seed_start + episodes - 1``, in a fresh env made by
``gymnasium.make("jitgym:jitgym/Follow-v0", scenario=…, perception=…)`` inside a worker process
(``concurrent.futures.ProcessPoolExecutor``, spawned, so each worker imports the package). An
episode therefore depends on its seed only, not on the worker or the order, and the same seeds
give the same table with any number of workers, or with ``backend="ray"`` (each episode a Ray
task, :mod:`jitgym.scaling`).

Named env settings (``env_settings``: dicts of :class:`~jitgym.envs.config.FollowConfig`
fields, such as the sensor faults ``camera_drop_prob``, ``lidar_drop_prob``,
``perception_latency_steps``) are one more axis: every combination flies each setting on the
same seeds, and each row names its setting (``env_setting``: ``none`` for the env's defaults,
else ``field=value`` pairs, :func:`env_setting_name`).

Per episode (:class:`EpisodeResult`): success (the env's ``info["success"]`` at the last step),
termination reason, collision, mislead, lost, identity switches on the target, mean
``|d − d*|``, fraction of steps with the target in view and with the lock on it, accumulated
reward and length. Per
combination (:class:`SummaryRow`): the success rate with a 95 % Wilson interval and the means
of the rest. :func:`write_outputs` writes ``episodes.csv``, ``summary.csv`` and
``success_rates.png``; :func:`write_videos` re-flies one representative episode per policy with
the onboard render (:func:`run_episode_with_video`).
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from jitgym.envs.registration import LATEST_ID, LATEST_VERSION
from jitgym.scaling import check_backend, run_tasks, single_threaded_children

ENV_ID = f"jitgym:{LATEST_ID}"
"""The id the benchmark flies: the latest version (success includes the distance band)."""
WILSON_Z_95 = 1.959963984540054  # two-sided 95 % normal quantile
NO_ENV_SETTING = "none"
"""The ``env_setting`` of episodes flown with the env's defaults (no extra env keywords)."""
RESERVED_ENV_KWARGS = {
    "scenario": "--scenarios",
    "perception": "--perception",
    "ray_caster": "--vec-env",
    "render_mode": "the videos' rendering",
    "follow_band_m": "--env-version",
    "follow_band_fraction": "--env-version",
}
"""FollowConfig fields the benchmark sets itself (an env setting may not), and what sets them."""


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to run (picklable: it is sent to a worker)."""

    policy: str
    scenario: str
    perception: str
    seed: int
    """``env.reset(seed=seed)``."""
    max_episode_steps: int | None = None
    """Step limit passed to ``gymnasium.make``; it can only end episodes sooner than the env's
    ``episode_s`` (None: ``episode_s``, 50 s = 500 steps at 10 Hz)."""
    tracker_rule: str = "shipped"
    """The trained trackers' run time (:data:`~jitgym.tracking.shipped.TRACKER_RULES`)."""
    ray_caster: str = "bullet"
    """The env's ``ray_caster`` (the batched env casts analytically)."""
    trust_files: bool = False
    """Let :func:`~jitgym.policies.load_policy` load policy files that unpickle."""
    env_version: int = LATEST_VERSION
    """The env's version (its success rule, :func:`~jitgym.envs.registration.version_kwargs`)."""
    env_setting: str = NO_ENV_SETTING
    """The name of ``extra_kwargs`` (:func:`env_setting_name`)."""
    extra_kwargs: tuple[tuple[str, Any], ...] = ()
    """More ``gymnasium.make`` keywords (FollowConfig fields, e.g. sensor faults), sorted."""


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one episode (ground truth from ``info``; the policy never sees it)."""

    policy: str
    scenario: str
    perception: str
    seed: int
    success: bool
    """``info["success"]`` at the last step: followed to the time limit with no collision,
    never lost > 5 s, never locked on another person > 2 s."""
    termination_reason: str
    """``collision``, ``lost``, ``mislead``, or ``time_limit`` (truncated)."""
    collision: bool
    collision_kind: str
    """What was hit (``obstacle``, ``target``, ``ground``, …; empty when nothing)."""
    mislead: bool
    """Terminated as ``mislead``, or locked on another person at the last step."""
    lost: bool
    """Terminated as ``lost`` (target out of view for more than 5 s)."""
    id_switches: int
    """``info["target_id_switches"]`` at the end."""
    mean_distance_error_m: float
    """Mean over steps of ``|d − d*|`` (horizontal distance to the target minus the follow
    distance), m."""
    fraction_in_view: float
    """Fraction of steps with ``info["target_in_view"]``."""
    fraction_locked_on_target: float
    """Fraction of steps with the lock on the target (``info["locked_is_target"]``). Success
    needs the target in view, not locked: a policy that keeps looking where a lost target
    walks can succeed without ever locking it again; this column shows it."""
    total_reward: float
    length: int
    """Steps flown."""
    policy_ms_median: float
    """Median wall-clock time of ``policy.predict`` per step, ms."""
    wall_s: float
    """Wall-clock time of the episode, s."""
    env_setting: str = NO_ENV_SETTING
    """The env setting flown (:func:`env_setting_name`: ``none``, or ``field=value`` pairs such
    as ``camera_drop_prob=0.2``)."""


@dataclass(frozen=True)
class SummaryRow:
    """Aggregate of one (policy, scenario, perception) combination."""

    policy: str
    scenario: str
    perception: str
    episodes: int
    successes: int
    success_rate: float
    success_ci_low: float
    """95 % Wilson interval, lower bound."""
    success_ci_high: float
    mislead_rate: float
    lost_rate: float
    collisions: int
    mean_id_switches: float
    mean_distance_error_m: float
    percent_in_view: float
    percent_locked_on_target: float
    mean_reward: float
    mean_length: float
    env_setting: str = NO_ENV_SETTING
    """The env setting flown (:func:`env_setting_name`)."""


@dataclass(frozen=True)
class BenchmarkResult:
    episodes: list[EpisodeResult]
    """Sorted by policy, scenario, perception, env setting, seed."""
    summary: list[SummaryRow]
    wall_s: float
    env_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Env setting name → its extra ``gymnasium.make`` keywords (``none`` → ``{}``)."""


def wilson_interval(successes: int, n: int, z: float = WILSON_Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n``.

    ``(p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)``; (0, 1) when ``n`` is 0.
    """
    if not (isinstance(successes, (int, np.integer)) and isinstance(n, (int, np.integer))):
        raise ValueError(f"successes and n must be ints, got {successes!r}, {n!r}")
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, (centre - half) / denominator), min(1.0, (centre + half) / denominator)


def env_setting_name(kwargs: Mapping[str, Any]) -> str:
    """The name of an env setting: ``none`` for no keywords, else ``field=value`` pairs in
    field-name order, joined by ``;`` (values as compact JSON, strings bare):
    ``{"camera_drop_prob": 0.2}`` → ``camera_drop_prob=0.2``."""
    if not kwargs:
        return NO_ENV_SETTING
    parts = []
    for key in sorted(kwargs):
        value = kwargs[key]
        text = value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
        parts.append(f"{key}={text}")
    return ";".join(parts)


def check_env_settings(
    env_settings: Sequence[Mapping[str, Any]] | None,
    scenarios: Sequence[str],
    perceptions: Sequence[str],
    tracker_rule: str = "shipped",
    env_version: int = LATEST_VERSION,
) -> dict[str, dict[str, Any]]:
    """Name → keywords of the env settings to fly (``None``: the defaults only, ``none``).

    Each setting is a dict of :class:`~jitgym.envs.config.FollowConfig` fields; every one is
    checked up front against every (scenario, perception) (unknown names, types and ranges
    raise naming the field); fields the benchmark sets itself (:data:`RESERVED_ENV_KWARGS`)
    and two settings of the same name are refused."""
    from jitgym.envs.config import ConfigTypeError, FollowConfig
    from jitgym.envs.registration import version_kwargs

    if env_settings is None:
        return {NO_ENV_SETTING: {}}
    if isinstance(env_settings, (Mapping, str)) or not isinstance(env_settings, Sequence):
        raise ConfigTypeError(
            "env_settings must be a list of dicts of FollowConfig fields, got "
            f"{env_settings!r} ({type(env_settings).__name__})"
        )
    if not env_settings:
        raise ValueError("env_settings must hold at least one setting ({} for the defaults)")
    out: dict[str, dict[str, Any]] = {}
    for k, setting in enumerate(env_settings):
        if not isinstance(setting, Mapping):
            raise ConfigTypeError(
                f"env_settings[{k}] must be a dict of FollowConfig fields, got {setting!r} "
                f"({type(setting).__name__})"
            )
        keys = [key for key in setting if not isinstance(key, str)]
        if keys:
            raise ConfigTypeError(f"env_settings[{k}] keys must be field names, got {keys!r}")
        taken = sorted(set(setting) & set(RESERVED_ENV_KWARGS))
        if taken:
            raise ValueError(
                f"env_settings[{k}] sets {taken}, which the benchmark sets itself (with "
                f"{', '.join(RESERVED_ENV_KWARGS[t] for t in taken)})"
            )
        if "perception_kwargs" in setting and tracker_rule != "shipped":
            raise ValueError(
                f"env_settings[{k}] sets perception_kwargs, which tracker_rule "
                f"{tracker_rule!r} sets too: give the rule in one place"
            )
        setting = dict(setting)
        for scenario in scenarios:
            for perception in perceptions:
                FollowConfig.from_kwargs(
                    scenario=scenario,
                    perception=perception,
                    **version_kwargs(env_version),
                    **setting,
                )
        name = env_setting_name(setting)
        if name in out:
            raise ValueError(f"env_settings holds the setting {name!r} twice")
        out[name] = setting
    return out


def env_kwargs(
    scenario: str,
    perception: str,
    max_episode_steps: int | None = None,
    tracker_rule: str = "shipped",
    ray_caster: str = "bullet",
    env_version: int = LATEST_VERSION,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``gymnasium.make`` keywords of one benchmark env (of :data:`ENV_ID`, made to behave as
    version ``env_version``); a trained tracker's run time other than its file's
    (``tracker_rule``) goes through ``perception_kwargs``; ``extra``: an env setting's
    FollowConfig fields (:func:`check_env_settings`)."""
    from jitgym.envs.registration import version_kwargs

    kwargs: dict[str, Any] = {"scenario": scenario, "perception": perception}
    if env_version != LATEST_VERSION:
        kwargs.update(version_kwargs(env_version))
    if ray_caster != "bullet":
        kwargs["ray_caster"] = ray_caster
    if tracker_rule != "shipped" and perception != "oracle":
        kwargs["perception_kwargs"] = {"rule": tracker_rule}
    if extra:
        kwargs.update(extra)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    return kwargs


def make_env(*args: Any, **kwargs: Any):
    """The follow env as the benchmark's workers make it, from :func:`env_kwargs`'s arguments
    (the ``jitgym:`` prefix imports the package in a fresh process)."""
    import gymnasium as gym

    return gym.make(ENV_ID, **env_kwargs(*args, **kwargs))


def _episode_result(
    policy: str,
    scenario: str,
    perception: str,
    seed: int,
    info: dict[str, Any],
    reason: str,
    **measured: Any,
) -> EpisodeResult:
    """An :class:`EpisodeResult` from the last step's ``info`` and the termination ``reason``;
    ``measured`` holds the fields averaged or timed over the episode."""
    collision_kind = info.get("collision") or ""
    return EpisodeResult(
        policy=policy,
        scenario=scenario,
        perception=perception,
        seed=int(seed),
        success=bool(info["success"]),
        termination_reason=reason,
        collision=bool(collision_kind),
        collision_kind=str(collision_kind),
        mislead=reason == "mislead" or info.get("locked_on") in ("distractor", "bystander"),
        lost=reason == "lost",
        id_switches=int(info["target_id_switches"]),
        **measured,
    )


def run_episode(spec: EpisodeSpec) -> EpisodeResult:
    """Fly one episode of ``spec.policy`` in a fresh env (runs in a worker process)."""
    from jitgym.policies import load_policy

    t_begin = time.perf_counter()
    env = make_env(
        spec.scenario,
        spec.perception,
        spec.max_episode_steps,
        spec.tracker_rule,
        spec.ray_caster,
        spec.env_version,
        dict(spec.extra_kwargs),
    )
    try:
        policy = load_policy(spec.policy, env, trust=spec.trust_files)
        obs, info = env.reset(seed=int(spec.seed))
        policy.reset()
        d_star = env.unwrapped.config.follow_distance_m
        total_reward = 0.0
        distance_error = 0.0
        in_view = 0
        locked_on_target = 0
        steps = 0
        predict_ms: list[float] = []
        terminated = truncated = False
        while not (terminated or truncated):
            t0 = time.perf_counter()
            action = policy.predict(obs)
            predict_ms.append((time.perf_counter() - t0) * 1e3)
            obs, reward, terminated, truncated, info = env.step(action)
            total_reward += float(reward)
            distance_error += abs(float(info["distance_m"]) - d_star)
            in_view += int(bool(info["target_in_view"]))
            locked_on_target += int(bool(info["locked_is_target"]))
            steps += 1
    finally:
        env.close()
    reason = info.get("termination_reason") or ("time_limit" if truncated else "")
    return _episode_result(
        spec.policy,
        spec.scenario,
        spec.perception,
        spec.seed,
        info,
        reason,
        mean_distance_error_m=distance_error / max(steps, 1),
        fraction_in_view=in_view / max(steps, 1),
        fraction_locked_on_target=locked_on_target / max(steps, 1),
        total_reward=total_reward,
        length=steps,
        policy_ms_median=float(np.median(predict_ms)) if predict_ms else float("nan"),
        wall_s=time.perf_counter() - t_begin,
        env_setting=spec.env_setting,
    )


def summarize(episodes: Sequence[EpisodeResult]) -> list[SummaryRow]:
    """One row per (policy, scenario, perception, env setting), in order of first appearance."""
    groups: dict[tuple[str, str, str, str], list[EpisodeResult]] = {}
    for episode in episodes:
        key = (episode.policy, episode.scenario, episode.perception, episode.env_setting)
        groups.setdefault(key, []).append(episode)
    rows = []
    for (policy, scenario, perception, env_setting), group in groups.items():
        n = len(group)
        successes = sum(e.success for e in group)
        low, high = wilson_interval(successes, n)
        rows.append(
            SummaryRow(
                policy=policy,
                scenario=scenario,
                perception=perception,
                episodes=n,
                successes=successes,
                success_rate=successes / n,
                success_ci_low=low,
                success_ci_high=high,
                mislead_rate=sum(e.mislead for e in group) / n,
                lost_rate=sum(e.lost for e in group) / n,
                collisions=sum(e.collision for e in group),
                mean_id_switches=float(np.mean([e.id_switches for e in group])),
                mean_distance_error_m=float(np.mean([e.mean_distance_error_m for e in group])),
                percent_in_view=100.0 * float(np.mean([e.fraction_in_view for e in group])),
                percent_locked_on_target=100.0
                * float(np.mean([e.fraction_locked_on_target for e in group])),
                mean_reward=float(np.mean([e.total_reward for e in group])),
                mean_length=float(np.mean([e.length for e in group])),
                env_setting=env_setting,
            )
        )
    return rows


def run_benchmark(
    policies: Sequence[str],
    scenarios: Sequence[str],
    perceptions: Sequence[str] = ("oracle",),
    episodes: int = 50,
    seed_start: int = 0,
    workers: int = 2,
    max_episode_steps: int | None = None,
    progress: bool = True,
    tracker_rule: str = "shipped",
    vec_env: str = "single",
    ray_caster: str = "bullet",
    num_envs: int = 16,
    trust_files: bool = False,
    env_version: int = LATEST_VERSION,
    backend: str = "local",
    address: str | None = None,
    env_settings: Sequence[Mapping[str, Any]] | None = None,
) -> BenchmarkResult:
    """Run every combination on seeds ``seed_start … seed_start + episodes - 1``.

    Args:
        policies: policy specs for :func:`jitgym.policies.load_policy` (shipped names,
            paths, ``module:callable``).
        scenarios: scenario names.
        perceptions: perception backend names.
        episodes: episodes per combination (>= 1).
        seed_start: first seed (>= 0).
        workers: worker processes (>= 1; 1 runs in this process).
        max_episode_steps: time limit per episode (None: the registration's).
        progress: show a tqdm bar (on stderr).
        tracker_rule: the trained trackers' run time, ``shipped`` (the file's) or ``motr``
            (MOTR's track-query rule over the same weights).
        vec_env: ``single`` (one env per episode, in the workers) or ``batched``: the
            combinations with image-free perception (the oracle and the perception-error
            models) fly in the batched vector env, ``num_envs``
            slots in this process (:mod:`jitgym.bench.follow_batched`; its episodes are the
            single env's with ``ray_caster="analytic"``), the others in single envs.
        ray_caster: the single envs' ``ray_caster`` (``bullet`` or ``analytic``).
        trust_files: let the policies load files that unpickle (a raw SB3 ``.zip``, a
            ``VecNormalize`` ``.pkl``); without it such a policy is refused up front.
        env_version: the env's version (1: success within the distance band; 0: without).
        backend: where the single-env episodes run: ``local`` (``workers`` processes here)
            or ``ray`` (one Ray task each, :mod:`jitgym.scaling`; ``workers`` is not used).
        address: the Ray cluster (``host:port``, ``ray://host:port`` or ``auto``); None: a
            new local Ray instance (or the cluster ``RAY_ADDRESS`` names).
        env_settings: dicts of FollowConfig fields (e.g. ``{"camera_drop_prob": 0.2}``), each
            flown by every combination on the same seeds, a row each (``{}``: the defaults);
            None: the defaults only. Checked up front (:func:`check_env_settings`).
    """
    from jitgym.perception.backends import backend_names
    from jitgym.policies import check_policy
    from jitgym.sim.scenarios import scenario_names
    from jitgym.tracking.shipped import TRACKER_RULES

    check_backend(backend, address)
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if not (isinstance(seed_start, int) and seed_start >= 0):
        raise ValueError(f"seed_start must be an int >= 0, got {seed_start!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if vec_env not in ("single", "batched"):
        raise ValueError(f"vec_env must be 'single' or 'batched', got {vec_env!r}")
    if ray_caster not in ("bullet", "analytic"):
        raise ValueError(f"ray_caster must be 'bullet' or 'analytic', got {ray_caster!r}")
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    from jitgym.envs.registration import version_kwargs

    version_kwargs(env_version)  # raises on a version that does not exist
    if tracker_rule not in TRACKER_RULES:
        raise ValueError(f"tracker_rule must be one of {list(TRACKER_RULES)}, got {tracker_rule!r}")
    if max_episode_steps is not None and not (
        isinstance(max_episode_steps, int) and max_episode_steps >= 1
    ):
        raise ValueError(
            f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps!r}"
        )
    if not policies:
        raise ValueError("give at least one policy (a shipped name, a path or module:callable)")
    for name in policies:
        check_policy(name, trust_files)  # one line naming what is accepted, before any episode
    for kind, names, valid in (
        ("scenario", scenarios, scenario_names()),
        ("perception", perceptions, backend_names()),
    ):
        if not names:
            raise ValueError(f"give at least one {kind}; valid: {valid}")
        for name in names:
            if name not in valid:
                raise ValueError(f"unknown {kind} {name!r}; valid: {valid}")
    settings = check_env_settings(env_settings, scenarios, perceptions, tracker_rule, env_version)
    from tqdm import tqdm

    specs = [
        EpisodeSpec(
            policy,
            scenario,
            perception,
            seed,
            max_episode_steps,
            tracker_rule,
            ray_caster,
            trust_files,
            env_version,
            setting,
            tuple(sorted(extra.items())),
        )
        for policy in policies
        for scenario in scenarios
        for perception in perceptions
        for setting, extra in settings.items()
        for seed in range(seed_start, seed_start + episodes)
    ]
    t_begin = time.perf_counter()
    results: list[EpisodeResult] = []
    bar = tqdm(total=len(specs), desc="benchmark follow", unit="ep", disable=not progress)
    try:
        if vec_env == "batched":
            from jitgym.bench.follow_batched import BATCHED_PERCEPTIONS, run_batched_episodes

            batched = [s for s in specs if s.perception in BATCHED_PERCEPTIONS]
            specs_single = [s for s in specs if s.perception not in BATCHED_PERCEPTIONS]
            for spec, info, reason, measured in run_batched_episodes(
                batched,
                lambda s: env_kwargs(
                    s.scenario,
                    s.perception,
                    s.max_episode_steps,
                    env_version=s.env_version,
                    extra=dict(s.extra_kwargs),
                ),
                num_envs,
                on_done=lambda: bar.update(1),
            ):
                results.append(
                    _episode_result(
                        spec.policy,
                        spec.scenario,
                        spec.perception,
                        spec.seed,
                        info,
                        reason,
                        env_setting=spec.env_setting,
                        **measured,
                    )
                )
        else:
            specs_single = specs
        if backend == "ray":
            for _, result in run_tasks(run_episode, [(s,) for s in specs_single], address=address):
                results.append(result)
                bar.update(1)
        elif workers == 1:
            for spec in specs_single:
                results.append(run_episode(spec))
                bar.update(1)
        else:
            context = multiprocessing.get_context("spawn")
            # One BLAS / OpenMP thread per spawned worker: the planner's many tiny matrix
            # calls are ≈20× slower with a thread pool fighting over 2 shared cores.
            with (
                single_threaded_children(),
                ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool,
            ):
                futures = [pool.submit(run_episode, spec) for spec in specs_single]
                for future in as_completed(futures):
                    results.append(future.result())
                    bar.update(1)
    finally:
        bar.close()

    def key(e: EpisodeSpec | EpisodeResult) -> tuple:
        return (e.policy, e.scenario, e.perception, e.env_setting, e.seed)

    order = {key(s): k for k, s in enumerate(specs)}
    results.sort(key=lambda r: order[key(r)])
    return BenchmarkResult(results, summarize(results), time.perf_counter() - t_begin, settings)


def format_table(summary: Sequence[SummaryRow]) -> str:
    """The summary as a Markdown table (with a last column, ``env setting``, when a row flew
    a setting other than the defaults)."""
    settings = any(r.env_setting != NO_ENV_SETTING for r in summary)
    header = (
        "| policy | scenario | perception | n | success (95 % CI) | mislead | lost | collisions "
        "| IDs | |d-d*| m | in view | locked | reward | length |"
    )
    if settings:
        header += " env setting |"
    lines = [header, "|" + " --- |" * (15 if settings else 14)]
    for r in summary:
        line = (
            f"| {r.policy} | {r.scenario} | {r.perception} | {r.episodes} "
            f"| {100 * r.success_rate:.0f} % ({100 * r.success_ci_low:.0f}–"
            f"{100 * r.success_ci_high:.0f}) | {100 * r.mislead_rate:.0f} % "
            f"| {100 * r.lost_rate:.0f} % | {r.collisions} | {r.mean_id_switches:.2f} "
            f"| {r.mean_distance_error_m:.2f} | {r.percent_in_view:.1f} % "
            f"| {r.percent_locked_on_target:.1f} % | {r.mean_reward:.1f} | {r.mean_length:.0f} |"
        )
        lines.append(line + (f" {r.env_setting} |" if settings else ""))
    return "\n".join(lines)


def _write_csv(path: Path, rows: Sequence[Any]) -> None:
    """Written whole or not at all (a temporary name renamed into place)."""
    from jitgym.outputs import atomic_file

    with atomic_file(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as handle:
        if not rows:
            return
        writer = csv.DictWriter(handle, fieldnames=[f.name for f in fields(rows[0])])
        writer.writeheader()
        for row in rows:
            writer.writerow(asdict(row))


def plot_success_rates(summary: Sequence[SummaryRow], path: str | Path) -> Path:
    """Bar chart of success rates with their Wilson intervals, grouped by scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    groups = list(dict.fromkeys((r.scenario, r.perception, r.env_setting) for r in summary))
    series = list(dict.fromkeys(r.policy for r in summary))
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(groups) + 2), 4.0))
    for k, policy in enumerate(series):
        xs, ys, err = [], [], [[], []]
        for g, group in enumerate(groups):
            row = next(
                (
                    r
                    for r in summary
                    if (r.scenario, r.perception, r.env_setting) == group and r.policy == policy
                ),
                None,
            )
            if row is None:
                continue
            xs.append(g + (k - (len(series) - 1) / 2) * width)
            ys.append(100 * row.success_rate)
            # max(0, ·): the Wilson bound of 0 % or 100 % equals the rate up to rounding.
            err[0].append(max(0.0, 100 * (row.success_rate - row.success_ci_low)))
            err[1].append(max(0.0, 100 * (row.success_ci_high - row.success_rate)))
        ax.bar(xs, ys, width, yerr=err, capsize=3, label=policy)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(
        [f"{s}\n({p})" + ("" if e == NO_ENV_SETTING else f"\n{e}") for s, p, e in groups]
    )
    ax.set_ylabel("success rate (%), 95 % Wilson interval")
    ax.set_ylim(0, 105)
    n = sorted({r.episodes for r in summary})
    ax.set_title(f"Follow success, {'/'.join(str(v) for v in n)} episodes per bar")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_outputs(result: BenchmarkResult, out_dir: str | Path) -> dict[str, str]:
    """Write ``episodes.csv``, ``summary.csv`` and ``success_rates.png`` to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "episodes_csv": out / "episodes.csv",
        "summary_csv": out / "summary.csv",
        "chart_png": out / "success_rates.png",
    }
    _write_csv(paths["episodes_csv"], result.episodes)
    _write_csv(paths["summary_csv"], result.summary)
    plot_success_rates(result.summary, paths["chart_png"])
    return {k: str(v) for k, v in paths.items()}


def representative_episodes(episodes: Sequence[EpisodeResult]) -> list[EpisodeResult]:
    """One episode per policy that looks like its typical flight: among the policy's episodes
    in its first (scenario, perception, env setting) combination, those with the more common
    outcome
    (success or failure; success on a tie), and of those the one whose mean distance error is
    the median (the lower seed on a tie)."""
    chosen: list[EpisodeResult] = []
    for policy in dict.fromkeys(e.policy for e in episodes):
        mine = [e for e in episodes if e.policy == policy]
        first = (mine[0].scenario, mine[0].perception, mine[0].env_setting)
        combo = [e for e in mine if (e.scenario, e.perception, e.env_setting) == first]
        wins = [e for e in combo if e.success]
        pool = wins if 2 * len(wins) >= len(combo) else [e for e in combo if not e.success]
        pool = sorted(pool, key=lambda e: (e.mean_distance_error_m, e.seed))
        chosen.append(pool[(len(pool) - 1) // 2])
    return chosen


def run_episode_with_video(
    env_id: str,
    policy_name: str,
    seed: int,
    out_dir: Path,
    env_kwargs: dict | None = None,
    progress: bool = True,
    trust_files: bool = False,
) -> dict:
    """Fly one episode with the env's ``rgb_array`` render and write
    ``<policy>_<scenario>_seed<k>.mp4`` (all tracks in white, the locked one in blue, distance /
    bearing / lock status on top) and a PNG with the top view (drone, target, distractor,
    obstacles) and, over time, the distance to the target, the bearing, whether the lock is on
    the target and the camera shake, to ``out_dir``; returns the episode's summary dict."""
    import gymnasium as gym
    from tqdm import tqdm

    from jitgym.policies import load_policy
    from jitgym.viz import VideoWriter, plot_flight

    env = gym.make(env_id, render_mode="rgb_array", **(env_kwargs or {}))
    u = env.unwrapped
    policy = load_policy(policy_name, env, trust=trust_files)
    obs, info = env.reset(seed=seed)
    policy.reset()
    label = Path(policy_name).name  # a trained policy may be given as a folder path
    name = f"{label}_{u.scenario.name}_seed{seed}"
    log = {"t": [], "drone": [], "people": [], "dist": [], "bearing": [], "locked": [], "shake": []}
    total = 0.0
    prev_rot = None
    steps = env.spec.max_episode_steps
    with VideoWriter(out_dir / f"{name}.mp4", fps=u.config.control_hz) as video:
        for _ in tqdm(range(steps), desc=name, disable=not progress):
            obs, r, term, trunc, info = env.step(policy.predict(obs))
            total += r
            video.write(env.render())
            rot = u.sim.drone.rotation
            shake = (
                0.0
                if prev_rot is None
                else math.degrees(math.acos(np.clip((np.trace(prev_rot.T @ rot) - 1) / 2, -1, 1)))
            )
            prev_rot = rot
            log["t"].append(info["time_s"])
            log["drone"].append(u.sim.drone.position)
            log["people"].append([p.position[:2] for p in u.sim.people])
            log["dist"].append(info["distance_m"])
            log["bearing"].append(math.degrees(info["bearing_rad"]))
            log["locked"].append(1.0 if info["locked_is_target"] else 0.0)
            log["shake"].append(shake)
            if term or trunc:
                break
    people = np.array(log["people"])
    labels = {p.role: people[:, k] for k, p in enumerate(u.sim.people) if p.role != "bystander"}
    plot_flight(
        out_dir / f"{name}.png",
        np.array(log["t"]),
        np.array(log["drone"]),
        labels,
        u.scenario.obstacles,
        {
            "distance to target (m)": np.array(log["dist"]),
            "bearing (deg)": np.array(log["bearing"]),
            "lock on target": np.array(log["locked"]),
            "body rotation per step (deg)": np.array(log["shake"]),
        },
        title=f"{policy_name} in {u.scenario.name}, seed {seed}",
    )
    result = {
        "policy": policy_name,
        "scenario": u.scenario.name,
        "seed": seed,
        "success": bool(info["success"]),
        "steps": len(log["t"]),
        "end": info.get("termination_reason") or "time limit",
        "return": round(total, 1),
        "target_id_switches": info["target_id_switches"],
        "video": str(out_dir / f"{name}.mp4"),
        "plot": str(out_dir / f"{name}.png"),
    }
    env.close()
    return result


def write_videos(
    result: BenchmarkResult,
    out_dir: str | Path,
    max_episode_steps: int | None = None,
    progress: bool = True,
    tracker_rule: str = "shipped",
    ray_caster: str = "bullet",
    trust_files: bool = False,
    env_version: int = LATEST_VERSION,
) -> dict[str, str]:
    """Re-fly each policy's :func:`representative_episodes` episode with the onboard render and
    write ``<policy>_<scenario>_seed<k>.mp4`` (and its flight plot) to ``out_dir``; returns
    policy → video path. Episodes depend only on their seed (and the ``ray_caster`` they flew
    with: ``analytic`` for the batched env's; and their env setting, replayed with them), so
    the replay is the same flight."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    videos: dict[str, str] = {}
    for ep in representative_episodes(result.episodes):
        kwargs = env_kwargs(
            ep.scenario,
            ep.perception,
            max_episode_steps,
            tracker_rule,
            ray_caster,
            env_version,
            result.env_settings.get(ep.env_setting),
        )
        info = run_episode_with_video(
            ENV_ID, ep.policy, ep.seed, out, kwargs, progress, trust_files
        )
        videos[ep.policy] = info["video"]
    return videos


def summary_json(result: BenchmarkResult, **extra: Any) -> dict[str, Any]:
    """A JSON-ready dict: the summary rows, the failed episodes and ``extra``."""
    failed = [
        {
            "policy": e.policy,
            "scenario": e.scenario,
            "perception": e.perception,
            "seed": e.seed,
            "termination_reason": e.termination_reason,
            "collision_kind": e.collision_kind,
            "length": e.length,
            "env_setting": e.env_setting,
        }
        for e in result.episodes
        if not e.success
    ]
    return {
        "benchmark": "follow",
        "summary": [
            {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(r).items()}
            for r in result.summary
        ],
        "failed_episodes": failed,
        "env_settings": result.env_settings or {NO_ENV_SETTING: {}},
        "wall_s": round(result.wall_s, 1),
        **extra,
    }


# ---- `jitgym bench planner` ---------------------------------------------------------------------


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    array = np.asarray(values, dtype=float)
    array = array[np.isfinite(array)]
    if len(array) == 0:
        return {"median": None, "p95": None, "max": None, "n": 0}
    return {
        "median": round(float(np.median(array)), 2),
        "p95": round(float(np.percentile(array, 95)), 2),
        "max": round(float(np.max(array)), 2),
        "n": int(len(array)),
    }


def bench_planner(
    episodes: int = 5,
    scenario: str = "cluttered",
    perception: str = "oracle",
    seed_start: int = 0,
    max_episode_steps: int | None = None,
    synthetic_scenes: int = 50,
    synthetic_seed: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Replanning time of the planner policy inside the env loop, plus the core's synthetic bench.

    In-env numbers come from :attr:`~jitgym.planning.follow_planner.FollowPlanner.records` of
    ``episodes`` episodes (seeds ``seed_start…``) in one process: ``replan_ms`` is one replan
    (the direct connection, and the kinodynamic search pipeline when that is not clear),
    ``replan_with_map_ms`` adds building the ESDF snapshot that precedes it, ``step_ms`` is the
    whole planner step (map update, triggers, replan when due, tracking), ``search_replan_ms``
    the replans that ran the core's search. Velocity and acceleration ratios are the maxima of
    the trajectories that were flown (accepted replans) over the limits they were planned under
    (1.0 = at the limit).
    The synthetic part is :func:`jitgym.planning.bench.bench_replanning` (``synthetic_scenes``
    random scenes; its own 50 ms search budget).
    """
    from tqdm import tqdm

    from jitgym.planning.bench import bench_replanning
    from jitgym.policies.planner import PlannerPolicy

    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    records = []
    outcomes = []
    t_begin = time.perf_counter()
    for seed in tqdm(
        range(seed_start, seed_start + episodes), desc="bench planner", disable=not progress
    ):
        env = make_env(scenario, perception, max_episode_steps)
        try:
            policy = PlannerPolicy.for_env(env)
            obs, info = env.reset(seed=seed)
            policy.reset()
            terminated = truncated = False
            while not (terminated or truncated):
                obs, _, terminated, truncated, info = env.step(policy.predict(obs))
            records.extend(policy.planner.records)
            outcomes.append(info.get("termination_reason") or "time_limit")
        finally:
            env.close()
    env_s = time.perf_counter() - t_begin
    replans = [r for r in records if r.replan_status is not None]
    searched = [r for r in replans if r.replan_status != "direct"]
    statuses: dict[str, int] = {}
    for r in replans:
        statuses[r.replan_status] = statuses.get(r.replan_status, 0) + 1
    flown = [r for r in replans if r.plan_accepted]
    velocity_ratio = [r.max_velocity_mps / r.velocity_limit_mps for r in flown]
    acceleration_ratio = [r.max_acceleration_mps2 / r.acceleration_limit_mps2 for r in flown]
    synthetic = bench_replanning(synthetic_scenes, synthetic_seed)
    from jitgym.bench.common import machine

    replan = _stats([r.replan_ms for r in replans])
    return {
        "benchmark": "planner",
        "env": {
            "scenario": scenario,
            "perception": perception,
            "episodes": episodes,
            "steps": len(records),
            "outcomes": outcomes,
            "replans": len(replans),
            "replans_accepted": len(flown),
            "replans_per_s": round(len(replans) / max(len(records), 1) * 10.0, 2),
            "replan_statuses": statuses,
            "replan_ms": replan,
            "replan_with_map_ms": _stats([r.replan_ms + r.map_ms for r in replans]),
            "map_ms": _stats([r.map_ms for r in replans]),
            "search_replan_ms": _stats([r.replan_ms for r in searched]),
            "step_ms": _stats([r.step_ms for r in records]),
            "velocity_over_limit": _stats(velocity_ratio),
            "acceleration_over_limit": _stats(acceleration_ratio),
            "seconds": round(env_s, 1),
        },
        "synthetic": synthetic,
        "targets": {"replan_ms_median": 50, "replan_ms_p95": 100, "limits_ratio_max": 1.1},
        "meets_targets": bool(
            replan["median"] is not None
            and replan["median"] <= 50
            and replan["p95"] <= 100
            and max(velocity_ratio + acceleration_ratio, default=0.0) <= 1.1
        ),
        "machine": machine(),
    }


# ---- looking at one episode ---------------------------------------------------------------------


def plot_episode(
    policy_name: str,
    scenario: str,
    seed: int,
    path: str | Path,
    perception: str = "oracle",
    max_episode_steps: int | None = None,
) -> EpisodeResult:
    """Fly one episode and write its top view and time series to ``path`` (a debugging aid).

    Left: the drone's and the people's ground tracks over the obstacles (ground truth, for the
    reader; the policy did not see it). Right: distance to the target and the follow distance,
    bearing, whether the target is in view and the lock is on it, the drone's height and, for
    the planner, its mode (0 follow, 1 search, 2 hold) with replans marked.
    """
    from jitgym.policies import load_policy
    from jitgym.viz import plot_flight

    env = make_env(scenario, perception, max_episode_steps)
    u = env.unwrapped
    try:
        policy = load_policy(policy_name, env)
        obs, info = env.reset(seed=int(seed))
        policy.reset()
        log: dict[str, list] = {k: [] for k in ("t", "drone", "people", "d", "b", "view", "lock")}
        log["mode"] = []
        total_reward = 0.0
        terminated = truncated = False
        modes = {"follow": 0.0, "search": 1.0, "hold": 2.0, "goto": 3.0}
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(policy.predict(obs))
            total_reward += float(reward)
            log["t"].append(info["time_s"])
            log["drone"].append(u.sim.drone.position.copy())
            log["people"].append([p.position[:2].copy() for p in u.sim.people])
            log["d"].append(info["distance_m"])
            log["b"].append(math.degrees(info["bearing_rad"]))
            log["view"].append(float(info["target_in_view"]))
            log["lock"].append(float(info["locked_is_target"]))
            command = getattr(policy, "last_command", None)
            log["mode"].append(np.nan if command is None else modes[command.mode.value])
        people = np.array(log["people"])
        labels: dict[str, np.ndarray] = {}
        for k, person in enumerate(u.sim.people):
            labels["target" if person.role == "target" else f"{person.role} {k}"] = people[:, k]
        drone = np.array(log["drone"])
        reason = info.get("termination_reason") or "time_limit"
        plot_flight(
            path,
            np.array(log["t"]),
            drone,
            labels,
            u.scenario.obstacles,
            {
                "distance (m)": np.array(log["d"]),
                "bearing (deg)": np.array(log["b"]),
                "target in view / lock on target": np.array(log["view"])
                + 0.05 * np.array(log["lock"]),
                "drone height (m)": drone[:, 2],
                "planner mode (0 follow, 1 search)": np.array(log["mode"]),
            },
            title=f"{policy_name} in {scenario} ({perception}), seed {seed}: {reason}",
        )
    finally:
        env.close()
    d_star = u.config.follow_distance_m
    return _episode_result(
        policy_name,
        scenario,
        perception,
        seed,
        info,
        reason,
        mean_distance_error_m=float(np.mean(np.abs(np.array(log["d"]) - d_star))),
        fraction_in_view=float(np.mean(log["view"])),
        fraction_locked_on_target=float(np.mean(log["lock"])),
        total_reward=total_reward,
        length=len(log["t"]),
        policy_ms_median=float("nan"),
        wall_s=float("nan"),
    )
