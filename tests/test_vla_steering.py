"""The steering learner's fixes: noise laws shared by base-eval and the actor, the chunk head's own
entropy control, the pessimistic critic reductions, and the reward formulation on a scripted hold
sequence (an untrained critic must not prefer short chunks)."""

import math

import numpy as np
import pytest
import torch

from tarc_core.replay import Transition
from tarc_core.sac import SAC, EntropyGroup, SACConfig
from tarc_vla.policy.configuration_tarc import TarcConfig
from tarc_vla.policy.modeling_tarc import TarcPolicy, length_to_unit
from tarc_vla.policy.noise import NOISES, draw_noise
from tarc_vla.training.config import TrainConfig
from tarc_vla.training.trainer import entropy_groups, semi_markov_transition


def _policy(**kw) -> TarcPolicy:
    cfg = TarcConfig(base="tiny", encoder="prefix", device="cpu", **kw)
    cfg.prefix_dim = 16
    torch.manual_seed(0)
    return TarcPolicy(cfg)


def _obs(n: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(n, 8, generator=g), "features": torch.randn(n, 16, generator=g)}


# ------------------------------------------------------------------ noise laws
def test_noise_laws_have_the_shape_and_spread_the_actor_uses():
    g = torch.Generator().manual_seed(0)
    for kind in NOISES:
        x = draw_noise(kind, 400, 50, 32, g, magnitude=1.0, std=1.0)
        assert x.shape == (400, 50, 32)
        tiled = kind.endswith("tiled")
        assert torch.equal(x[:, :1].expand_as(x), x) == (tiled or kind == "zero")
    assert torch.count_nonzero(draw_noise("zero", 3, 50, 32)) == 0
    assert draw_noise("tanh-tiled", 2000, 50, 32, g).abs().max() < 1.0  # bounded like the actor's samples
    assert draw_noise("gaussian-tiled", 2000, 50, 32, g).abs().max() > 2.0  # DSRL's warm-up is unbounded
    u = draw_noise("uniform-tiled", 2000, 50, 32, g, magnitude=0.5)
    assert u.abs().max() <= 0.5 and u.abs().max() > 0.45
    # an untrained actor's samples follow the tanh law of base-eval's tanh-tiled
    pol = _policy(init_std=0.5)
    a = pol.decide(_obs(4000), deterministic=False, generator=torch.Generator().manual_seed(1)).noise
    ref = draw_noise("tanh-tiled", 4000, 50, 32, g, std=0.5)[:, 0]
    assert abs(float(a.std()) - float(ref.std())) < 0.02
    with pytest.raises(ValueError, match="allowed"):
        draw_noise("pink", 1, 50, 32)


@pytest.mark.parametrize("warmup, bound", [("uniform", 1.0), ("actor", 1.0), ("gaussian", None)])
def test_warmup_decisions_draw_the_configured_noise(warmup, bound):
    pol = _policy(warmup_noise=warmup, fixed_length=None)
    d = pol.random_decision(3000, torch.Generator().manual_seed(0))
    noise = d.noise
    if bound is None:
        assert noise.abs().max() > 2.0 and abs(float(noise.std()) - 1.0) < 0.03
    else:
        assert noise.abs().max() <= bound
    assert d.lengths.min() == 5 and d.lengths.max() == 50  # L uniform over [l_min, l_max]


def test_base_eval_accepts_every_actor_noise():
    from tarc_vla.base.base_eval import BaseEvalConfig

    for kind in NOISES:
        assert BaseEvalConfig(noise=kind).noise == kind
    with pytest.raises(ValueError, match="noise-std"):
        BaseEvalConfig(noise="tanh-tiled", noise_std=0.0)


# ------------------------------------------------------------------ entropy control
def _batch(n: int, act_dim: int, seed: int = 0) -> Transition:
    g = torch.Generator().manual_seed(seed)
    obs = _obs(n, seed)
    return Transition(obs=obs, action=torch.rand(n, act_dim, generator=g) * 2 - 1, reward=-torch.ones(n) * 20,
                      steps=torch.full((n,), 20), terminated=torch.zeros(n, dtype=torch.bool), next_obs=_obs(n, seed + 1))


def test_chunk_length_head_has_its_own_temperature_and_target():
    """Noise entropy above its target, L entropy below its target: their temperatures move apart.
    With one shared temperature they could only move together."""
    pol = _policy()
    cfg = TrainConfig(policy=pol.config)
    cfg.sac.compile = False  # eager: the compiled path has its own test (tests/test_sac.py)
    groups = entropy_groups(cfg)
    assert [g.name for g in groups] == ["noise", "length"] and groups[1].start == 32 and groups[1].stop == 33
    assert math.isclose(groups[0].target, -16.0) and math.isclose(groups[1].target, cfg.sac.duration_target_entropy)
    groups[1] = EntropyGroup("length", 32, 33, target=5.0, init_temperature=0.01)  # above log 2: unreachable
    sac = SAC(pol.actor, pol.critic, 33, cfg.sac, seed=0, groups=groups)
    a0 = sac.alpha.detach().clone()
    for i in range(5):
        out = sac.update(_batch(64, 33, i))
    assert out["alpha"] < a0[0]  # noise entropy (~max) above -16: its temperature falls
    assert out["alpha_length"] > a0[1]  # L entropy below +5: its own temperature rises
    assert "entropy_length" in out


def _grad_norm(module: torch.nn.Module) -> float:
    return float(sum(p.grad.abs().sum() for p in module.parameters() if p.grad is not None))


def test_separate_length_net_keeps_the_length_gradients_out_of_the_noise_network(tmp_path):
    """Shared actor: the gradient of L's log-probability reaches the noise trunk and encoder. With its own
    network none does, the noise dims' log-probability reaches nothing of L's network, and the joint has
    the shared actor's shape, bounds and entropy groups; it saves and loads in lerobot's layout."""
    shared, own = _policy(), _policy(separate_length_net=True)
    assert shared.actor.length_net is None and own.actor.length_net is not None
    for pol, separate in ((shared, False), (own, True)):
        a, logp = pol.actor(_obs(16)).rsample_dims(torch.Generator().manual_seed(0))
        assert a.shape == logp.shape == (16, 33)
        assert a[:, :32].abs().max() <= 1.0 and a[:, 32].abs().max() <= 1.0
        pol.actor.zero_grad()
        logp[:, 32].sum().backward(retain_graph=True)
        into_noise = _grad_norm(pol.actor.trunk) + _grad_norm(pol.actor.encoder)
        assert (into_noise == 0.0) == separate, (separate, into_noise)
        if separate:
            assert _grad_norm(pol.actor.length_net) > 0.0
            pol.actor.zero_grad()
            logp[:, :32].sum().backward()
            assert _grad_norm(pol.actor.length_net) == 0.0 and _grad_norm(pol.actor.trunk) > 0.0
    cfg = TrainConfig(policy=own.config)
    cfg.sac.compile = False
    sac = SAC(own.actor, own.critic, 33, cfg.sac, seed=0, groups=entropy_groups(cfg))
    out = sac.update(_batch(32, 33))
    assert math.isfinite(float(out["entropy_length"])) and math.isfinite(float(out["actor_loss"]))
    own.save_pretrained(tmp_path)
    loaded = TarcPolicy.from_pretrained(tmp_path, config=TarcConfig.from_pretrained(tmp_path))
    assert loaded.config.separate_length_net and loaded.actor.length_net is not None
    obs = _obs(4, seed=5)
    assert torch.equal(own.decide(obs).action, loaded.decide(obs).action)
    with pytest.raises(ValueError, match="--separate-length-net needs the chunk-length head"):
        TarcConfig(base="tiny", device="cpu", fixed_length=20, separate_length_net=True)


# ------------------------------------------------------------------ critic reductions
def test_pair_reduction_is_the_min_of_two_target_members():
    pol = _policy(fixed_length=20)
    sac = SAC(pol.actor, pol.critic, 32, SACConfig(critic_reduction="pair"), seed=3)
    batch = _batch(32, 32)
    y = sac.critic_target(batch)
    g = torch.Generator().manual_seed(3)
    a, _ = pol.actor(batch.next_obs).rsample_dims(g)
    members = torch.randperm(10, generator=g)[:2]
    all_q = sac.target_critic(batch.next_obs, a)
    assert torch.equal(sac.target_critic(batch.next_obs, a, members), all_q[members])
    expected = (batch.reward + 0.999 ** 20 * all_q[members].min(0).values)
    torch.testing.assert_close(y, expected)
    lcb = SAC(pol.actor, pol.critic, 32, SACConfig(critic_reduction="lcb", lcb_k=2.0), seed=3)
    qs = torch.randn(10, 5)
    torch.testing.assert_close(lcb._reduce(qs), qs.mean(0) - 2.0 * qs.std(0))


# ------------------------------------------------------------------ reward formulation
def _scripted_targets(units: str) -> dict[int, float]:
    """TD targets of the untrained critic for scripted holds of L = 5..50 env steps without success."""
    pol = _policy()
    cfg = TrainConfig(policy=pol.config, reward_units=units)
    if cfg.critic_start:
        pol.critic.q.start_at(cfg.critic_start)
    sac = SAC(pol.actor, pol.critic, 33, cfg.sac, seed=0, groups=entropy_groups(cfg), reward_scale=cfg.reward_scale)
    out = {}
    for L in (5, 10, 20, 35, 50):
        rewards = np.zeros((1, 50), np.float32)
        rewards[0, :L] = -1.0  # the env's -1 per step, no success
        G, k = semi_markov_transition(rewards, [L], [L], np.array([False]), np.array([False]), np.array([False]),
                                      cfg.sac.gamma)
        obs = _obs(64)
        action = torch.zeros(64, 33)
        action[:, -1] = length_to_unit(torch.tensor(L), 5, 50)
        batch = Transition(obs=obs, action=action, reward=G.expand(64), steps=k.expand(64),
                           terminated=torch.zeros(64, dtype=torch.bool), next_obs=_obs(64, 1))
        out[L] = float(sac.critic_target(batch, cost=cfg.budget.cost).mean())
    return out


def test_success_units_make_the_untrained_critic_neutral_in_L():
    """With the critic starting at -1 (failing) the target is -1 - s c for every L; c = 20 keeps its
    meaning (20 env steps of task reward, s = 1 - gamma)."""
    y = _scripted_targets("success")
    s = 1 - 0.999
    for L, v in y.items():
        assert abs(v - (-1.0 - s * 20.0)) < 0.02, (L, v)
    assert max(y.values()) - min(y.values()) < 0.02


def test_env_units_with_a_critic_at_zero_push_L_short():
    """The committed study's formulation: the same scripted holds make every extra held step pure cost."""
    y = _scripted_targets("env")
    assert y[5] > y[20] > y[50]
    assert y[5] - y[50] > 30.0  # ~ one unit per held step
