"""The lerobot policy "tarc": adaptive select_action, lerobot's checkpoint layout and factory, lerobot-eval.

Uses the tiny pi0 (random weights) and the real LIBERO libero_90 task-57 env (one 2-env
LiberoVecEnv per module).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tarc_vla.policy.configuration_tarc import TarcConfig
from tarc_vla.policy.modeling_tarc import TarcPolicy, steering_observation
from tarc_vla.policy.processor_tarc import make_tarc_pre_post_processors

torch.set_num_threads(1)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def backbone():
    from tarc_vla.backbone.pi0 import Pi0Backbone

    return Pi0Backbone.load("tiny", seed=0)


@pytest.fixture(scope="module")
def env():
    from tarc_vla.env.libero_env import LiberoVecEnv

    e = LiberoVecEnv("libero_90", 57, num_envs=2, seed=0)
    yield e
    e.close()


def _policy(backbone, **kw) -> TarcPolicy:
    torch.manual_seed(0)
    policy = TarcPolicy(TarcConfig(base="tiny", device="cpu", l_min=3, l_max=9, **kw))
    policy.attach_backbone(backbone)
    return policy.eval()


def test_select_action_queries_pi0_once_per_decision(env, backbone, monkeypatch):
    """Per-step select_action (lerobot-eval's loop): pi0 runs only when an env's L actions are used up,
    once per such round for all those envs, and the envs execute their chunks' first L actions in order."""
    policy = _policy(backbone)
    # an untrained head picks about the same L everywhere: script varied L through the real decode
    script = iter([3, 9, 5, 4, 7, 3, 8, 6, 3, 9, 4, 5, 7, 3, 6, 8] * 4)
    real_decide = policy.decide

    def scripted_decide(obs, **kw):
        d = real_decide(obs, **kw)
        L = torch.tensor([next(script) for _ in range(d.lengths.shape[0])])
        d.action[:, -1] = (L.float() - 3) / 6 * 2 - 1
        return policy.decode(d.action)

    monkeypatch.setattr(policy, "decide", scripted_decide)
    passes = []
    real = backbone.sample_chunk

    def spy(obs, noise):
        out = real(obs, noise)
        passes.append(out)
        return out

    monkeypatch.setattr(backbone, "sample_chunk", spy)
    obs = env.reset()
    policy.reset()
    executed = [[], []]
    steps = 24
    for _ in range(steps):
        action = policy.select_action(obs)
        assert action.shape == (2, 7)
        for i in range(2):
            executed[i].append(action[i].clone())
        res = env.run_chunks(action[:, None, :].numpy(), [1, 1], [True, True])
        obs = res.obs
    lengths = policy.decision_lengths
    decisions = sum(len(x) for x in lengths)
    assert all(3 <= L <= 9 for x in lengths for L in x)
    assert len({L for x in lengths for L in x}) > 1  # really adaptive
    for i in range(2):  # each env's decisions exactly cover its steps (the last one may be unfinished)
        assert sum(lengths[i][:-1]) < steps <= sum(lengths[i])
    # one pass per round in which some env needed a new chunk, serving exactly those envs (replayed below)
    assert sum(p.shape[0] for p in passes) == decisions
    # replay the schedule: the env actions are the chunks' first L rows, in order
    queue = [[], []]
    p_iter = iter(passes)
    pos = [0, 0]
    d_idx = [0, 0]
    for t in range(steps):
        need = [i for i in range(2) if pos[i] >= (lengths[i][d_idx[i] - 1] if d_idx[i] else 0)]
        if need:
            chunk = next(p_iter)
            for j, i in enumerate(need):
                queue[i] = chunk[j]
                pos[i] = 0
                d_idx[i] += 1
        for i in range(2):
            torch.testing.assert_close(executed[i][t], queue[i][pos[i]].float())
            pos[i] += 1
    assert next(p_iter, None) is None


def test_lerobot_layout_save_and_factory_load(env, backbone, tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import LiberoEnv
    from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors

    policy = _policy(backbone, noise_shape="full")
    pm = tmp_path / "pretrained_model"
    policy.save_pretrained(pm)
    pre, post = make_tarc_pre_post_processors(policy.config)
    pre.save_pretrained(pm)
    post.save_pretrained(pm)
    for f in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (pm / f).is_file(), f
    cfg_json = json.loads((pm / "config.json").read_text())
    assert cfg_json["type"] == "tarc" and cfg_json["base"] == "tiny" and cfg_json["noise_shape"] == "full"
    # the frozen pi0 is referenced, not stored: the file holds only the steering nets
    from safetensors import safe_open

    with safe_open(str(pm / "model.safetensors"), framework="pt") as f:
        keys = list(f.keys())
    assert keys and all(k.startswith(("actor.", "critic.")) for k in keys)

    assert get_policy_class("tarc") is TarcPolicy
    cfg = PreTrainedConfig.from_pretrained(str(pm))
    cfg.pretrained_path = pm
    loaded = make_policy(cfg, env_cfg=LiberoEnv(task="libero_90", task_ids=[57]))
    assert isinstance(loaded, TarcPolicy)
    for (n, a), b in zip(policy.state_dict().items(), loaded.state_dict().values()):
        assert torch.equal(a, b), n
    pre2, post2 = make_pre_post_processors(cfg, pretrained_path=str(pm))
    obs = env.reset()
    batch = pre2(dict(obs))
    loaded.attach_backbone(backbone)
    s1 = steering_observation(obs, policy.config)
    d1, d2 = policy.decide(s1), loaded.decide(steering_observation(batch, loaded.config))
    assert torch.equal(d1.action, d2.action) and d1.noise.shape == (2, 50, 32)
    out = post2(loaded.select_action(batch))
    assert out.shape == (2, 7) and out.device.type == "cpu"


def test_lerobot_eval_runs_a_tarc_checkpoint(backbone, tmp_path):
    """`lerobot-eval --policy.path=<tarc checkpoint>` (the plugin registers the type) on LIBERO task 57."""
    import importlib.metadata

    if "lerobot_policy_tarc" not in {d.metadata["Name"] for d in importlib.metadata.distributions()}:
        pytest.fail("the lerobot plugin is not installed: pip install --no-deps -e plugins/lerobot_policy_tarc")
    exe = shutil.which("lerobot-eval", path=str(Path(sys.executable).parent))
    assert exe, "lerobot-eval not found next to the interpreter"
    from tarc_vla.env.assets import require_assets

    require_assets()
    policy = _policy(backbone)
    pm = tmp_path / "ckpt" / "pretrained_model"
    policy.save_pretrained(pm)
    for p in make_tarc_pre_post_processors(policy.config):
        p.save_pretrained(pm)
    out = tmp_path / "eval"
    envvars = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1")
    cmd = [exe, f"--policy.path={pm}", "--policy.device=cpu", "--env.type=libero", "--env.task=libero_90",
           "--env.task_ids=[57]", "--env.episode_length=12", "--eval.n_episodes=1", "--eval.batch_size=1",
           f"--output_dir={out}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=envvars, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert "pc_success" in json.dumps(info)
