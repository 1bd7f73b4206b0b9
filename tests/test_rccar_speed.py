"""``benchmarks.rccar_speed profile``: where a real (compiled) PPO training step's time goes."""

import json

import pytest

import benchmarks.rccar_speed as speed


def test_update_parts_classify_profiler_names():
    part = lambda name: next(p for p, belongs in speed.UPDATE_PARTS if belongs(name))  # noqa: E731
    assert part("aten::addmm") == "matrix products"
    assert part("graph_6_cpp_fused_silu_view_5") == "swish activations"
    assert part("graph_6_cpp_fused_add_fill_mul_sigmoid_sub_view_13") == "swish activations"  # its backward
    assert part("graph_6_cpp_fused__softmax__to_copy_abs_add") == "loss, GAE, clip, Adam"
    assert part("aten::index") == "gathers and copies"
    assert part("TorchDynamo Cache Lookup") == "framework and Python"


@pytest.mark.slow
def test_profile_splits_a_compiled_training_step_and_draws_it(tmp_path, monkeypatch):
    monkeypatch.setattr(speed, "OUT", tmp_path / "rccar_speed.json")  # no authors' numbers: no reference lines
    res = speed.profile(threads=1, configs=(("tarc4", 16),))
    row = res["configs"]["tarc4_16"]
    assert set(row["rollout_parts_s"]) == {"simulator", "policy sampling", "wrapper, storage, Python"}
    assert sum(row["rollout_parts_s"].values()) == pytest.approx(row["rollout_s"])
    assert set(row["update_parts_s"]) == {p for p, _ in speed.UPDATE_PARTS}
    assert sum(row["update_parts_s"].values()) == pytest.approx(row["update_s"])
    assert row["update_parts_s"]["matrix products"] > 0 and row["update_parts_s"]["swish activations"] > 0
    assert row["rollout_parts_s"]["simulator"] > 0 and 0 < row["gae_s"] < row["update_s"]
    assert row["decisions"] == 16 * 16 * 10 and row["env_steps"] >= row["decisions"]  # 16 cars: 16 x 16 sequences
    assert "theirs_ms_per_1000_decisions" not in row
    json.dumps(res)  # the results file takes it as is
    speed.plot_profile(res, tmp_path / "profile.png")
    assert (tmp_path / "profile.png").stat().st_size > 10_000


def test_authors_half_fails_with_one_clear_message(tmp_path, capsys):
    """A Python or checkout that cannot run the authors' code stops the benchmark with one line naming it."""
    import sys

    with pytest.raises(SystemExit, match="the authors' benchmark failed"):
        speed.run_theirs(sys.executable, str(tmp_path), ["--sim", "--variant", "ppo30", "--envs", "4"], [0])
    assert "ModuleNotFoundError" in capsys.readouterr().err  # their stderr is shown above the line


def test_sim_checks_its_arguments(capsys):
    with pytest.raises(SystemExit):
        speed.main(["sim", "--rounds", "0"])
    assert "--rounds" in capsys.readouterr().err


@pytest.mark.slow
def test_sim_without_the_authors_checkout_times_ours_only(tmp_path, capsys):
    import os

    cores = os.sched_getaffinity(0)
    try:  # the benchmark pins itself to its cores
        res = speed.sim_throughput(num_envs=8, steps=5, threads=1, jax_python="python", checkout=str(tmp_path / "none"))
    finally:
        os.sched_setaffinity(0, cores)
    assert "timing ours only" in capsys.readouterr().out
    assert res["compiled"]["env_steps_per_s"] > 0 and res["eager"]["env_steps_per_s"] > 0
    assert "theirs" not in res and "ours_over_theirs" not in res


def test_gemm_floor_times_the_same_products_with_either_blas():
    mkl, openblas = (speed.gemm_floor("ppo30", 16, threads=1, repeats=1, library=lib) for lib in ("torch", "numpy"))
    assert (mkl["library"], openblas["library"]) == ("torch", "numpy")
    assert mkl["gflop"] == openblas["gflop"] > 0
    assert mkl["seconds"] > 0 and openblas["seconds"] > 0
    with pytest.raises(ValueError, match="library must be 'torch' or 'numpy', got 'blis'"):
        speed.gemm_floor("ppo30", 16, threads=1, library="blis")


@pytest.mark.slow
def test_vs_jax_without_the_authors_bounds_ours_by_its_rollout_plus_gemms(tmp_path, capsys):
    import os

    cores = os.sched_getaffinity(0)
    try:  # the benchmark pins itself to its cores
        res = speed.vs_jax(None, None, steps=1, rounds=1, threads=1, configs=(("tarc4", 16),))
    finally:
        os.sched_setaffinity(0, cores)
    assert "timing ours only" in capsys.readouterr().out
    row = res["configs"]["tarc4_16"]
    assert "theirs" not in row and "rollout_plus_floor_over_theirs" not in row
    assert row["gemm_floor"]["library"] == "torch" and row["gemm_floor_openblas"]["library"] == "numpy"
    # the bound leaves out the update's non-GEMM work, so it lies above what ours measured
    assert row["rollout_plus_floor_decisions_per_s"] > row["ours"]["decisions_per_s"]
