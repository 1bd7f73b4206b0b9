"""`tarc-vla`: bad input ends in one line before pi0, LIBERO or the trainer load; train + eval end to end (tiny pi0)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tarc_vla.cli import main

EXE = [sys.executable, "-m", "tarc_vla.cli"]


def _run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*EXE, *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["train", "--task", "90"], "task id 90 is not in libero_90 (allowed: 0..89)"),
        (["train", "--suite", "libero_100"], "unknown LIBERO suite 'libero_100'"),
        (["train", "--suite", "libero_10", "--task", "10"], "task id 10 is not in libero_10 (allowed: 0..9)"),
        (["train", "--task", "999"], "task id 999 is not in libero_90 (allowed: 0..89)"),
        (["train", "--c", "-1"], "query cost c must be a finite number >= 0, got -1.0"),
        (["train", "--budget", "0"], "budget K must be in (0, 1]"),
        (["train", "--budget", "1.5"], "got 1.5"),
        (["train", "--l-min", "30", "--l-max", "20"], "--l-min 30 is larger than --l-max 20"),
        (["train", "--l-min", "0"], "--l-min 0 is outside [1, 50]"),
        (["train", "--l-max", "51"], "--l-max 51 is outside [1, 50]"),
        (["train", "--qf", "80"], "--qf 80 is outside [1, 50]"),
        (["train", "--qf", "20", "--budget", "0.5"], "cannot be combined with --qf"),
        (["train", "--qf", "20", "--separate-length-net"], "--separate-length-net needs the chunk-length head"),
        (["train", "--envs", "0"], "--envs must be a positive integer, got 0"),
        (["train", "--base", "./no/such/pi0"], "--base folder ./no/such/pi0 does not exist"),
        (["train", "--utd", "0"], "utd must be a positive integer, got 0"),
        (["train", "--resume", "--out", "/no/such/run"], "--resume: no checkpoint in /no/such/run/checkpoints"),
        (["eval", "--checkpoint", "/no/such/checkpoint"], "checkpoint folder /no/such/checkpoint does not exist"),
    ],
)
def test_bad_input_is_one_line_before_anything_heavy_loads(args, needle):
    # at exit the process prints which of pi0, LIBERO, robosuite and the trainer it had imported: none may be
    # (the configs themselves are lerobot configs, so lerobot.configs does load)
    heavy = ("lerobot.policies.pi0", "libero", "robosuite", "tarc_vla.training.trainer")
    code = ("import atexit, sys\n"
            f"atexit.register(lambda: print('heavy:', *[m for m in {heavy!r} if m in sys.modules]))\n"
            f"from tarc_vla.cli import main\nsys.exit(main({args!r}))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith(f"tarc-vla {args[0]}: error:"), proc.stderr
    assert proc.stdout.strip() == "heavy:", proc.stdout


def test_eval_rejects_a_folder_that_is_not_a_checkpoint(tmp_path):
    proc = _run(["eval", "--checkpoint", str(tmp_path)])
    assert proc.returncode == 2 and "is not a TARC checkpoint" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_default_base_offline_fails_with_one_clear_line(tmp_path):
    """The default --base is the real pi0 LIBERO checkpoint; with no Hub it says so and names the offline options."""
    proc = _run(["train", "--steps", "1", "--out", str(tmp_path)], timeout=300)
    if proc.returncode == 0:
        pytest.skip("the Hub is reachable here: the default base downloaded")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and "lerobot/pi0_libero_finetuned" in lines[-1] and "--base tiny" in lines[-1]
    assert "Traceback" not in proc.stderr


def test_flags_fill_the_nested_config():
    """Each train flag sets its field of the nested TrainConfig (policy, SAC, budget); the rest keep their defaults."""
    from tarc_vla.cli import _parser
    from tarc_core.settings import from_dict, values_of
    from tarc_vla.training.config import TrainConfig

    args = _parser().parse_args(["train", "--task", "12", "--c", "5", "--budget", "0.1", "--dual-lr", "2",
                                 "--l-min", "3", "--noise", "full", "--dtype", "bfloat16", "--device", "cpu",
                                 "--utd", "2", "--batch-size", "32", "--eval-envs", "3", "--base", "tiny"])
    cfg = from_dict(TrainConfig, values_of(args, "train."))
    assert (cfg.task, cfg.eval_envs, cfg.mode) == (12, 3, "budget")
    assert (cfg.budget.cost, cfg.budget.k, cfg.budget.dual_lr) == (5.0, 0.1, 2.0)
    p = cfg.policy
    assert (p.l_min, p.l_max, p.noise_shape, p.base_dtype, p.device, p.base) == (3, 50, "full", "bfloat16", "cpu", "tiny")
    assert (cfg.sac.utd, cfg.sac.batch_size, cfg.sac.warmup) == (2, 32, 500)
    # the steering SAC's TD target takes the min of a random critic pair (tarc_core's SAC keeps DSRL's mean)
    from tarc_core.sac import SACConfig
    assert (cfg.sac.critic_reduction, SACConfig().critic_reduction) == ("pair", "mean")
    dsrl_mean = from_dict(TrainConfig, values_of(_parser().parse_args(["train", "--critic-reduction", "mean"]), "train."))
    assert dsrl_mean.sac.critic_reduction == "mean"
    assert from_dict(TrainConfig, values_of(_parser().parse_args(["train"]), "train.")) == TrainConfig()
    dsrl = from_dict(TrainConfig, values_of(_parser().parse_args(["train", "--dsrl", "--qf", "32"]), "train."))
    assert (dsrl.mode, dsrl.policy.fixed_length, dsrl.budget.cost) == ("dsrl", 32, 0.0)


@pytest.mark.slow
def test_train_then_eval_end_to_end_with_tiny_pi0(tmp_path, capsys):
    """`tarc-vla train --base tiny` on the real task-57 env writes an evaluated checkpoint; `eval` reads it back."""
    out = tmp_path / "run"
    rc = main(["train", "--task", "57", "--c", "20", "--base", "tiny", "--steps", "30", "--eval-every", "30",
               "--eval-episodes", "1", "--utd", "1", "--batch-size", "8", "--warmup", "2",
               "--l-min", "40", "--l-max", "50", "--out", str(out), "--no-progress"])
    assert rc == 0
    captured = capsys.readouterr()
    assert "libero_90/57:" not in captured.err  # --no-progress: no tqdm bar (its description ends "libero_90/57:")
    summary = json.loads(captured.out.strip().splitlines()[-1])
    ck = Path(summary["checkpoint"])
    assert (ck / "pretrained_model" / "model.safetensors").is_file() and (ck / "eval_info.json").is_file()
    assert summary["pi0_calls_per_episode"] >= 400 / 50  # a 400-step episode at L <= 50
    assert 40 <= summary["chunk_length"]["min"] <= summary["chunk_length"]["max"] <= 50
    assert (out / "tensorboard").is_dir() and (out / "checkpoints" / "last").is_dir()  # lerobot's link

    rc = main(["eval", "--checkpoint", str(out), "--episodes", "1", "--out", str(tmp_path / "ev")])
    assert rc == 0
    info = json.loads((tmp_path / "ev" / "eval_info.json").read_text())
    assert info["episodes"] == 1 and info["episode_lengths"] == [400] and info["success_rate"] == 0.0
    assert {"mean", "std", "min", "max"} <= set(info["chunk_length"]) and info["per_episode"][0]["pi0_calls"] >= 8
