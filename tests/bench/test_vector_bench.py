"""`jitgym bench env --num-envs`: the interleaved side-by-side bench's fields."""

from jitgym.bench.vector_bench import bench_vector


def test_bench_vector_smoke():
    out = bench_vector([2], runs=2, steps=10, subproc=False)
    assert out["single"]["steps_per_s"] > 0
    (row,) = out["batched"]
    assert row["num_envs"] == 2 and row["steps_per_s"] > 0 and row["x_single"] > 0
    assert set(row["ms_per_env_step_by_stage"]) >= {"physics", "lidar", "truth", "other"}
    # RSS growth: after other tests freed memory in this process it may be 0 or below.
    assert isinstance(row["memory_per_env_mb"], float)
