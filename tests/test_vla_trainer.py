"""TARC trainer: semi-Markov transitions vs tarc_core, and train -> checkpoint -> eval -> resume
end to end with the tiny pi0 on the real LIBERO libero_90 task-57 env.

The env tests build one 2-env LiberoVecEnv for the module and cap its
episodes at 30 steps (``env.max_episode_steps``) so that evaluation episodes stay short: the tiny
pi0 has random weights and never succeeds, so every episode runs to the cap.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from benchmarks.vla_study import Run, under_way
from tarc_core.sac import SACConfig
from tarc_core.smdp import decision_rewards, penalize
from tarc_core.settings import from_dict, to_dict
from tarc_vla.training.config import TrainConfig
from tarc_vla.training.trainer import Trainer, semi_markov_transition

torch.set_num_threads(1)
GAMMA = 0.999


def _brute_force_R(r: np.ndarray, k: int, c: float, gamma: float = GAMMA) -> float:
    return float(sum(gamma**j * r[j] for j in range(k)) - c)


def test_semi_markov_transition_matches_tarc_core_on_a_scripted_episode():
    """An episode cut into holds (one round each) gives the same G, k as tarc_core on the whole stream,
    and eq. 3's R = G - c once the learner prices the query."""
    stream = -np.ones(63, dtype=np.float32)
    stream[-1] = 0.0  # success at the last step (terminal): 0 reward there
    holds = [5, 17, 50]  # requested L; the success ends the episode inside the third hold
    c = 20.0
    t, Rs, ks = 0, [], []
    for L in holds:
        k = min(L, len(stream) - t)
        rewards = np.zeros((1, 50), dtype=np.float32)  # the env pads after k with zeros
        rewards[0, :k] = stream[t : t + k]
        last = t + k == len(stream)
        G, kk = semi_markov_transition(rewards, [L], [k], np.array([last]), np.array([False]), np.array([last]), GAMMA)
        Rs.append(float(penalize(G, 1.0, c)[0]))
        ks.append(int(kk[0]))
        assert Rs[-1] == pytest.approx(_brute_force_R(rewards[0], k, c), abs=1e-4)
        t += k
    assert ks == [5, 17, 41] and t == len(stream)  # the third hold is cut by the success
    G_core, k_core = decision_rewards(torch.from_numpy(stream)[:, None], torch.tensor(holds)[:, None], GAMMA)
    torch.testing.assert_close(torch.tensor(Rs), penalize(G_core[:, 0], 1.0, c))
    assert k_core[:, 0].tolist() == ks


def test_semi_markov_transition_batch_timeout_and_dsrl_reward():
    g, c = GAMMA, 3.0
    rewards = np.zeros((3, 12), dtype=np.float32)
    rewards[0, :4] = -1  # plain hold of 4
    rewards[1, :3] = [-1, -1, 0]  # success at the 3rd step of a hold of 8 (terminal)
    rewards[2, :6] = -1  # step cap after 6 of 10 (timeout, not terminal)
    args = ([4, 8, 10], [4, 3, 6], np.array([False, True, False]), np.array([False, False, True]),
            np.array([False, True, False]))
    G, k = semi_markov_transition(rewards, *args, gamma=g)
    assert k.tolist() == [4, 3, 6]
    expected = [-(1 + g + g**2 + g**3) - c, -(1 + g) - c, -sum(g**j for j in range(6)) - c]
    torch.testing.assert_close(penalize(G, 1.0, c), torch.tensor(expected, dtype=torch.float32))
    G_q, _ = semi_markov_transition(rewards, *args, gamma=g, reward_mode="query")
    assert G_q.tolist() == [-1.0, 0.0, -1.0]  # DSRL: -1 per query, 0 at the success query
    with pytest.raises(RuntimeError, match="env executed"):  # an env/reward mismatch is caught
        semi_markov_transition(rewards, [4, 8, 10], [5, 3, 6], *args[2:], gamma=g)


# ----------------------------------------------------------------------------------- real env
@pytest.fixture(scope="module")
def env():
    from tarc_vla.env.libero_env import LiberoVecEnv

    e = LiberoVecEnv("libero_90", 57, num_envs=2, seed=0)
    e.max_episode_steps = 30  # short episodes for the tests (the suite's cap is 400)
    yield e
    e.close()


@pytest.fixture(scope="module")
def backbone():
    from tarc_vla.backbone.pi0 import Pi0Backbone

    return Pi0Backbone.load("tiny", seed=0)


def _cfg(out, policy=None, sac=None, budget=None, **kw) -> TrainConfig:
    """A short run: the nested settings are merged over these defaults and built like the CLI builds them
    (eager updates: a few of them do not pay for a compilation; tests/test_sac.py checks the compiled ones)."""
    data = {"steps": 20, "eval_every": 20, "eval_episodes": 2, "envs": 2, "seed": 0, "out": str(out), **kw}
    data["policy"] = {"base": "tiny", "device": "cpu", "l_min": 5, "l_max": 15, **(policy or {})}
    data["sac"] = {"utd": 1, "batch_size": 8, "warmup": 4, "replay_size": 64, "compile": False, **(sac or {})}
    data["budget"] = budget or {}
    return from_dict(TrainConfig, data)


def test_config_round_trips_and_validates_in_one_place(tmp_path):
    """The nested config survives its JSON form; each nested config rejects its own bad values."""
    cfg = _cfg(tmp_path, dsrl=True)
    assert cfg.policy.fixed_length == 20 and cfg.budget.cost == 0.0 and cfg.reward_mode == "query"  # DSRL's mode
    again = from_dict(TrainConfig, json.loads(json.dumps(to_dict(cfg))))
    assert again == cfg and to_dict(again) == to_dict(cfg)
    assert _cfg(tmp_path).budget.cost == 20.0 and _cfg(tmp_path).mode == "soft"  # the paper's c
    assert TrainConfig().sac.compile and not SACConfig().compile  # the steering learner compiles; the core's default is eager
    for bad, message in ((dict(policy={"l_min": 16}), "--l-min 16 is larger than --l-max 15"),
                         (dict(budget={"k": 0.0}), "budget K must be in (0, 1]"),
                         (dict(sac={"utd": 0}), "utd must be a positive integer"),
                         (dict(sac={"compile": "maybe"}), "Couldn't parse 'maybe' into a bool"),
                         (dict(policy={"fixed_length": 10}, budget={"k": 0.1}), "cannot be combined with --qf"),
                         (dict(task=90), "task id 90 is not in libero_90")):
        with pytest.raises(ValueError, match=re.escape(message)):
            _cfg(tmp_path, **bad)


@pytest.mark.slow
def test_stored_transitions_match_tarc_core_on_a_scripted_sequence(env, backbone, tmp_path, monkeypatch):
    """Scripted L per round; the replay's (G, k, terminated, next_obs) equal eq. 3 without the cost on the
    env's own rewards, and SAC receives the stored batches unmodified together with c = 20."""
    env.resets[:] = 0
    tr = Trainer(_cfg(tmp_path, sac={"warmup": 10_000}), env=env, backbone=backbone)
    script = iter([[12, 5], [12, 15], [12, 9]])  # env 0 hits the 30-step cap inside its third hold
    real_random = tr.policy.random_decision

    def scripted(n, generator=None):
        d = real_random(n, generator)
        L = torch.tensor(next(script))
        d.action[:, -1] = (L.float() - 5) / 10 * 2 - 1  # the head's unit coordinate of L
        return tr.policy.decode(d.action)

    monkeypatch.setattr(tr.policy, "random_decision", scripted)
    holds = []
    real_run = env.run_chunks
    monkeypatch.setattr(env, "run_chunks", lambda *a: holds.append(real_run(*a)) or holds[-1])
    from tarc_core.logger import TrainLogger

    obs = env.reset()
    ep = tr._fresh_episodes(2)
    with TrainLogger(tmp_path / "tb", total=100, progress=False) as log:
        for _ in range(3):
            obs, _ = tr._round(obs, ep, log)
    stored = tr.replay.last(6)
    assert stored.steps.tolist() == [12, 5, 12, 15, 6, 9]  # env 0: 12 + 12 + 6 = the 30-step cap
    for n, hold in enumerate(holds):
        for i in range(2):
            row = 2 * n + i
            # the replay stores eq. 3 without -c (the learner subtracts the current c)
            assert stored.reward[row].item() == pytest.approx(_brute_force_R(hold.rewards[i], int(hold.steps[i]), 0.0), abs=1e-4)
            assert bool(stored.terminated[row]) == bool(hold.terminated[i])
    assert bool(holds[2].truncated[0]) and not bool(stored.terminated[4])  # timeout: stored, not terminal
    # next_obs of a decision is the obs of the env's next decision (no reset in between)
    for i in range(2):
        assert torch.equal(stored.next_obs["image"][i], stored.obs["image"][2 + i])
        assert torch.equal(stored.next_obs["state"][i], stored.obs["state"][2 + i])
    assert tr.backbone.calls >= 3 and tr.env_steps == int(stored.steps.sum())
    seen = []
    monkeypatch.setattr(tr.sac, "update", lambda batch, augment=None, cost=0.0: seen.append((batch, cost)) or {})
    tr.cfg.sac.warmup = 0  # now the next round updates: utd (1) x 2 envs batches
    with TrainLogger(tmp_path / "tb2", total=100, progress=False) as log:
        tr._round(obs, ep, log)
    assert len(seen) == 2 and all(cost == 20.0 for _, cost in seen)
    stored_all = tr.replay.last(len(tr.replay)).reward
    for r in seen[0][0].reward:  # every sampled reward is a stored one, unpenalised
        assert (stored_all == r).any()


def _scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a TensorBoard log as TensorBoard shows it (a resume's purge applied)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    ea.Reload()
    return {tag: [(e.step, e.value) for e in ea.Scalars(tag)] for tag in ea.Tags()["scalars"]}


@pytest.mark.slow
def test_train_checkpoint_eval_and_resume(env, backbone, tmp_path):
    from tarc_vla.training.checkpoint import latest_checkpoint

    # run A: 20 env steps (rounds of 2 envs x L in [5, 15] overshoot to 31), one evaluated checkpoint
    env.resets[:] = 0
    a_out = tmp_path / "a"
    calls0 = backbone.calls
    a = Trainer(_cfg(a_out), env=env, backbone=backbone)
    run_a = Run("a", "TARC c=20", 0, {})  # the study's `status` reads the run folder the trainer writes
    assert under_way(run_a, tmp_path) is None
    hist = a.train()
    a_resets = env.resets.tolist()
    assert len(hist) == 1 and backbone.calls > calls0
    ck = latest_checkpoint(a_out)
    pm = ck / "pretrained_model"
    for f in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json", "train_config.json"):
        assert (pm / f).is_file(), f
    assert json.loads((pm / "config.json").read_text())["type"] == "tarc"
    for f in ("training_step.json", "rng_state.safetensors", "actor/optimizer_state.safetensors",
              "critic/optimizer_state.safetensors", "temperature/optimizer_param_groups.json", "sac.safetensors",
              "replay.safetensors", "generators.safetensors", "trainer_state.json"):
        assert (ck / "training_state" / f).is_file(), f
    assert json.loads((ck / "training_state" / "training_step.json").read_text())["step"] == a.env_steps
    saved_cfg = json.loads((pm / "train_config.json").read_text())
    assert saved_cfg["policy"]["l_max"] == 15 and saved_cfg["sac"]["utd"] == 1 and saved_cfg["budget"]["cost"] == 20.0
    info = json.loads((ck / "eval_info.json").read_text())
    assert info["episodes"] == 2 and 0.0 <= info["success_rate"] <= 1.0
    assert info["episode_lengths"] == [30, 30] and info["episode_length"]["mean"] == 30
    assert info["pi0_calls_per_episode"] == np.mean([e["pi0_calls"] for e in info["per_episode"]])
    lengths = [L for e in info["per_episode"] for L in e["chunk_lengths"]]
    assert info["chunk_length"]["min"] == min(lengths) and info["chunk_length"]["max"] == max(lengths)
    assert 5 <= min(lengths) and max(lengths) <= 15
    for e in info["per_episode"]:
        assert set(e["chunk_length"]) == {"mean", "std", "min", "max"} and sum(e["chunk_lengths"]) >= e["env_steps"]
    assert (a_out / "tensorboard").is_dir()
    status = under_way(run_a, tmp_path)
    assert status["env_steps"] == a.env_steps and status["detail"] == (
        f"success sampled {info['success_rate']:.2f} / mode {info['deterministic_eval']['success_rate']:.2f}, "
        f"pi0 calls / episode {info['pi0_calls_per_episode']:.1f}")
    (tmp_path / "started").mkdir()  # a run that has written its config and not yet its first checkpoint
    (tmp_path / "started" / "train_config.json").write_bytes((a_out / "train_config.json").read_bytes())
    assert under_way(Run("started", "TARC c=20", 0, {}), tmp_path)["detail"] == "started 0 min ago, no checkpoint yet"

    # resume: everything the run had at its last checkpoint comes back (weights, target, Adam states,
    # temperature, replay buffer and its sampler, every generator, counters, env init-state counters)
    final = {"sac": {k: v.clone() for k, v in a.sac.state_dict().items()},
             "train": a.sac.training_state(), "replay": a.replay.state_dict(),
             "optim": {k: o.state_dict() for k, o in a.sac.optimizers.items()},
             "explore": a.explore_gen.get_state(), "augment": a.augment_gen.get_state()}
    before = _scalars(a_out / "tensorboard")
    restored_step = a.env_steps
    assert restored_step in [s for s, _ in before["train/chunk_length"]]
    saved_wall = json.loads((ck / "training_state" / "trainer_state.json").read_text())["wall_time_s"]
    assert 0 < saved_wall < a.wall_time_s  # the evaluation after saving is counted in the run's total
    (ck / "eval_info.json").unlink()  # as if the session had ended during this checkpoint's evaluation
    assert under_way(run_a, tmp_path)["detail"] == "checkpoint not yet evaluated"
    resumed = Trainer(_cfg(a_out, steps=40), resume=True, env=env, backbone=backbone)
    assert resumed.unevaluated == ck and resumed.history == [] and resumed.wall_time_s == saved_wall
    assert resumed.env_steps == a.env_steps and resumed.decisions == a.decisions and resumed.cost == a.cost
    assert resumed.next_eval == a.next_eval and resumed.env.resets.tolist() == a_resets
    for name, p in resumed.sac.state_dict().items():
        assert torch.equal(p, final["sac"][name]), name
    tr_state = resumed.sac.training_state()
    assert tr_state.keys() == final["train"].keys() and all(torch.equal(tr_state[k], final["train"][k]) for k in tr_state)
    for name, opt in resumed.sac.optimizers.items():  # Adam moments and step counts
        sd, ref = opt.state_dict(), final["optim"][name]
        assert sd["param_groups"] == ref["param_groups"] and sd["state"].keys() == ref["state"].keys()
        for i in ref["state"]:
            assert all(torch.equal(sd["state"][i][k], ref["state"][i][k]) for k in ref["state"][i]), (name, i)
    rb = resumed.replay.state_dict()
    assert len(resumed.replay) == len(a.replay) > 0 and all(torch.equal(rb[k], final["replay"][k]) for k in rb)
    assert torch.equal(resumed.explore_gen.get_state(), final["explore"])
    assert torch.equal(resumed.augment_gen.get_state(), final["augment"])
    # ... and it continues: the cut evaluation first (the same deterministic result), then more env
    # steps and one more evaluated checkpoint
    seen = []  # on_checkpoint: after the cut evaluation and after the new checkpoint, the history so far
    hist2 = resumed.train(on_checkpoint=lambda h: seen.append([c["env_steps"] for c in h]))
    assert seen == [[hist2[0]["env_steps"]], [c["env_steps"] for c in hist2]]
    assert (ck / "eval_info.json").is_file() and resumed.unevaluated is None
    assert {k: hist2[0][k] for k in ("env_steps", "success_rate", "episode_lengths", "per_episode")} == \
        {k: info[k] for k in ("env_steps", "success_rate", "episode_lengths", "per_episode")}
    assert resumed.env_steps >= 40 and len(hist2) == 2 and hist2[-1]["env_steps"] == resumed.env_steps
    assert resumed.wall_time_s > saved_wall
    assert latest_checkpoint(a_out) != ck
    # TensorBoard keeps what the first session logged at the restored step, and drops nothing before it
    after = _scalars(a_out / "tensorboard")
    at_restored = [v for s, v in after["train/chunk_length"] if s == restored_step]
    assert at_restored == [v for s, v in before["train/chunk_length"] if s == restored_step] and len(at_restored) == 1
    assert [p for p in after["train/chunk_length"] if p[0] <= restored_step] == before["train/chunk_length"]
    assert max(s for s, _ in after["train/chunk_length"]) == resumed.env_steps


@pytest.mark.slow
@pytest.mark.parametrize("compiled", [False, True], ids=["eager", "compiled"])
def test_a_resumed_run_goes_on_exactly_as_the_uninterrupted_one(env, backbone, tmp_path, compiled):
    """Training to 40 env steps in one go, and to 20 then resumed to 40, give the same learner, replay,
    lambda and evaluations: restoring the state is not enough if the checkpoint's evaluation (run after
    saving, skipped on resume) or the envs' reset consumed state that the next updates depend on. With
    compiled updates (the study's setting) the resumed learner runs a fresh compilation of the same losses."""
    budget = {"k": 0.05, "cost": 20.0}  # the dual's window and lambda go through the cut too

    def train(out, steps, resume=False):
        if resume and compiled:
            torch._dynamo.reset()  # as in a new process: nothing compiled before the cut is reused
        cfg = _cfg(out, steps=steps, budget=budget, sac={"compile": compiled})
        tr = Trainer(cfg, resume=resume, env=env, backbone=backbone)
        return tr, tr.train()

    from torch._dynamo.utils import counters

    graphs = counters["stats"]["unique_graphs"]
    env.resets[:] = 0
    whole, hist = train(tmp_path / "whole", 40)
    assert (counters["stats"]["unique_graphs"] > graphs) == compiled  # the updates ran compiled, or not at all
    env.resets[:] = 0
    train(tmp_path / "cut", 20)
    env.resets[:] = 99  # what the envs did in between must not matter: the checkpoint restores it
    resumed, hist_r = train(tmp_path / "cut", 40, resume=True)
    assert resumed.env_steps == whole.env_steps > 20 and resumed.cost == whole.cost != 20.0
    learner = resumed.sac.state_dict()
    for name, p in whole.sac.state_dict().items():
        assert torch.equal(learner[name], p), name
    rb, ref = resumed.replay.state_dict(), whole.replay.state_dict()
    assert all(torch.equal(rb[k], ref[k]) for k in ref)
    keys = ("env_steps", "success_rate", "episode_lengths", "per_episode", "cost")
    assert [{k: h[k] for k in keys} for h in hist_r] == [{k: h[k] for k in keys} for h in hist]
    assert [h["deterministic_eval"]["per_episode"] for h in hist_r] == [h["deterministic_eval"]["per_episode"] for h in hist]


@pytest.mark.slow
def test_modes_share_one_code_path(env, backbone, tmp_path, monkeypatch):
    """Soft c, hard budget (dual ascent), fixed QF, plain DSRL, full noise and prefix features: two
    decision rounds each through the same Trainer._round."""
    from tarc_core.lagrangian import DualAscent
    from tarc_core.logger import TrainLogger
    from tarc_core.smdp import decision_query_ratio

    monkeypatch.setattr(env, "max_episode_steps", 400)  # no episode ends in these few rounds
    obs = env.reset()
    w = TrainLogger(tmp_path / "tb", total=10_000, progress=False)

    def rounds(tag="x", **kw):
        nonlocal obs
        cfg = _cfg(tmp_path / tag, sac={"batch_size": 4, "warmup": 2, "replay_size": 16}, **kw)
        tr = Trainer(cfg, env=env, backbone=backbone)
        ep = tr._fresh_episodes(2)
        costs = []
        for _ in range(2):
            obs, info = tr._round(obs, ep, w)
            costs.append(tr.cost)
            assert info["pi0_batch"] == 2  # one pi0 pass serves both envs
        return tr, costs, tr.replay.last(4)

    tr, costs, last = rounds(budget={"k": 0.05, "cost": 20.0}, policy={"l_max": 50})
    dual = DualAscent(0.05, tr.cfg.budget.dual_lr, init=20.0, max_value=tr.cfg.budget.dual_max)
    t = [0, 0, int(last.steps[0]), int(last.steps[1])]
    expected = [dual.update(decision_query_ratio(torch.tensor(t[: 2 * (r + 1)]), last.steps[: 2 * (r + 1)], GAMMA))
                for r in range(2)]
    assert costs == pytest.approx(expected) and costs[0] != 20.0  # c follows eq. 4
    assert tr.sac.num_updates == 2 * 2  # utd (1) per stored transition once the 2 warm-up ones are in

    tr, costs, last = rounds(policy={"fixed_length": 7}, tag="qf")
    assert last.steps.tolist() == [7, 7, 7, 7] and costs == [20.0, 20.0]
    assert tr.policy_cfg.steering_action_dim == 32 and last.action.shape == (4, 32)  # no chunk-length head

    tr, costs, last = rounds(dsrl=True, tag="dsrl")
    assert last.steps.tolist() == [20] * 4 and last.reward.tolist() == [-1.0] * 4 and costs == [0.0, 0.0]

    tr, _, last = rounds(policy={"noise_shape": "full"}, tag="full")
    assert last.action.shape == (4, 50 * 32 + 1)

    calls = backbone.prefix_calls
    tr, _, last = rounds(policy={"encoder": "prefix"}, tag="prefix")
    assert set(last.obs) == {"features", "state"} and last.obs["features"].shape == (4, backbone.feature_dim)
    assert backbone.prefix_calls > calls
    w.close()


@pytest.mark.slow
def test_evaluation_samples_the_actor_repeatably_and_records_both_modes(env, backbone, tmp_path):
    """Sampled evaluation (DSRL's): L varies between decisions and the same seed replays the same
    episodes; the mode's L is one value (an untrained head); a checkpoint records both, each with the
    base noise it is to be compared with."""
    from tarc_vla.training.evaluation import evaluate

    tr = Trainer(_cfg(tmp_path), env=env, backbone=backbone)
    a = evaluate(tr.policy, env, 2, deterministic=False, seed=5)
    b = evaluate(tr.policy, env, 2, deterministic=False, seed=5)
    mode = evaluate(tr.policy, env, 2, deterministic=True)
    sampled_L = [L for ep in a["per_episode"] for L in ep["chunk_lengths"]]
    assert [ep["chunk_lengths"] for ep in a["per_episode"]] == [ep["chunk_lengths"] for ep in b["per_episode"]]
    assert len(set(sampled_L)) > 1 and len({L for ep in mode["per_episode"] for L in ep["chunk_lengths"]}) == 1
    assert (a["deterministic"], a["base_noise"], mode["deterministic"], mode["base_noise"]) == (False, "tanh-tiled", True, "zero")
    from tarc_core.logger import TrainLogger

    path = tmp_path / "ckpt"
    path.mkdir()
    with TrainLogger(tmp_path / "tb", total=10, progress=False) as log:
        rec = tr._evaluate(path, log)
    assert rec["deterministic"] is False and rec["deterministic_eval"]["deterministic"] is True
    assert json.loads((path / "eval_info.json").read_text())["deterministic_eval"]["base_noise"] == "zero"


def test_the_policy_metadata_records_the_rendered_camera_size(backbone, tmp_path):
    """A run rendering at 64 x 64 saves a policy whose lerobot input features say 64 x 64, not lerobot's 256."""
    from lerobot.configs import FeatureType

    from tarc_vla.env.libero_env import LiberoVecEnv

    small = LiberoVecEnv("libero_90", 57, num_envs=1, seed=0, image_size=64)
    try:
        t = Trainer(_cfg(tmp_path / "r", envs=1), env=small, backbone=backbone)
        cams = {k: f.shape for k, f in t.policy.config.input_features.items() if f.type is FeatureType.VISUAL}
        assert cams and all(shape == (3, 64, 64) for shape in cams.values()), cams
        t.close()
    finally:
        small.close()
