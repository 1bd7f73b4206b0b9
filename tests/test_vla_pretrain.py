"""``tarc-vla pretrain`` (tarc_vla.base.pretrain): behaviour cloning of lerobot's PI0Policy, offline on a CPU.

The dataset is a real LeRobotDataset written by lerobot's writer in the layout ``tarc-vla demos``
produces (two cameras, 8-D state, 7-D actions, task string; 64x64 PNG frames and 2 short episodes
so the test needs no rendered LIBERO replay); it is read back through lerobot's loader. The model,
processors, loss and optimiser presets are lerobot's pi0 ones.
"""

import json

import numpy as np
import pytest
import torch

from tarc_vla.cli import main
from tarc_vla.backbone.tiny import LIBERO_IMAGE_KEYS

TASK = "pick up the cream cheese and put it in the tray"


def write_dataset(root, lengths=(40, 30), seed=0):
    """Two episodes: images whose colour tracks the state, actions a smooth function of time."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tarc_vla.base.demos import dataset_features

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create("local/pretrain_test", fps=20, features=dataset_features(64, use_videos=False),
                               root=root, robot_type="panda", use_videos=False)
    for ep, n in enumerate(lengths):
        t = np.linspace(0, 1, n, dtype=np.float32)
        offset = rng.normal(size=8).astype(np.float32) * 0.1
        for i in range(n):
            state = (np.sin(np.arange(8) + 3 * t[i]) * 0.5 + offset).astype(np.float32)
            frame = {}
            for j, key in enumerate(LIBERO_IMAGE_KEYS):
                img = np.zeros((64, 64, 3), np.uint8)
                img[..., j] = int(255 * t[i])
                img[16:48, 16:48] = rng.integers(0, 255, size=(32, 32, 3), dtype=np.uint8)
                frame[key] = img
            frame["observation.state"] = state
            frame["action"] = np.clip(np.cos(np.arange(7) + 3 * t[i]) + offset[:7], -1, 1).astype(np.float32)
            frame["task"] = TASK
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("demos") / "ds")


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    """A few optimiser steps at the CPU default size ("small"), with the loss before and after."""
    from tarc_vla.base.pretrain import PretrainConfig, Pretrainer

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("base") / "pi0"
    cfg = PretrainConfig(dataset=str(dataset), out=str(out), steps=12, batch_size=8, lr=1e-3, decay_lr=1e-4,
                         warmup_steps=2, save_every=6, log_every=3)
    tr = Pretrainer(cfg, progress=False)
    before = tr.eval_loss()
    log = tr.train()
    return tr, out, before, tr.eval_loss(), log


def test_action_chunks_follow_lerobot_delta_loader(dataset):
    from tarc_vla.base.pretrain import action_chunks, open_dataset, pi0_delta_timestamps

    ds = open_dataset(dataset)
    actions, pad = action_chunks(ds, 50)
    assert actions.shape == (70, 50, 7) and pad.shape == (70, 50)
    ref = open_dataset(dataset, delta_timestamps=pi0_delta_timestamps(ds.meta.fps, 50))
    for i in (0, 5, 39, 40, 69):  # first/last frames of both episodes
        item = ref[i]
        assert torch.equal(item["action"], actions[i])
        assert torch.equal(item["action_is_pad"], pad[i])
    assert pad[39].sum() == 49 and pad[0].sum() == 10  # episode 0 has 40 frames: its last frame keeps 1 action


def test_optimiser_steps_reduce_the_flow_matching_loss(trained):
    tr, out, before, after, log = trained
    assert log["steps"] == 12 and log["episodes"] == 2 and log["frames"] == 70
    assert after < 0.8 * before, (before, after)
    assert [h["step"] for h in log["history"]] == [3, 6, 9, 12]
    assert (out / "tensorboard").is_dir() and any((out / "tensorboard").iterdir())


def test_saved_base_loads_like_pi0_and_is_deterministic(trained):
    from tarc_vla.backbone.pi0 import Pi0Backbone

    tr, out, *_ = trained
    assert {"config.json", "model.safetensors"} <= {p.name for p in (out / "pretrained_model").iterdir()}
    bb = Pi0Backbone.load(str(out))  # the --base path: lerobot layout, pretrained_model/ inside
    assert (bb.chunk_size, bb.noise_dim, bb.action_dim) == (50, 32, 7)
    g = torch.Generator().manual_seed(0)
    obs = {k: torch.rand(2, 3, 256, 256, generator=g) for k in LIBERO_IMAGE_KEYS}
    obs["observation.state"] = tr.data.state[:2].clone()
    obs["task"] = [TASK] * 2
    noise = torch.randn(2, 50, 32, generator=g)
    a, b = bb.sample_chunk(obs, noise), bb.sample_chunk(obs, noise.clone())
    assert a.shape == (2, 50, 7) and torch.equal(a, b)
    assert not torch.equal(a, bb.sample_chunk(obs, noise + 1.0))
    # the saved weights are the trained ones, not a fresh init
    trained_sd = tr.policy.state_dict()
    for name, p in bb.policy.state_dict().items():
        if name.endswith("action_out_proj.weight"):
            assert torch.equal(p, trained_sd[name])


def test_normalisation_stats_are_the_datasets(trained, dataset):
    from lerobot.processor import NormalizerProcessorStep, UnnormalizerProcessorStep

    from tarc_vla.backbone.pi0 import Pi0Backbone
    from tarc_vla.base.pretrain import open_dataset

    _, out, *_ = trained
    stats = open_dataset(dataset).meta.stats
    bb = Pi0Backbone.load(str(out))
    norm = [s for s in bb.pre.steps if isinstance(s, NormalizerProcessorStep)]
    unnorm = [s for s in bb.post.steps if isinstance(s, UnnormalizerProcessorStep)]
    assert len(norm) == 1 and len(unnorm) == 1
    def as_t(v):
        return torch.as_tensor(np.asarray(v), dtype=torch.float32)

    for key in ("observation.state", "action"):
        for s in ("mean", "std"):
            torch.testing.assert_close(as_t(norm[0].stats[key][s]), as_t(stats[key][s]))
    for s in ("mean", "std"):
        torch.testing.assert_close(as_t(unnorm[0].stats["action"][s]), as_t(stats["action"][s]))
    assert float(torch.as_tensor(np.asarray(stats["action"]["std"])).min()) > 0.01  # real stats, not 0/1


def test_resume_continues_bit_identically(dataset, tmp_path):
    from tarc_vla.base.pretrain import PretrainConfig, Pretrainer

    torch.set_num_threads(1)
    kw = dict(dataset=str(dataset), size="tiny", batch_size=4, lr=1e-3, warmup_steps=1, save_every=2, log_every=1)
    straight = Pretrainer(PretrainConfig(out=str(tmp_path / "a"), steps=4, **kw), progress=False)
    straight.train()
    first = Pretrainer(PretrainConfig(out=str(tmp_path / "b"), steps=4, **kw), progress=False)
    first.train(until=2)  # interrupted after the checkpoint at step 2
    resumed = Pretrainer(PretrainConfig(out=str(tmp_path / "b"), steps=4, **kw), resume=True, progress=False)
    assert resumed.step == 2
    resumed.train()
    for (name, p), q in zip(straight.policy.state_dict().items(), resumed.policy.state_dict().values()):
        assert torch.equal(p, q), name
    log = json.loads((tmp_path / "b" / "pretrain_log.json").read_text())
    assert [h["step"] for h in log["history"]] == [1, 2, 3, 4]


@pytest.mark.parametrize("argv, message", [
    (["--dataset", "/nonexistent/demos"], "--dataset folder /nonexistent/demos does not exist"),
    (["--steps", "0"], "--steps must be a positive integer, got 0"),
    (["--steps", "-5"], "--steps must be a positive integer, got -5"),
    (["--size", "huge"], "--size 'huge' is not one of small, tiny"),
    (["--eval-episodes", "2", "--eval-length", "60"], "60 is outside [1, 50]"),
    (["--eval-episodes", "-1"], "--eval-episodes must be >= 0, got -1"),
])
def test_bad_input_ends_with_one_line(argv, message, dataset, tmp_path, capsys):
    args = ["pretrain", "--dataset", str(dataset), "--out", str(tmp_path / "o"), *argv]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_folder_that_is_not_a_dataset_is_refused(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main(["pretrain", "--dataset", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is not a LeRobotDataset" in err


def _summary(capsys) -> dict:
    """The JSON summary line the command prints (hf-libero may print chatter before it)."""
    return json.loads(next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("{")))


def test_cli_trains_saves_and_resumes_with_the_runs_settings(dataset, tmp_path, capsys):
    out = tmp_path / "base"
    common = ["pretrain", "--dataset", str(dataset), "--out", str(out), "--size", "tiny", "--batch-size", "2",
              "--threads", "1", "--no-progress"]
    assert main([*common, "--steps", "2", "--lr", "1e-3"]) == 0
    first = _summary(capsys)
    assert first["steps"] == 2 and first["episodes"] == 2 and first["frames"] == 70
    with pytest.raises(SystemExit):  # a finished run is not overwritten by accident
        main([*common, "--steps", "2"])
    assert "already holds a pretrained_model" in capsys.readouterr().err
    assert main([*common, "--steps", "3", "--lr", "5e-2", "--resume"]) == 0
    assert _summary(capsys)["steps"] == 3
    saved = json.loads((out / "pretrained_model" / "train_config.json").read_text())
    assert saved["lr"] == 1e-3 and saved["steps"] == 3  # the run's own lr; --steps extended it
    assert json.loads((out / "pretrained_model" / "tarc_tiny.json").read_text())["pretrained"]["step"] == 3


@pytest.mark.slow
def test_snapshots_load_as_bases_and_base_eval_measures_each_seed(dataset, tmp_path, capsys):
    """``--keep-snapshots`` keeps a loadable base per checkpoint; ``tarc-vla base-eval`` rolls one out on
    LIBERO (i.i.d. noise) once per noise seed on the same init states and writes base_eval.json."""
    out = tmp_path / "base"
    assert main(["pretrain", "--dataset", str(dataset), "--out", str(out), "--size", "tiny", "--batch-size", "2",
                 "--threads", "1", "--no-progress", "--steps", "2", "--save-every", "1", "--keep-snapshots"]) == 0
    snaps = sorted(p.name for p in (out / "snapshots").iterdir())
    assert snaps == ["000001", "000002"]
    from safetensors.torch import load_file

    w1 = load_file(str(out / "snapshots" / "000001" / "pretrained_model" / "model.safetensors"))
    w2 = load_file(str(out / "snapshots" / "000002" / "pretrained_model" / "model.safetensors"))
    last = load_file(str(out / "pretrained_model" / "model.safetensors"))
    assert all(torch.equal(w2[k], last[k]) for k in last)  # the newest snapshot is the final model
    assert any(not torch.equal(w1[k], w2[k]) for k in w1)  # an earlier one is its own step
    capsys.readouterr()
    base = out / "snapshots" / "000002"
    assert main(["base-eval", "--base", str(base), "--episodes", "1", "--seeds", "0,1", "--length", "50",
                 "--no-progress"]) == 0
    assert not (base / "base_eval.json").exists()  # that name is the default L's: another L has its own file
    ev = json.loads((base / "base_eval_iid_L50.json").read_text())
    assert ev["seeds"] == [0, 1] and set(ev["per_seed"]) == {"0", "1"}
    assert [r["episodes"] for r in ev["runs"]] == [1, 1]
    assert all(r["per_episode"][0]["init_state"] == 0 for r in ev["runs"])  # same episode set, other noise
    assert ev["success_rate"] == pytest.approx(np.mean(list(ev["per_seed"].values())))
    assert _summary(capsys)["per_seed"] == ev["per_seed"]
    # all-zero noise: deterministic, so two noise seeds give the same episode; its own default file
    assert main(["base-eval", "--base", str(base), "--episodes", "1", "--seeds", "0,1", "--length", "50",
                 "--noise", "zero", "--no-progress"]) == 0
    z = json.loads((base / "base_eval_zero_L50.json").read_text())
    assert z["noise"].startswith("all-zero")
    assert z["runs"][0]["per_episode"] == z["runs"][1]["per_episode"]
    assert json.loads((base / "base_eval_iid_L50.json").read_text()) == ev  # the i.i.d. result is kept


def test_base_eval_names_its_file_by_noise_spread_and_chunk_length():
    from tarc_vla.base.base_eval import BaseEvalConfig

    names = [BaseEvalConfig(**kw).file_name for kw in (
        {}, {"length": 50}, {"noise": "zero"}, {"noise": "zero", "length": 32},
        {"noise": "tanh-tiled", "noise_std": 0.5}, {"noise": "tanh-tiled", "noise_std": 0.5, "length": 40})]
    assert names == ["base_eval.json", "base_eval_iid_L50.json", "base_eval_zero.json", "base_eval_zero_L32.json",
                     "base_eval_tanh-tiled_std0.5.json", "base_eval_tanh-tiled_std0.5_L40.json"]
    assert len(set(names)) == len(names)  # no evaluation overwrites another's


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "a,b"], "'a,b' is not a comma list of integers"),
    (["--length", "0"], "--length 0 is outside [1, 50]"),
    (["--episodes", "0"], "--episodes must be a positive integer, got 0"),
    (["--task", "999"], "999"),
    (["--noise", "gaussian"], "invalid choice: 'gaussian'"),
])
def test_base_eval_bad_input_ends_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["base-eval", "--base", "tiny", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
