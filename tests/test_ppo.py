"""PPO on the semi-Markov problem: the loss, the duration head, the query cost applied by the learner,
dual ascent in the loop, exact resume, and TARC reaching fixed-rate PPO's reward with fewer queries."""

import math

import pytest
import torch
from torch.distributions import Categorical, Normal

from tarc_core.modules import ActorCritic
from robots.common.rollout import first_episodes
from tarc_core.ppo import PPOConfig, PPORunner, compute_ppo_loss, load_policy
from tarc_core.ppo.storage import final_index
from tarc_core.wrappers import TimeAdaptiveVecEnv
from tests.test_core_envs import PointMassVecEnv


def _small_cfg(**kw):
    base = dict(num_envs=8, batch_size=8, num_minibatches=2, unroll_length=5, num_updates_per_batch=2,
                gamma=0.95, policy_hidden=(16, 16), critic_hidden=(16, 16), learning_rate=1e-3, seed=3)
    base.update(kw)
    return PPOConfig(**base)


def _env(cfg, max_hold=4, fixed_hold=None, privileged=False, seed=0):
    inner = PointMassVecEnv(num_envs=cfg.num_envs, max_episode_steps=30, privileged=privileged, seed=seed)
    return TimeAdaptiveVecEnv(inner, max_hold=max_hold, gamma=cfg.gamma, fixed_hold=fixed_hold)


def test_one_training_step_follows_brax_batch_semantics():
    """batch_size * num_minibatches / num_envs unrolls of every env (here 2 of 5 decisions for 8 envs), then
    minibatches of batch_size whole sequences."""
    cfg = _small_cfg()
    runner = PPORunner(_env(cfg), cfg, progress=False)
    runner._start()
    storage = runner._rollout(cost=0.0)
    assert cfg.unrolls_per_training_step == 2
    assert storage.data["obs"].shape[:2] == (cfg.unroll_length, cfg.num_envs * 2)
    sizes = [mb["obs"].shape[1] for mb in storage.minibatches(cfg.num_minibatches, cfg.batch_size,
                                                              torch.Generator().manual_seed(0), torch.device("cpu"))]
    assert sizes == [cfg.batch_size] * cfg.num_minibatches


def test_learner_subtracts_the_query_cost_once():
    """The wrapper returns the unpenalised eq.-3 sum; the stored reward is that sum minus c per decision."""
    cfg = _small_cfg(cost=0.25)
    a = PPORunner(_env(cfg), cfg, progress=False)
    b = PPORunner(_env(cfg), cfg, progress=False)
    a._start(), b._start()
    ra, rb = a._rollout(cost=0.25), b._rollout(cost=0.0)
    torch.testing.assert_close(ra.data["reward"], rb.data["reward"] - 0.25)
    torch.testing.assert_close(ra.episodes["return_penalized"],
                               rb.episodes["return"] - 0.25 * rb.episodes["queries"].to(torch.float32))


def test_ppo_loss_is_pure_and_clips_the_ratio():
    """compute_ppo_loss touches nothing but its inputs; with logp far from the behaviour's the clipped
    fraction is 1 and the policy gradient through the ratio vanishes."""
    torch.manual_seed(0)
    cfg = _small_cfg()
    ac = ActorCritic(obs_dim=3, action_dim=2, num_durations=4, policy_hidden=(8,), critic_hidden=(8,))
    U, B = 5, 6
    obs = torch.randn(U, B, 3)
    u, idx, logp = ac.sample(obs.reshape(-1, 3), torch.Generator().manual_seed(1))
    mb = dict(obs=obs, critic_obs=obs, next_critic_obs=torch.randn(U, B, 3), u=u.reshape(U, B, 2),
              idx=idx.reshape(U, B), logp=logp.reshape(U, B).detach(), reward=torch.randn(U, B),
              steps=torch.randint(1, 5, (U, B)), terminated=torch.zeros(U, B, dtype=torch.bool),
              truncated=torch.zeros(U, B, dtype=torch.bool))
    mb["final_index"] = final_index(mb["terminated"] | mb["truncated"])
    before = {k: v.clone() for k, v in mb.items()}
    loss, stats = compute_ppo_loss(ac, mb, cfg)
    assert all(torch.equal(before[k], mb[k]) for k in mb)
    assert abs(float(stats["approx_kl"])) < 1e-6 and float(stats["clip_fraction"]) == 0.0
    far = dict(mb, logp=mb["logp"] - 5.0)  # ratio = e^5, far outside 1 +- eps
    _, stats_far = compute_ppo_loss(ac, far, cfg)
    assert float(stats_far["clip_fraction"]) == 1.0
    assert torch.isfinite(loss)


@pytest.mark.parametrize("kw, msg", [
    (dict(budget=1.5), r"budget \(K\) must be in \(0, 1\]"),
    (dict(num_envs=3), r"must be a multiple of num_envs \(3\)"),
    (dict(gamma=0.0), r"gamma must be in \(0, 1\]"),
    (dict(activation="gelu"), "activation must be one of"),
])
def test_bad_config_is_one_clear_error(kw, msg):
    with pytest.raises(ValueError, match=msg):
        _small_cfg(**kw)


def test_runner_rejects_mismatched_env():
    cfg = _small_cfg()
    env = TimeAdaptiveVecEnv(PointMassVecEnv(num_envs=8), max_hold=4, gamma=0.9)
    with pytest.raises(ValueError, match=r"env.gamma \(0.9\) must equal PPOConfig.gamma \(0.95\)"):
        PPORunner(env, cfg)


def test_joint_log_prob_and_entropy_of_both_heads():
    torch.manual_seed(0)
    ac = ActorCritic(obs_dim=3, action_dim=2, num_durations=5, policy_hidden=(8,), critic_hidden=(8,))
    obs = torch.randn(7, 3)
    u, idx, logp = ac.sample(obs, torch.Generator().manual_seed(0))
    assert u.shape == (7, 2) and idx.shape == (7,) and int(idx.min()) >= 0 and int(idx.max()) <= 4
    out = ac.actor(ac.obs_norm(obs))
    normal = Normal(out[:, :2], ac.log_std.exp())
    cat = Categorical(logits=out[:, 2:])
    torch.testing.assert_close(logp, normal.log_prob(u).sum(-1) + cat.log_prob(idx))
    lp, ent = ac.evaluate(obs, u, idx)
    torch.testing.assert_close(lp, logp)
    torch.testing.assert_close(ent, normal.entropy().sum(-1) + cat.entropy())
    u_det, dur = ac.act(obs)
    assert torch.all((dur >= 1) & (dur <= 5)) and torch.all(u_det.abs() <= 1)
    fixed = ActorCritic(obs_dim=3, action_dim=2, num_durations=1, policy_hidden=(8,), critic_hidden=(8,))
    assert fixed.actor[-1].out_features == 2  # no duration head for the fixed-rate baseline
    assert torch.all(fixed.act(obs)[1] == 1)


def test_separate_hold_net_keeps_the_holds_gradients_out_of_the_action_trunk():
    torch.manual_seed(0)
    obs, idx = torch.randn(7, 3), torch.randint(0, 4, (7,))
    shared = ActorCritic(obs_dim=3, action_dim=2, num_durations=4, policy_hidden=(8,), critic_hidden=(8,))
    own = ActorCritic(obs_dim=3, action_dim=2, num_durations=4, policy_hidden=(8,), critic_hidden=(8,),
                      separate_hold_net=True)
    assert own.actor[-1].out_features == 2 and own.hold_net[-1].out_features == 4
    for ac, reaches_trunk in ((shared, True), (own, False)):
        ac._heads(obs)[2].gather(-1, idx.unsqueeze(-1)).sum().backward()  # the hold's log-probability alone
        grad = ac.actor[0].weight.grad
        assert (grad is not None and bool(grad.abs().sum() > 0)) == reaches_trunk
    assert own.hold_net[0].weight.grad.abs().sum() > 0
    # the same log-probability, entropy and deployment paths as the shared head
    u, i, logp = own.sample(obs, torch.Generator().manual_seed(0))
    lp, ent = own.evaluate(obs, u, i)
    cat = Categorical(logits=own.hold_net(own.obs_norm(obs)))
    torch.testing.assert_close(lp, Normal(own.actor(own.obs_norm(obs)), own.log_std.exp()).log_prob(u).sum(-1)
                               + cat.log_prob(i))
    torch.testing.assert_close(ent, Normal(torch.zeros(2), own.log_std.exp()).entropy().sum() + cat.entropy())
    own.start_at_hold(4, 0.9)
    assert torch.allclose(own._heads(obs)[2].exp()[:, 3], torch.full((7,), 0.9), atol=0.01)
    with pytest.raises(ValueError, match="separate_hold_net needs a duration head"):
        ActorCritic(obs_dim=3, action_dim=2, num_durations=1, separate_hold_net=True)


def test_checkpoints_from_before_the_separate_hold_net_resume(tmp_path):
    cfg = _small_cfg(checkpoint_interval=0)
    PPORunner(_env(cfg), cfg, out_dir=tmp_path, progress=False).learn(1)
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    del state["model_args"]["separate_hold_net"]  # as written before the option existed
    del state["config"]["separate_hold_net"]
    torch.save(state, tmp_path / "checkpoint.pt")
    resumed = PPORunner.from_checkpoint(tmp_path, _env(cfg), progress=False)
    assert resumed.iteration == 1 and resumed.policy.hold_net is None
    policy, _ = load_policy(tmp_path)
    assert policy.hold_net is None
    with pytest.raises(ValueError, match="separate_hold_net needs a duration head"):
        PPORunner(_env(cfg, fixed_hold=2), _small_cfg(separate_hold_net=True))


def test_dual_ascent_sets_the_cost_of_the_next_batch():
    cfg = _small_cfg(budget=0.1, cost=0.3, dual_lr=0.5)  # the soft cost plays no part with a budget
    env = _env(cfg, max_hold=4)
    runner = PPORunner(env, cfg, progress=False)
    hist = runner.learn(1)  # one training step
    assert hist[-1]["query_ratio"] > 0.1  # an untrained policy queries more often than K
    assert runner.cost == runner.dual.value == pytest.approx(0.5 * (hist[-1]["query_ratio"] - 0.1))
    hist = runner.learn(hist[-1]["env_steps"] + 1)
    assert hist[-1]["cost"] == hist[-2]["next_cost"] and runner.cost > hist[-2]["next_cost"]
    assert not hasattr(env, "cost")  # the env never sees c


def test_dual_ascent_starts_from_dual_init():
    """lambda starts at ``dual_init`` (default 0, not the soft cost): the first batch is free of c."""
    for init, first in ((None, 0.0), (0.2, 0.2)):
        cfg = _small_cfg(budget=0.1, cost=0.3, **({} if init is None else {"dual_init": init}))
        runner = PPORunner(_env(cfg, max_hold=4), cfg, progress=False)
        assert runner.cost == first
        assert runner.learn(1)[-1]["cost"] == first
    with pytest.raises(ValueError, match="dual_init"):
        _small_cfg(budget=0.1, dual_init=-1.0)


def _state_equal(a, b):
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_state_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_state_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def test_resume_is_bit_exact(tmp_path):
    """train N + resume M == train N + M: networks, optimiser, normalisers, lambda, RNG, env, history."""
    torch.set_num_threads(1)
    cfg = _small_cfg(budget=0.3, asymmetric_critic=True, checkpoint_interval=1)
    full = PPORunner(_env(cfg, privileged=True), cfg, progress=False)
    hist = full.learn(1)
    hist = full.learn(hist[-1]["env_steps"] + 1)
    t1 = hist[-1]["env_steps"]
    full.learn(t1 + 1)
    full.learn(full.env_steps + 1)  # 4 training steps in all
    assert full.iteration == 4

    part = PPORunner(_env(cfg, privileged=True), cfg, out_dir=tmp_path / "run", progress=False)
    part.learn(t1)
    assert part.iteration == 2 and (tmp_path / "run" / "checkpoint.pt").is_file()
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp_path / "run").iterdir())
    resumed = PPORunner.from_checkpoint(tmp_path / "run", _env(cfg, privileged=True), progress=False)
    resumed.learn(full.env_steps)
    assert resumed.iteration == 4 and resumed.env_steps == full.env_steps
    a, b = full.state_dict(), resumed.state_dict()
    for key in ("policy", "optimizer", "dual", "rng", "obs", "critic_obs", "wrapper", "env"):
        assert _state_equal(a[key], b[key]), key
    hist_a = [{k: v for k, v in m.items() if k != "fps"} for m in a["history"]]
    hist_b = [{k: v for k, v in m.items() if k != "fps"} for m in b["history"]]
    assert _state_equal(hist_a, hist_b)
    policy, cfg2 = load_policy(tmp_path / "run")
    assert cfg2 == cfg and policy.critic_norm is not None and float(policy.obs_norm.count) > 0


def _as_if_trained_on_a_gpu(path):
    """Rewrite a CPU checkpoint as a CUDA learner writes it: its config names the device and its minibatch
    generator's state is a CUDA one (16 bytes, not the CPU's Mersenne Twister)."""
    state = torch.load(path, weights_only=True)
    state["config"]["device"] = "cuda"
    state["rng"]["generator"] = torch.zeros(16, dtype=torch.uint8)
    torch.save(state, path)


def test_a_resume_may_change_the_target_and_the_learner_device_but_not_the_method(tmp_path):
    torch.set_num_threads(1)
    cfg = _small_cfg(checkpoint_interval=0)
    PPORunner(_env(cfg), cfg, out_dir=tmp_path, progress=False).learn(1)
    with pytest.raises(ValueError, match="cannot change gamma, learning_rate when resuming; allowed: "
                                         "total_env_steps, compile_update, checkpoint_interval, device"):
        PPORunner.from_checkpoint(tmp_path, _env(cfg), progress=False, gamma=0.9, learning_rate=1.0)
    again = PPORunner.from_checkpoint(tmp_path, _env(cfg), progress=False, total_env_steps=123)
    assert again.cfg.total_env_steps == 123 and again.cfg.gamma == cfg.gamma
    # a run whose learner was on a GPU continues on the CPU: the weights and the env carry over exactly,
    # the minibatch order draws a new stream (a CUDA generator's state cannot seed a CPU one)
    _as_if_trained_on_a_gpu(tmp_path / "checkpoint.pt")
    moved = PPORunner.from_checkpoint(tmp_path, _env(cfg), progress=False, device="cpu")
    same = PPORunner.from_checkpoint(tmp_path, _env(cfg), progress=False, device="cpu")
    assert moved.device.type == "cpu" and moved.iteration == 1
    assert torch.equal(moved.generator.get_state(), same.generator.get_state())
    assert not torch.equal(moved.generator.get_state(), torch.Generator().manual_seed(cfg.seed).get_state())
    moved.learn(moved.env_steps + 1)
    assert moved.iteration == 2


@pytest.mark.slow
def test_duration_head_matches_fixed_rate_reward_with_fewer_queries():
    """PPO with the duration head (TARC, i = 5, c = 0.1) and fixed-rate PPO (every step), same
    100k env-step budget, seed 0, evaluated deterministically on 128 fresh episodes. TARC must reach the
    fixed-rate return within the paper's 5 % equivalence margin while using under half the queries.
    Measured (seeds 0-2): fixed 45.4 return / 1000 queries per 1000 steps; TARC 44.9-45.0 / 260."""
    torch.set_num_threads(1)
    results = {}
    for name, max_hold, fixed, cost in (("fixed", 1, 1, 0.0), ("tarc", 5, None, 0.1)):
        cfg = PPOConfig(num_envs=32, batch_size=32, num_minibatches=4, unroll_length=10, gamma=0.95,
                        policy_hidden=(32, 32), critic_hidden=(64, 64), learning_rate=1e-3, cost=cost, seed=0)
        make = lambda seed, n: TimeAdaptiveVecEnv(  # noqa: E731
            PointMassVecEnv(num_envs=n, max_episode_steps=50, seed=seed), max_hold=max_hold, gamma=cfg.gamma,
            fixed_hold=fixed)
        runner = PPORunner(make(0, 32), cfg, progress=False)
        runner.learn(100_000)
        ev = first_episodes(runner.policy, make(1000, 128), seed=1000)
        results[name] = (float(ev.episode_return.mean()),
                         1000 * float(ev.episode_queries.sum() / ev.episode_length.sum()))
    print("\nPPO point mass (return, queries/1000 steps):", results)
    (r_fix, q_fix), (r_tarc, q_tarc) = results["fixed"], results["tarc"]
    assert q_fix == 1000.0
    assert r_fix > 40.0  # the baseline itself solved the task (an untrained policy scores 24.4)
    assert r_tarc >= 0.95 * r_fix
    assert q_tarc < 0.5 * q_fix


def test_previous_format_checkpoint_upgrades_and_resumes_exactly(tmp_path):
    """A tarc-ppo-v1 file (env state under "__state_dict__", the cost kept in the wrapper) resumes like v2."""
    torch.set_num_threads(1)
    cfg = _small_cfg(checkpoint_interval=0)
    run = PPORunner(_env(cfg), cfg, progress=False)
    run.learn(1)
    v2 = run.state_dict()
    v1 = {**v2, "format": "tarc-ppo-v1", "env": {"__state_dict__": v2["env"]}, "wrapper": {**v2["wrapper"], "cost": 0.1}}
    torch.save(v1, tmp_path / "checkpoint.pt")
    a = PPORunner.from_checkpoint(tmp_path, _env(cfg), progress=False)
    b = PPORunner(_env(cfg), cfg, progress=False)
    b.load_state_dict(v2)
    a.learn(a.env_steps + 1), b.learn(b.env_steps + 1)
    assert _state_equal(a.state_dict()["policy"], b.state_dict()["policy"])
    policy, _ = load_policy(tmp_path)
    assert policy.obs_dim == run.policy.obs_dim
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a tarc-ppo-v2 checkpoint"):
        load_policy(tmp_path / "other.pt")


@pytest.mark.parametrize("privileged", [False, True])
def test_one_critic_pass_gives_the_next_values_of_two_passes(privileged):
    """Inside a stored sequence the next observation is the next row's unless the episode ended, so the
    loss's single critic pass yields V(s_{n+1}) equal (up to float rounding) to a pass over next_critic_obs."""
    from tarc_core.ppo.algorithm import _state_and_next_values

    cfg = _small_cfg(asymmetric_critic=privileged)
    runner = PPORunner(_env(cfg, privileged=privileged), cfg, progress=False)
    runner._start()
    for _ in range(3):  # episodes of 30 steps end inside these sequences
        d = runner._rollout(cost=0.1).data
    done = d["terminated"] | d["truncated"]
    assert bool(done.any()) and bool((~done).any())
    keep = ~done[:-1]
    assert torch.equal(d["next_critic_obs"][:-1][keep], d["critic_obs"][1:][keep])
    values, next_values = _state_and_next_values(runner.policy, {**d, "final_index": final_index(done)})
    with torch.no_grad():
        torch.testing.assert_close(values, runner.policy.value(d["critic_obs"]))
        torch.testing.assert_close(next_values, runner.policy.value(d["next_critic_obs"]))
    assert values.requires_grad and not next_values.requires_grad


def test_final_index_pads_to_a_fixed_capacity():
    """The ended decisions' flat positions, padded with one-past-the-end to a power of two >= 64, so the
    loss gathers a fixed number of final observations whatever the minibatch holds."""
    done = torch.zeros(5, 6, dtype=torch.bool)
    done[1, 2] = done[4, 0] = True
    idx = final_index(done)
    assert idx.shape == (64,) and idx[:2].tolist() == [8, 24] and bool((idx[2:] == 30).all())
    assert final_index(torch.ones(10, 10, dtype=torch.bool)).shape == (128,)
    with pytest.raises(ValueError, match="exceed the capacity 64"):
        final_index(torch.ones(10, 10, dtype=torch.bool), capacity=64)


@pytest.mark.slow
@pytest.mark.parametrize("max_hold, privileged", [(4, False), (1, True)])
def test_compiled_update_matches_the_eager_one(max_hold, privileged):
    """``compile_update`` runs the same minibatch steps through torch.compile: after two training steps the
    parameters and logged losses agree with eager PPO up to the fused kernels' rounding."""
    runs = []
    for compiled in (False, True):
        cfg = _small_cfg(compile_update=compiled, asymmetric_critic=privileged)
        runner = PPORunner(_env(cfg, max_hold=max_hold, privileged=privileged), cfg, progress=False)
        runner.learn(2 * cfg.decisions_per_training_step)
        runs.append(runner)
    eager, comp = runs
    for (name, a), b in zip(eager.policy.state_dict().items(), comp.policy.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=name)
    for key in ("policy_loss", "value_loss", "entropy"):
        assert math.isclose(eager.history[-1][key], comp.history[-1][key], rel_tol=1e-3, abs_tol=1e-5)
    # the compiled step (one graph: torch.func gradient, clip, Adam) keeps torch.optim.Adam's state in its format
    opt_e, opt_c = eager.optimizer.state_dict(), comp.optimizer.state_dict()
    assert opt_e["param_groups"] == opt_c["param_groups"] and opt_e["state"].keys() == opt_c["state"].keys()
    n_steps = comp.iteration * cfg.num_updates_per_batch * cfg.num_minibatches
    for i, st in opt_e["state"].items():
        assert st.keys() == opt_c["state"][i].keys() and float(opt_c["state"][i]["step"]) == n_steps
        assert torch.equal(st["step"], opt_c["state"][i]["step"])
        assert opt_c["state"][i]["step"].dtype == st["step"].dtype
        for k in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(st[k], opt_c["state"][i][k], rtol=1e-3, atol=1e-7, msg=f"{i} {k}")


def test_compiled_update_resumes_into_the_eager_one(tmp_path):
    """A checkpoint of the compiled update (its Adam state written into torch.optim's) resumes eagerly: the
    eager runner continues from the same optimizer state, so the next training step matches a compiled one."""
    cfg = _small_cfg(compile_update=True)
    runner = PPORunner(_env(cfg), cfg, out_dir=tmp_path, progress=False)
    runner.learn(cfg.decisions_per_training_step)
    eager = PPORunner.from_checkpoint(tmp_path / "checkpoint.pt", _env(cfg), progress=False)
    eager.cfg.compile_update = False
    runner.learn(2 * cfg.decisions_per_training_step)
    eager.learn(2 * cfg.decisions_per_training_step)
    for (name, a), b in zip(runner.policy.state_dict().items(), eager.policy.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=name)


def test_compiled_update_serves_every_final_index_capacity_with_one_graph(monkeypatch):
    """final_index's padded size follows the number of ended episodes; the compiled step treats it as a dynamic
    size, so a new capacity reuses the graph instead of recompiling the whole step (a minute for the RC car)."""
    from torch._dynamo.utils import counters

    from tarc_core.ppo import storage

    cfg = _small_cfg(compile_update=True)
    runner = PPORunner(_env(cfg), cfg, progress=False)
    runner.learn(cfg.decisions_per_training_step)
    graphs = counters["stats"]["unique_graphs"]
    real = storage.capacity_for
    monkeypatch.setattr(storage, "capacity_for", lambda count: 4 * real(count))
    runner.learn(runner.env_steps + 1)
    assert counters["stats"]["unique_graphs"] == graphs
