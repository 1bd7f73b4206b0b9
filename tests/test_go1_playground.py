"""``benchmarks.go1_playground``: our half (the Playground half needs a JAX Python and is not run here)."""

import json

import benchmarks.go1_playground as bench


def test_ours_only_writes_survival_and_reward_per_policy(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    rec = bench.main(["--envs", "4", "--steps", "20"])
    assert "measuring ours only" in capsys.readouterr().err
    saved = json.loads((tmp_path / "go1_playground.json").read_text())
    assert saved == json.loads(json.dumps(rec)) and "playground" not in saved
    zero, noisy = saved["ours"]
    assert (zero["policy"], noisy["policy"]) == ("zero", "tanh-normal")
    for row in saved["ours"]:
        assert 0.0 <= row["survival_ci"][0] <= row["survival"] <= row["survival_ci"][1] <= 1.0
        assert 1.0 <= row["mean_length"] <= 20.0
    # holding the default pose earns the pose and tracking terms; random actions pay the action-rate term
    assert zero["reward_per_step"] > 10 * noisy["reward_per_step"]


def test_bad_sizes_are_one_line_errors(capsys):
    import pytest

    with pytest.raises(SystemExit):
        bench.main(["--envs", "0"])
    assert "--envs and --steps must be >= 1, got 0" in capsys.readouterr().err
