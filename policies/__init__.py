"""Follow policies users compare: scripted pursuit, the planner baseline, trained SB3 policies.

``load_policy(name, env)`` returns an object with ``reset()`` and ``predict(obs) -> action``.
The ``planner`` policy needs the env (it reads ``env.unwrapped.sensor_data()`` every step).
"""

from __future__ import annotations


def policy_names() -> list[str]:
    """The scripted and baseline policies plus the SB3 policies shipped under ``policies/``."""
    from pathlib import Path

    here = Path(__file__).parent
    shipped = sorted(p.name for p in here.iterdir() if (p / "policy.json").exists())
    return ["planner", "pursuit", *shipped]


def load_policy(name: str, env=None, **kwargs):
    """Policy ``name`` configured for ``env`` (its observation layout and action limits)."""
    if name == "pursuit":
        from policies.pursuit import PursuitPolicy

        return PursuitPolicy.for_env(env, **kwargs) if env is not None else PursuitPolicy(**kwargs)
    if name == "planner":
        if env is None:
            raise ValueError(
                "policy 'planner' reads the env's sensor accessor every step: "
                "pass the env, load_policy('planner', env)"
            )
        from policies.planner import PlannerPolicy

        return PlannerPolicy.for_env(env, **kwargs)
    # A trained SB3 policy: a folder saved by train_rl.py, shipped under policies/ or any path.
    from pathlib import Path

    for folder in (Path(name), Path(__file__).parent / name):
        if (folder / "policy.json").exists():
            from jitgym.rl import SB3FollowPolicy

            return SB3FollowPolicy(folder, name=Path(name).name)
    raise ValueError(
        f"unknown policy {name!r}; valid: {policy_names()} or a folder saved by train_rl.py"
    )
