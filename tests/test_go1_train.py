"""Go1 training: the run settings and PPO preset (Playground's Brax PPO, the paper's TARC settings),
the env of each variant, ``tarc go1 train`` end to end with --resume, an exact resume through the
Python API, the learner-device option and one-line errors for bad input."""

import json

import pytest
import torch

from robots.cli import main
from robots.common.run import train
from robots.go1 import SPEC, assets
from robots.go1.config import RATES, Go1TrainConfig, make_env, make_ppo_config
from tarc_core.ppo import PPOConfig
from tests.test_ppo import _as_if_trained_on_a_gpu

SMALL_NETS = dict(policy_hidden=(16,), critic_hidden=(16,))


@pytest.fixture(scope="module", autouse=True)
def _model():
    assets.ensure_model(verbose=False)


def test_ppo_preset_is_playgrounds_and_scales_with_the_envs():
    paper = make_ppo_config(Go1TrainConfig(num_envs=8192))
    expected = dict(num_envs=8192, total_env_steps=600_000_000, batch_size=256, num_minibatches=32,
                    unroll_length=20, num_updates_per_batch=4, gamma=0.97, learning_rate=3e-4, entropy_cost=1e-2,
                    clip_epsilon=0.3, gae_lambda=0.95, max_grad_norm=1.0, value_cost=0.5,
                    policy_hidden=(512, 256, 128), critic_hidden=(512, 256, 128), activation="swish",
                    normalize_observations=True, normalize_advantage=True, reward_scaling=1.0,
                    asymmetric_critic=True, cost=0.005, budget=None, device=None, compile_update=False)
    assert {k: getattr(paper, k) for k in expected} == expected
    assert paper.unrolls_per_training_step == 1 and paper.init_noise_std == pytest.approx(0.6941, abs=1e-4)
    # fewer envs: still one 20-decision unroll of every env per training step, in 32 minibatches
    cpu = make_ppo_config(Go1TrainConfig())
    assert (cpu.num_envs, cpu.batch_size, cpu.num_minibatches, cpu.unrolls_per_training_step) == (1024, 32, 32, 1)
    odd = make_ppo_config(Go1TrainConfig(num_envs=100))
    assert (odd.batch_size, odd.num_minibatches, odd.unrolls_per_training_step) == (4, 25, 1)
    fixed = make_ppo_config(Go1TrainConfig(variant="fixed", rate=20))
    assert fixed.cost == 0.0 and fixed.budget is None  # every decision of a fixed rate is a query
    budget = make_ppo_config(Go1TrainConfig(budget=0.4, seed=3, device="cpu"))
    assert (budget.budget, budget.cost, budget.dual_init, budget.seed, budget.device) == (0.4, 0.005, 0.0, 3, "cpu")
    assert make_ppo_config(Go1TrainConfig(budget=0.4, lambda0=0.01)).dual_init == 0.01
    assert (budget.dual_lr, budget.dual_max) == (0.0025, 0.05)  # on the Go1's reward scale (c = 0.005)
    assert make_ppo_config(Go1TrainConfig(cost_warmup=1000)).cost_warmup == 1000
    with pytest.raises(ValueError, match="--cost-warmup applies to the soft constraint only"):
        Go1TrainConfig(budget=0.4, cost_warmup=1000)


def test_labels_and_holds():
    assert Go1TrainConfig().label == "TARC-4" and Go1TrainConfig().fixed_hold is None
    assert Go1TrainConfig(max_hold=10, budget=0.6).label == "TARC-10 (K=0.6)"
    assert {r: Go1TrainConfig(variant="fixed", rate=r).label for r in RATES} == {
        50.0: "PPO-50Hz", 20.0: "PPO-20Hz", 12.5: "PPO-12.5Hz", 10.0: "PPO-10Hz", 5.0: "PPO-5Hz"}
    assert {r: Go1TrainConfig(variant="fixed", rate=r).fixed_hold for r in RATES} == {
        50.0: 1, 20.0: 2.5, 12.5: 4, 10.0: 5, 5.0: 10}
    assert all(abs(50.0 / h - r) < 1e-12 for r, h in RATES.items())


def test_env_of_each_variant():
    tarc = make_env(Go1TrainConfig(num_envs=2, max_hold=5), gamma=0.97)
    assert tarc.time_feature and (tarc.obs_dim, tarc.privileged_obs_dim, tarc.num_durations) == (49, 124, 5)
    assert tarc.fixed_hold is None and tarc.env.seed == 0 and tarc.env.config.pushes
    ppo = make_env(Go1TrainConfig(num_envs=2, variant="fixed", rate=12.5, seed=4), gamma=0.97)
    assert not ppo.time_feature and (ppo.obs_dim, ppo.privileged_obs_dim, ppo.num_durations) == (48, 123, 1)
    assert ppo.fixed_hold == 4 and ppo.env.seed == 4
    ppo.reset(seed=4)
    assert ppo.step(torch.zeros(2, 12))[4]["steps"].tolist() == [4, 4]
    # 20 Hz: holds of 3 and 2 steps alternate, decision n starting at step ceil(2.5 n)
    ppo20 = make_env(Go1TrainConfig(num_envs=2, variant="fixed", rate=20), gamma=0.97, pushes=False)
    ppo20.reset(seed=0)
    holds = [int(ppo20.step(torch.zeros(2, 12))[4]["steps"][0]) for _ in range(6)]
    assert holds == [3, 2, 3, 2, 3, 2]
    # TARC-5 with its hold pinned: TARC's time feature and query cost, every decision 5 steps, no duration head
    pinned_cfg = Go1TrainConfig(num_envs=2, max_hold=5, pin_hold=True)
    pinned = make_env(pinned_cfg, gamma=0.97, pushes=False)
    assert pinned_cfg.label == "TARC-5 (hold pinned)" and make_ppo_config(pinned_cfg).cost == 0.005
    assert pinned.time_feature and (pinned.obs_dim, pinned.num_durations, pinned.fixed_hold) == (49, 1, 5)
    pinned.reset(seed=0)
    assert pinned.step(torch.zeros(2, 12))[4]["steps"].tolist() == [5, 5]
    # evaluation options reach the env
    ev = make_env(Go1TrainConfig(num_envs=2), gamma=0.97, num_envs=3, seed=7, pushes=False, record=True)
    assert ev.num_envs == 3 and ev.env.seed == 7 and not ev.env.config.pushes and ev.env.config.record


def _curve(m):
    return [{k: v for k, v in c.items() if k not in ("wall_time", "fps")} for c in m["curve"]]


def test_cli_train_and_resume(tmp_path, capsys):
    torch.set_num_threads(1)
    run = tmp_path / "tarc4"
    base = ["go1", "train", "--envs", "8", "--no-progress", "--physics-threads", "2",
            "--out", str(run)]
    assert main([*base, "--steps", "100"]) == 0  # one PPO iteration (8 envs x 20 decisions)
    first = json.loads((run / "metrics.json").read_text())
    saved = json.loads((run / "go1.json").read_text())
    assert saved["label"] == "TARC-4" and saved["gamma"] == 0.97 and saved["num_envs"] == 8
    assert (run / "checkpoint.pt").is_file() and list(run.glob("events.out.tfevents.*"))
    assert len(first["curve"]) == 1 and 8 * 20 <= first["env_steps"] <= 8 * 20 * 4
    # the curve keeps PPO's own signals too (how much of each update the clip let through)
    assert {"clip_fraction", "approx_kl", "entropy", "action_std"} <= set(first["curve"][0])
    assert 0.0 <= first["curve"][0]["clip_fraction"] <= 1.0
    with pytest.raises(SystemExit, match="--resume"):  # refuses to overwrite the run
        main([*base, "--steps", "1000"])
    target = first["env_steps"] + 1
    assert main([*base, "--steps", str(target), "--resume"]) == 0
    second = json.loads((run / "metrics.json").read_text())
    assert len(second["curve"]) == 2 and second["curve"][0] == first["curve"][0]  # resumed, not restarted
    assert "TARC-4: " in capsys.readouterr().out
    # a run trained with its learner on a GPU resumes here on the CPU with --device cpu
    _as_if_trained_on_a_gpu(run / "checkpoint.pt")
    (run / "go1.json").write_text(json.dumps({**saved, "device": "cuda"}))
    assert main([*base, "--steps", str(second["env_steps"] + 1), "--resume", "--device", "cpu"]) == 0
    assert len(json.loads((run / "metrics.json").read_text())["curve"]) == 3
    assert json.loads((run / "go1.json").read_text())["device"] == "cpu"


def test_resume_is_exact_and_the_learner_device_option_is_neutral(tmp_path):
    """Two iterations in one go equal one iteration plus a resumed one, bit for bit (policy, env,
    metrics); ``device="cpu"`` trains exactly as the default (the learner on the env's device)."""
    torch.set_num_threads(1)
    cfg = Go1TrainConfig(num_envs=4, steps=1, compile=False, nthread=2, seed=1)
    one = train(SPEC, cfg, tmp_path / "a", progress=False, ppo_overrides=SMALL_NETS)
    steps2 = Go1TrainConfig(**{**cfg.to_dict(), "steps": one["env_steps"] + 1})
    straight = train(SPEC, steps2, tmp_path / "b", progress=False, ppo_overrides=SMALL_NETS)
    resumed = train(SPEC, steps2, tmp_path / "a", resume=True, progress=False, ppo_overrides=SMALL_NETS)
    assert _curve(straight) == _curve(resumed) and len(_curve(straight)) == 2
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    assert torch.equal(a["env"]["physics"]["state"], b["env"]["physics"]["state"])
    on_cpu = train(SPEC, Go1TrainConfig(**{**steps2.to_dict(), "device": "cpu"}), tmp_path / "c", progress=False,
                   ppo_overrides=SMALL_NETS)
    assert _curve(on_cpu) == _curve(straight)
    saved = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=True)["config"]
    assert PPOConfig.from_dict(saved).device == "cpu"


@pytest.mark.parametrize("argv,needle", [
    (["--variant", "sac"], "invalid choice: 'sac'"),
    (["--rate", "15"], "rate must be one of 50, 20, 12.5, 10, 5 (Hz), got 15"),
    (["--cost", "-1"], "cost must be a number >= 0, got -1"),
    (["--max-hold", "0"], "max-hold must be an integer >= 1, got 0"),
    (["--budget", "1.5"], "budget K must be in (0, 1], got 1.5"),
    (["--variant", "fixed", "--budget", "0.5"], "--budget applies to --variant tarc only"),
    (["--variant", "fixed", "--pin-hold"], "--pin-hold applies to --variant tarc only"),
    (["--variant", "fixed", "--init-hold", "2"], "--init-hold applies to --variant tarc without --pin-hold only"),
    (["--variant", "fixed", "--separate-hold-net"], "--separate-hold-net applies to --variant tarc with a choice"),
    (["--envs", "0"], "envs must be an integer >= 1, got 0"),
    (["--physics-threads", "0"], "physics-threads must be an integer >= 1, got 0"),
    (["--device", "gpu0"], "device must be a torch device such as cpu, cuda or cuda:1, got 'gpu0'"),
    (["--steps", "ten"], "steps must be an integer >= 1, got 'ten'"),
])
def test_bad_train_input_is_one_line(argv, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["go1", "train", "--out", str(tmp_path / "run"), *argv])
    err = capsys.readouterr().err + (exc.value.code if isinstance(exc.value.code, str) else "")
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and needle in lines[0] and "error" in lines[0], err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without CUDA")
def test_cuda_learner_without_cuda_is_a_one_line_error(tmp_path):
    with pytest.raises(SystemExit, match="--device cuda: no CUDA device is available here"):
        main(["go1", "train", "--device", "cuda", "--envs", "2", "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()


def test_setup_command_reports_the_model(capsys):
    assert main(["go1", "setup"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("Go1 model ready: ") and out[0].endswith("unitree_go1")
