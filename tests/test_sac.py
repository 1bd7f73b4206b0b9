"""SAC pieces on decision transitions (tarc_core.sac, tarc_core.replay)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from tarc_core.replay import ReplayBuffer, Transition
from tarc_core.networks import EnsembleQ, SquashedNormal, TanhGaussianHead, mlp
from tarc_core.sac import SAC, SACConfig
from tarc_core.smdp import penalize, td_target

torch.set_num_threads(1)  # tiny nets: threading only adds overhead on the shared CI cores


class VecActor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, scale: float = 1.0):
        super().__init__()
        self.trunk = mlp(obs_dim, (32, 32))
        self.head = TanhGaussianHead(32, act_dim, scale)

    def forward(self, obs):
        return self.head(self.trunk(obs["x"]))


class VecCritic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, num_q: int = 4):
        super().__init__()
        self.q = EnsembleQ(obs_dim + act_dim, (32, 32), num_q)
        self.num_q = num_q

    def forward(self, obs, action, members=None):
        return self.q(torch.cat([obs["x"], action], -1), members)


def _batch(n: int, obs_dim: int = 3, act_dim: int = 2, seed: int = 0) -> Transition:
    g = torch.Generator().manual_seed(seed)
    return Transition(
        obs={"x": torch.randn(n, obs_dim, generator=g)},
        action=torch.rand(n, act_dim, generator=g) * 2 - 1,
        reward=torch.randn(n, generator=g),
        steps=torch.randint(1, 40, (n,), generator=g),
        terminated=torch.rand(n, generator=g) < 0.3,
        next_obs={"x": torch.randn(n, obs_dim, generator=g)},
    )


def test_squashed_normal_log_prob_matches_change_of_variables():
    """log pi(a) = log N(u) - sum log |d(scale tanh u)/du|, checked in float64 with torch.distributions."""
    torch.manual_seed(0)
    mean, log_std = torch.randn(64, 5), torch.randn(64, 5).clamp(-2, 1)
    scale = torch.tensor([2.5, 2.5, 2.5, 2.5, 1.0])
    a, logp = SquashedNormal(mean, log_std, scale).rsample(torch.Generator().manual_seed(1))
    eps = torch.randn(mean.shape, generator=torch.Generator().manual_seed(1)).double()
    u = mean.double() + log_std.double().exp() * eps
    ref = torch.distributions.Normal(mean.double(), log_std.double().exp()).log_prob(u)
    ref = ref - torch.log(scale.double() * (1 - torch.tanh(u) ** 2))
    assert (a.abs() <= scale).all()
    torch.testing.assert_close(a.double(), scale.double() * torch.tanh(u), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(logp.double(), ref.sum(-1), atol=1e-3, rtol=1e-5)
    # and on unsaturated samples it equals torch's own TanhTransform + AffineTransform density
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()),
        [torch.distributions.TanhTransform(), torch.distributions.AffineTransform(0.0, scale)],
    )
    ok = ((a / scale).abs() < 0.99).all(-1)
    torch.testing.assert_close(logp[ok], dist.log_prob(a).sum(-1)[ok], atol=2e-3, rtol=1e-4)


def test_ensemble_members_are_independent_mlps():
    torch.manual_seed(0)
    q = EnsembleQ(6, (8, 8), num_q=3, layer_norm=True)
    x = torch.randn(5, 6)
    out = q(x)
    assert out.shape == (3, 5)
    with torch.no_grad():  # give each member its own LayerNorm gain/bias
        for norm in q.norms:
            norm.weight.normal_()
            norm.bias.normal_()
        out = q(x)
    for e in range(3):  # member e by hand, with torch's own LayerNorm
        h = x
        for lin, norm in zip(q.linears, q.norms):
            ln = torch.nn.functional.layer_norm(h @ lin.weight[e] + lin.bias[e].squeeze(0), (lin.weight.shape[-1],),
                                                norm.weight[e, 0], norm.bias[e, 0])
            h = torch.relu(ln)
        torch.testing.assert_close(out[e], (h @ q.out.weight[e] + q.out.bias[e]).squeeze(-1))
    assert not torch.allclose(out[0], out[1])


def test_critic_target_is_semi_markov_td_target_with_the_query_cost():
    """y = (G - c) + gamma^k (1 - terminated) mean_E Q'(s', a' ~ pi(s')), no entropy term (DSRL)."""
    torch.manual_seed(0)
    actor, critic = VecActor(3, 2), VecCritic(3, 2)
    sac = SAC(actor, critic, action_dim=2, cfg=SACConfig(gamma=0.97), seed=5)
    batch, c = _batch(16), 2.5
    stored = batch.reward.clone()
    y = sac.critic_target(batch, cost=c)
    assert torch.equal(batch.reward, stored)  # the sampled batch is not modified
    g = torch.Generator().manual_seed(5)
    a_next, _ = actor(batch.next_obs).rsample(g)
    next_q = sac.target_critic(batch.next_obs, a_next).mean(0)
    expected = (batch.reward - c) + 0.97 ** batch.steps.float() * (~batch.terminated).float() * next_q
    torch.testing.assert_close(y, expected)
    torch.testing.assert_close(y, td_target(penalize(batch.reward, 1.0, c), batch.steps, batch.terminated, next_q, 0.97))
    # terminal rows do not bootstrap; a k-step hold is discounted gamma^k, not gamma
    term = batch.terminated
    torch.testing.assert_close(y[term], batch.reward[term] - c)
    assert not torch.allclose(y[~term], batch.reward[~term] - c + 0.97 * next_q[~term])


def test_update_with_cost_equals_update_on_a_penalised_batch():
    """Pricing the query in the learner gives bit-identical updates to subtracting c from the batch."""
    def make():
        torch.manual_seed(1)
        return SAC(VecActor(3, 2), VecCritic(3, 2), action_dim=2, cfg=SACConfig(batch_size=8), seed=3)

    a, b = make(), make()
    for s in range(3):
        batch = _batch(8, seed=s)
        penalised = Transition(obs=batch.obs, action=batch.action, reward=batch.reward - 20.0, steps=batch.steps,
                               terminated=batch.terminated, next_obs=batch.next_obs)
        assert a.update(batch, cost=20.0) == b.update(penalised)
    assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values()))


def test_sac_learns_a_contextual_bandit():
    """One-decision episodes (terminated): Q -> R and the actor moves to the best action per context."""
    torch.manual_seed(0)
    actor, critic = VecActor(1, 1), VecCritic(1, 1, num_q=2)
    cfg = SACConfig(actor_lr=3e-3, critic_lr=3e-3, temperature_lr=3e-3, init_temperature=0.05, batch_size=128)
    sac = SAC(actor, critic, action_dim=1, cfg=cfg, seed=0)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2048, 1, generator=g) * 2 - 1
    a = torch.rand(2048, 1, generator=g) * 2 - 1
    target_a = 0.6 * x  # best action depends on the context
    r = -((a - target_a) ** 2).squeeze(-1) * 4
    buf = ReplayBuffer(4096, {"x": ((1,), torch.float32)}, action_dim=1, seed=0)
    buf.add({"x": x}, a, r, torch.ones(2048, dtype=torch.long), torch.ones(2048, dtype=torch.bool), {"x": x})
    for _ in range(600):
        sac.update(buf.sample(cfg.batch_size))
    xs = torch.tensor([[-0.8], [0.0], [0.8]])
    with torch.no_grad():
        best = actor({"x": xs}).mode()
    torch.testing.assert_close(best, 0.6 * xs, atol=0.15, rtol=0)


def test_replay_ring_buffer_and_exact_restore():
    spec = {"img": ((3, 4, 4), torch.uint8), "s": ((2,), torch.float32)}
    buf = ReplayBuffer(10, spec, action_dim=3, seed=7)

    def obs(n, base):
        return {"img": torch.full((n, 3, 4, 4), base, dtype=torch.uint8), "s": torch.full((n, 2), float(base))}

    for i in range(4):  # 12 > capacity: wraps around
        n = 3
        buf.add(obs(n, i), torch.full((n, 3), float(i)), torch.full((n,), float(i)), torch.full((n,), i + 1),
                torch.zeros(n, dtype=torch.bool), obs(n, i + 1))
    assert len(buf) == 10 and buf.total_added == 12
    last = buf.last(3)
    assert last.reward.tolist() == [3.0, 3.0, 3.0] and last.steps.tolist() == [4, 4, 4]
    assert last.obs["img"].dtype == torch.uint8
    oldest = buf.last(10)
    assert oldest.reward.tolist() == [0.0] + [1.0] * 3 + [2.0] * 3 + [3.0] * 3  # two of the first batch overwritten

    state = buf.state_dict()
    restored = ReplayBuffer(10, spec, action_dim=3, seed=0)
    restored.load_state_dict(state)
    for _ in range(3):
        a, b = buf.sample(8), restored.sample(8)
        assert torch.equal(a.action, b.action) and torch.equal(a.next_obs["img"], b.next_obs["img"])
    # both keep writing to the same slot
    for bb in (buf, restored):
        bb.add(obs(1, 9), torch.zeros(1, 3), torch.tensor([9.0]), torch.tensor([1]), torch.tensor([True]), obs(1, 9))
    assert torch.equal(buf.last(10).reward, restored.last(10).reward)


def test_sac_training_state_resumes_exactly_from_disk(tmp_path):
    """Weights, lerobot's optimiser files and the training-state tensors written to disk and read back
    into a fresh learner: it continues with exactly the updates of the original."""
    from lerobot.optim import load_optimizer_state, save_optimizer_state
    from safetensors.torch import load_file, save_file

    def make():
        torch.manual_seed(1)
        return SAC(VecActor(3, 2), VecCritic(3, 2), action_dim=2, cfg=SACConfig(batch_size=8), seed=3)

    a = make()
    batches = [_batch(8, seed=s) for s in range(6)]
    for b in batches[:3]:
        a.update(b, cost=1.5)
    save_file({k: v.contiguous() for k, v in a.actor.state_dict().items()}, str(tmp_path / "actor.safetensors"))
    save_file({k: v.contiguous() for k, v in a.critic.state_dict().items()}, str(tmp_path / "critic.safetensors"))
    save_optimizer_state(a.optimizers, tmp_path)
    save_file(a.training_state(), str(tmp_path / "sac.safetensors"))
    b_sac = make()
    b_sac.actor.load_state_dict(load_file(str(tmp_path / "actor.safetensors")))
    b_sac.critic.load_state_dict(load_file(str(tmp_path / "critic.safetensors")))
    load_optimizer_state(b_sac.optimizers, tmp_path)
    b_sac.load_training_state(load_file(str(tmp_path / "sac.safetensors")))
    assert b_sac.num_updates == 3
    for bt in batches[3:]:
        ma, mb = a.update(bt, cost=1.5), b_sac.update(bt, cost=1.5)
        assert ma == mb
    for p, q in zip(a.state_dict().values(), b_sac.state_dict().values()):
        assert torch.equal(p, q)


def test_temperature_follows_the_default_target_entropy():
    """With the default target entropy -dim/2 the temperature falls while the policy's entropy is above it."""
    torch.manual_seed(0)
    sac = SAC(VecActor(3, 8), VecCritic(3, 8), action_dim=8, seed=0)
    assert math.isclose(float(sac.alpha.detach()), 1.0)
    out = sac.update(_batch(32, act_dim=8))
    assert out["entropy"] > -4.0 and out["alpha"] < 1.0  # entropy above -8/2: alpha steps down


@pytest.mark.parametrize("kw, message", [(dict(critic_reduction="max"), "critic_reduction"),
                                         (dict(gamma=1.5), "gamma"), (dict(utd=0), "utd must be a positive integer"),
                                         (dict(compile="yes"), "--compile must be true or false, got 'yes'")])
def test_bad_settings_are_one_line_errors(kw, message):
    with pytest.raises(ValueError, match=message):
        SACConfig(**kw)


# ------------------------------------------------------------------ the compiled learner and batched sampling
def test_update_draws_before_its_losses_in_the_generator_order_of_the_targets():
    """The draws made up front (next action, pair members, actor) are the ones critic_target makes itself."""
    def make():
        torch.manual_seed(1)
        return SAC(VecActor(3, 2), VecCritic(3, 2, num_q=4), action_dim=2, cfg=SACConfig(critic_reduction="pair"),
                   seed=4)

    a, b = make(), make()
    batch = _batch(16)
    y = a.critic_target(batch, cost=1.0)  # draws a' and then the members from the generator
    next_eps, members, eps = b._draws(16, torch.device("cpu"))
    torch.testing.assert_close(b.critic_target(batch, 1.0, next_eps, members), y, rtol=0, atol=0)
    g = torch.Generator().manual_seed(4)  # and the actor's draw comes third
    torch.randn(16, 2, generator=g), torch.randperm(4, generator=g)
    assert torch.equal(eps, torch.randn(16, 2, generator=g))


@pytest.mark.slow
@pytest.mark.parametrize("reduction", ["mean", "pair"])
def test_compiled_updates_agree_with_eager_ones(reduction):
    """Compiled losses (one graph each, no recompilation when c changes) give the eager updates up to float
    reassociation: the same statistics to ~1e-5 and parameters within a few Adam steps' rounding."""
    from torch._dynamo.utils import counters

    def make(compiled: bool) -> SAC:
        torch.manual_seed(2)
        cfg = SACConfig(batch_size=32, critic_reduction=reduction, compile=compiled)
        return SAC(VecActor(3, 2), VecCritic(3, 2, num_q=4), action_dim=2, cfg=cfg, seed=6)

    torch._dynamo.reset()
    counters.clear()
    eager, compiled = make(False), make(True)
    assert compiled._critic_loss is not compiled.critic_loss  # the compiled wrappers are what update runs
    for s, cost in enumerate((20.0, 3.7, 0.0)):
        batch = _batch(32, seed=s)
        me, mc = eager.update(batch, cost=cost), compiled.update(batch, cost=cost)
        assert me.keys() == mc.keys()
        for key in me:
            torch.testing.assert_close(mc[key], me[key], rtol=1e-4, atol=1e-5)
        if s == 0:
            graphs = counters["stats"]["unique_graphs"]
    assert graphs >= 2 and counters["stats"]["unique_graphs"] == graphs  # compiled once, not per cost
    for (name, p), q in zip(eager.state_dict().items(), compiled.state_dict().values()):
        torch.testing.assert_close(q, p, rtol=0, atol=3 * 3e-4 * 1e-2, msg=name)  # << one Adam step (lr 3e-4)


def test_sample_batches_are_successive_samples_drawn_at_once():
    spec = {"x": ((3,), torch.float32)}

    def filled() -> ReplayBuffer:
        buf = ReplayBuffer(50, spec, action_dim=2, seed=9)
        b = _batch(40)
        buf.add(b.obs, b.action, b.reward, b.steps, b.terminated, b.next_obs)
        return buf

    one, many = filled(), filled()
    expected = [one.sample(8) for _ in range(3)]
    got = many.sample_batches(3, 8, device="cpu")
    assert len(got) == 3
    for e, g in zip(expected, got):
        assert torch.equal(e.obs["x"], g.obs["x"]) and torch.equal(e.next_obs["x"], g.next_obs["x"])
        assert torch.equal(e.action, g.action) and torch.equal(e.reward, g.reward)
        assert torch.equal(e.steps, g.steps) and torch.equal(e.terminated, g.terminated)
    assert torch.equal(one.generator.get_state(), many.generator.get_state())  # the stream goes on alike
