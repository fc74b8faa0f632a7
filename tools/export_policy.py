"""Convert a trusted SB3 / sb3-contrib model.zip (and its VecNormalize statistics) to the safe
policy format (policy.json + policy.pt + spaces.npz + obs_norm.npz: nothing unpickled when it is
loaded), check that the exported policy acts as the SB3 model on N observations, and optionally
keep those observations and actions as a reference file for a test.

    .venv/bin/python tools/export_policy.py old/model.zip policies/ppo-follow \
        --vecnormalize old/obs_norm.npz --meta old/policy.json \
        --reference tests/rl/data/ppo_follow_reference.npz

The .zip (and a .pkl) unpickles: run this on files you trust only.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

from jitgym.policies import SB3FollowPolicy, export_policy
from jitgym.policies.trust import UnsafeFileWarning


def observations(space, n: int, seed: int = 0) -> np.ndarray:
    """``n`` observations: uniform within the space's finite bounds (±5 where unbounded)."""
    rng = np.random.default_rng(seed)
    low = np.where(np.isfinite(space.low), space.low, -5.0)
    high = np.where(np.isfinite(space.high), space.high, 5.0)
    return rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model_zip", type=Path)
    parser.add_argument("out", type=Path, help="the policy folder to write")
    parser.add_argument("--vecnormalize", type=Path, help=".pkl or obs_norm.npz statistics")
    parser.add_argument("--algo", help="the model's algorithm when the file does not tell")
    parser.add_argument("--meta", type=Path, help="a JSON file whose keys go into policy.json")
    parser.add_argument("--check", type=int, default=300, help="observations compared")
    parser.add_argument("--reference", type=Path, help="write the observations and actions")
    args = parser.parse_args()

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeFileWarning)  # the caller trusts the file
        source = SB3FollowPolicy.from_zip(
            args.model_zip, trust=True, vecnormalize=args.vecnormalize, algo=args.algo
        )
    meta = json.loads(args.meta.read_text()) if args.meta else {}
    meta.setdefault("algo", source.meta["algo"])
    export_policy(source.policy, args.out, source.normalizer, meta)
    exported = SB3FollowPolicy.from_folder(args.out)
    obs = observations(source.policy.observation_space, args.check)
    expected = np.stack([source.predict(o) for o in obs])
    got = np.stack([exported.predict(o) for o in obs])
    if not np.array_equal(expected, got):
        raise SystemExit(f"exported actions differ: max |Δ| {np.max(np.abs(expected - got))}")
    if args.reference:
        args.reference.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.reference, observations=obs, actions=expected)
    print(json.dumps({"out": str(args.out), "checked": len(obs), "identical": True}))


if __name__ == "__main__":
    main()
