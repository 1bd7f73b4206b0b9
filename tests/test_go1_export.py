"""The Go1 ONNX export: normaliser and hold head inside the graph, onnxruntime equals torch's act()."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from robots.go1.export import check_onnx, export_onnx, time_per_query
from robots.go1.task import ACTOR_OBS_DIM, CRITIC_OBS_DIM
from tarc_core.modules import ActorCritic
from tarc_core.ppo import load_policy
from tarc_core.ppo.checkpoint import FORMAT, save_checkpoint

PAPER_HIDDEN = (512, 256, 128)


def _trained_like_checkpoint(tmp_path, num_durations: int, time_feature: bool, separate_hold_net: bool = False):
    """A Go1-sized ActorCritic with fitted normaliser statistics and a spread of holds, written with
    the PPO checkpoint writer and read back with load_policy (as `tarc go1 export` does)."""
    obs_dim = ACTOR_OBS_DIM + int(time_feature)
    args = dict(obs_dim=obs_dim, action_dim=12, num_durations=num_durations, critic_obs_dim=CRITIC_OBS_DIM + 1,
                policy_hidden=list(PAPER_HIDDEN), critic_hidden=list(PAPER_HIDDEN), activation="swish",
                init_noise_std=0.6, normalize_observations=True, separate_hold_net=separate_hold_net)
    torch.manual_seed(num_durations)
    policy = ActorCritic(**args)
    g = torch.Generator().manual_seed(1)
    policy.obs_norm.update(3.0 * torch.randn(4096, obs_dim, generator=g) + torch.randn(obs_dim, generator=g))
    with torch.no_grad():  # undo the small last-layer init: actions beyond [-1, 1] and varied holds
        for net in (policy.actor, policy.hold_net) if separate_hold_net else (policy.actor,):
            net[-1].weight.mul_(2000.0)
    state = {"format": FORMAT, "config": {"num_envs": 8, "batch_size": 8, "num_minibatches": 1},
             "model_args": args, "policy": policy.state_dict()}
    path = save_checkpoint(state, tmp_path / "checkpoint.pt")
    loaded, _ = load_policy(path)
    return loaded


@pytest.mark.parametrize("num_durations,time_feature,separate", [(4, True, False), (1, False, False), (4, True, True)],
                         ids=["tarc4", "fixed-rate", "tarc4-own-hold-network"])
def test_onnx_matches_torch_act(tmp_path, num_durations, time_feature, separate):
    policy = _trained_like_checkpoint(tmp_path, num_durations, time_feature, separate)
    assert (policy.hold_net is not None) == separate
    path = export_onnx(policy, tmp_path / "policy.onnx", {"label": "test", "max_hold": num_durations})
    model = onnx.load(str(path))
    assert {p.key: p.value for p in model.metadata_props} == {"label": '"test"', "max_hold": str(num_durations)}
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"] and [o.name for o in sess.get_outputs()] == ["action", "hold"]
    g = torch.Generator().manual_seed(2)
    for batch in (1, 33):  # the batch axis is dynamic
        obs = policy.obs_norm.mean.float() + 4.0 * torch.randn(batch, policy.obs_dim, generator=g)
        action, hold = sess.run(None, {"obs": obs.numpy()})
        u_t, d_t = policy.act(obs, deterministic=True)
        assert action.shape == (batch, 12) and action.dtype == np.float32
        assert hold.shape == (batch,) and hold.dtype == np.int64
        np.testing.assert_allclose(action, u_t.numpy(), atol=1e-5, rtol=0)
        np.testing.assert_array_equal(hold, d_t.numpy())
        assert np.abs(action).max() <= 1.0
    # the normaliser is inside the graph: the raw mean observation gives the network's output at 0
    check = check_onnx(path, policy, num_obs=512)
    assert check["max_abs_action_diff"] < 1e-5 and check["hold_agreement"] == 1.0
    big_obs = policy.obs_norm.mean.float() + 4.0 * torch.randn(512, policy.obs_dim, generator=g)
    _, holds = sess.run(None, {"obs": big_obs.numpy()})
    if num_durations == 1:
        assert set(holds.tolist()) == {1}
    else:  # the hold head is exported, not a constant: several holds in 1..4 occur
        assert set(holds.tolist()) <= {1, 2, 3, 4} and len(set(holds.tolist())) >= 2
    clipped = np.abs(sess.run(None, {"obs": big_obs.numpy()})[0]) == 1.0
    assert clipped.any()  # some actions saturate: the clip to [-1, 1] is in the graph


def test_normaliser_statistics_are_in_the_graph(tmp_path):
    """Changing the normaliser's statistics after export must change torch but not the saved graph."""
    policy = _trained_like_checkpoint(tmp_path, 4, True)
    path = export_onnx(policy, tmp_path / "policy.onnx")
    obs = torch.randn(16, policy.obs_dim, generator=torch.Generator().manual_seed(3))
    before, _ = ort.InferenceSession(str(path)).run(None, {"obs": obs.numpy()})
    policy.obs_norm.update(10.0 + torch.randn(1000, policy.obs_dim))
    u_new, _ = policy.act(obs)
    after, _ = ort.InferenceSession(str(path)).run(None, {"obs": obs.numpy()})
    np.testing.assert_array_equal(before, after)
    assert np.abs(u_new.numpy() - before).max() > 1e-3


def test_bad_export_inputs(tmp_path):
    policy = _trained_like_checkpoint(tmp_path, 4, True)
    with pytest.raises(ValueError, match="must be a .onnx file"):
        export_onnx(policy, tmp_path / "policy.pt")
    other = ActorCritic(obs_dim=10, action_dim=2, num_durations=4)
    with pytest.raises(ValueError, match="12 actions"):
        export_onnx(other, tmp_path / "x.onnx")


def test_time_per_query_reports_positive_times(tmp_path):
    policy = _trained_like_checkpoint(tmp_path, 4, True)
    path = export_onnx(policy, tmp_path / "policy.onnx")
    t = time_per_query(path, repeats=50, warmup=5)
    assert 0 < t["median_us"] <= t["p99_us"] and t["repeats"] == 50


@pytest.mark.parametrize("argv,label,max_hold,fixed_hold", [
    ([], "TARC-4", 4, "null"), (["--variant", "fixed", "--rate", "50"], "PPO-50Hz", 1, "1"),
    (["--pin-hold"], "TARC-4 (hold pinned)", 1, "4")], ids=["tarc4", "ppo50", "tarc4-pinned"])
def test_export_cli_on_a_trained_run(tmp_path, capsys, argv, label, max_hold, fixed_hold):
    """`tarc go1 train` (one tiny PPO iteration at the paper's network sizes) then `tarc go1 export`:
    the graph matches the run's torch policy on observations from the run's own env."""
    from robots.cli import main
    from robots.go1.config import Go1TrainConfig, make_env

    run = tmp_path / "run"
    assert main(["go1", "train", "--out", str(run), "--envs", "4", "--steps", "1",
                 "--physics-threads", "1", "--no-progress", *argv]) == 0
    out = tmp_path / "deploy" / "policy.onnx"
    assert main(["go1", "export", "--checkpoint", str(run), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"{label} -> {out}" in printed and "onnxruntime matches torch" in printed
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta["label"] == f'"{label}"' and int(meta["max_hold"]) == max_hold and meta["fixed_hold"] == fixed_hold
    policy, ppo_cfg = load_policy(run)
    assert policy.obs_norm.count > 0  # the tiny run fitted its normaliser: the graph must carry it
    cfg = Go1TrainConfig.from_dict(json.loads((run / "go1.json").read_text()))
    env = make_env(cfg, gamma=ppo_cfg.gamma, num_envs=8, seed=5)
    obs = env.reset(seed=5)
    action, hold = ort.InferenceSession(str(out)).run(None, {"obs": obs.numpy()})
    u_t, d_t = policy.act(obs)
    np.testing.assert_allclose(action, u_t.numpy(), atol=1e-5, rtol=0)
    np.testing.assert_array_equal(hold, d_t.numpy())


def test_export_cli_bad_input_is_one_line(tmp_path, capsys):
    from robots.cli import main

    for argv, needle in ((["--checkpoint", str(tmp_path / "nope")], "no checkpoint"),
                         (["--checkpoint", str(tmp_path), "--opset", "5"], "opset must be an integer >= 13")):
        with pytest.raises(SystemExit) as exc:
            main(["go1", "export", *argv])
        msg = capsys.readouterr().err + (exc.value.code if isinstance(exc.value.code, str) else "")
        assert len(msg.strip().splitlines()) == 1 and needle in msg, msg
