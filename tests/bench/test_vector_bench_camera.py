"""`jitgym bench env --num-envs --perception jittrack`: the camera tracker in the batched env,
with and without the batched encoder call."""

from jitgym.bench.vector_bench import bench_vector


def test_bench_vector_camera_smoke():
    out = bench_vector([2], perception="jittrack", runs=1, steps=4, subproc=False)
    assert out["single"]["ms_per_step_by_stage"]["render"] > 0
    (row,) = out["batched"]
    assert row["steps_per_s"] > 0 and row["x_single"] > 0
    assert row["ms_per_env_step_by_stage"]["render"] > 0
    assert row["ms_per_env_step_by_stage"]["perception"] > 0
    (enc,) = out["batched_encode"]
    assert enc["num_envs"] == 2 and enc["x_batched"] > 0
