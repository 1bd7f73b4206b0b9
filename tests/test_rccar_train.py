"""End-to-end RC-car training: the CLI trains, resumes and evaluates; a short run improves the reward
that PPO optimises."""

import json

import pytest
import torch

from robots.cli import main
from robots.common.run import train
from robots.rccar import SPEC
from robots.rccar.config import RCCarTrainConfig, make_env, make_ppo_config


@pytest.mark.slow
def test_cli_train_resume_eval(tmp_path, capsys):
    torch.set_num_threads(1)
    run = tmp_path / "tarc4"
    base = ["rccar", "train", "--variant", "tarc", "--max-hold", "4", "--envs", "16", "--no-compile",
            "--no-progress", "--out", str(run)]
    assert main([*base, "--steps", "1000"]) == 0  # one PPO iteration (~6000 env steps at 16 cars)
    first = json.loads((run / "metrics.json").read_text())
    target = first["env_steps"] + 1000
    assert (run / "checkpoint.pt").is_file() and list(run.glob("events.out.tfevents.*"))
    # a second start without --resume refuses to overwrite the run
    with pytest.raises(SystemExit, match="--resume"):
        main([*base, "--steps", str(target)])
    assert main([*base, "--steps", str(target), "--resume"]) == 0
    second = json.loads((run / "metrics.json").read_text())
    assert second["env_steps"] >= target and len(second["curve"]) == len(first["curve"]) + 1
    assert second["curve"][: len(first["curve"])] == first["curve"]  # resumed, not restarted
    assert main(["rccar", "eval", "--checkpoint", str(run), "--episodes", "4"]) == 0
    res = json.loads((run / "eval" / "eval.json").read_text())
    for key in ("penalized_reward", "unpenalized_reward", "control_frequency_hz", "throttle_travel",
                "queries_per_episode"):
        assert isinstance(res[key], float), key
    assert res["episodes"] == 4 and (run / "eval" / "episode.png").stat().st_size > 10_000
    # penalised = unpenalised - c * queries, with the same c = 0.1 for every method
    assert res["penalized_reward"] == pytest.approx(res["unpenalized_reward"] - 0.1 * res["queries_per_episode"])
    # frequency, queries and hold durations are consistent (f = f_max / mean hold, 200-step episodes)
    assert res["control_frequency_hz"] == pytest.approx(30.0 * res["queries_per_episode"] / 200, rel=1e-6)
    assert 30.0 / 4 <= res["control_frequency_hz"] <= 30.0
    assert "TARC-4 over 4 episodes" in capsys.readouterr().out


@pytest.mark.slow
def test_short_training_improves_the_optimised_reward(tmp_path):
    """TARC-4 with c = 0.1 on the real simulator and tarc_core's PPO: within ~16 PPO iterations the
    penalised episode return (task reward - c x queries, the Lagrangian objective the per-decision
    reward of eq. 3 decomposes) rises clearly, by querying less often. Smaller batches and a larger
    learning rate than the paper keep this fast."""
    torch.set_num_threads(1)
    cfg = RCCarTrainConfig(variant="tarc", max_hold=4, cost=0.1, steps=200_000, num_envs=64, compile=False, seed=0)
    out = train(SPEC, cfg, tmp_path / "run", progress=False,
                ppo_overrides=dict(batch_size=32, num_minibatches=8, learning_rate=1e-3))
    curve = [c for c in out["curve"] if c["episode_return_penalized"] == c["episode_return_penalized"]]
    assert len(curve) >= 8
    early = sum(c["episode_return_penalized"] for c in curve[:3]) / 3
    late = sum(c["episode_return_penalized"] for c in curve[-3:]) / 3
    assert late > early + 1.5, (early, late)
    assert curve[-1]["queries_per_1000_steps"] < 0.8 * curve[0]["queries_per_1000_steps"]


def test_init_hold_starts_the_duration_head_there_and_changes_nothing_else():
    from tarc_core.ppo import PPORunner
    from tarc_core.ppo.runner import INIT_HOLD_PROB

    def runner(**kw):
        cfg = RCCarTrainConfig(num_envs=4, steps=1000, compile=False, **kw)
        return cfg, PPORunner(make_env(cfg, gamma=make_ppo_config(cfg).gamma), make_ppo_config(cfg))

    (cfg, started), (_, uniform) = runner(init_hold=4), runner()
    assert cfg.label == "TARC-4 (starts at hold 4)" and make_ppo_config(cfg).init_hold == 4
    obs = torch.randn(6, started.model_args["obs_dim"])
    probs = started.policy._heads(obs)[2].exp()
    assert torch.allclose(probs[:, 3], torch.full((6,), INIT_HOLD_PROB), atol=0.01)
    assert torch.allclose(uniform.policy._heads(obs)[2].exp(), torch.full((6, 4), 0.25), atol=0.01)
    # the same initial network but for the duration logits' bias (same seed): the action head starts alike
    a, b = started.policy.state_dict(), uniform.policy.state_dict()
    bias = next(k for k in a if k.startswith("actor.") and k.endswith(".bias") and a[k].numel() == 2 + 4)
    assert all(torch.equal(a[k], b[k]) for k in a if k != bias) and torch.equal(a[bias][:2], b[bias][:2])
    with pytest.raises(ValueError, match=r"init_hold \(3\) needs a duration head with that hold; the env allows holds "
                                         r"1..1 \(a fixed hold"):
        fixed = RCCarTrainConfig(variant="fixed", rate=10.0, num_envs=4, compile=False)
        PPORunner(make_env(fixed, gamma=make_ppo_config(fixed).gamma), make_ppo_config(fixed, init_hold=3))


def test_pinned_hold_keeps_tarcs_formulation_without_the_duration_head():
    cfg = RCCarTrainConfig(max_hold=4, pin_hold=True, num_envs=3, compile=False)
    env = make_env(cfg, gamma=0.9)
    free = make_env(RCCarTrainConfig(max_hold=4, num_envs=3, compile=False), gamma=0.9)
    fixed = make_env(RCCarTrainConfig(variant="fixed", rate=7.5, num_envs=3, compile=False), gamma=0.9)
    assert cfg.label == "TARC-4 (hold pinned)" and cfg.record()["fixed_hold"] == 4
    # the time feature and the query cost of TARC-4, the single duration of PPO-7.5Hz
    assert env.time_feature and env.obs_dim == free.obs_dim == fixed.obs_dim + 1
    assert (env.num_durations, free.num_durations, fixed.num_durations) == (1, 4, 1)
    assert make_ppo_config(cfg).cost == 0.1 and make_ppo_config(RCCarTrainConfig(variant="fixed", rate=7.5)).cost == 0.0
    env.reset(seed=0)
    assert env.step(torch.zeros(3, 2))[4]["steps"].tolist() == [4, 4, 4]
