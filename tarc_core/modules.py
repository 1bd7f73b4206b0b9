"""Time-adaptive actor-critic: a Gaussian head for u and a categorical head for the hold duration.

The actor maps the (normalised) observation s = (x, t/T) to the augmented action a = (u, Delta t)
of section 3.2: u ~ N(mu(s), sigma) (clipped to [-1, 1] when applied) and
Delta t - 1 ~ Categorical(logits(s)) over {1..i}. The joint log-probability and entropy are the sums of
both heads' (the heads are conditionally independent given s). With a single allowed duration (fixed-rate
baseline) the duration head is absent. The critic may read a different, privileged observation
(asymmetric actor-critic); each input has its own running normaliser.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.distributions import Categorical, Normal

from tarc_core.networks import mlp
from tarc_core.normalizer import RunningNormalizer

class ActorCritic(nn.Module):
    """Actor (u mean + duration logits from one trunk, state-independent log std) and critic."""

    def __init__(self, obs_dim: int, action_dim: int, num_durations: int, critic_obs_dim: int | None = None,
                 policy_hidden: Sequence[int] = (32,) * 5, critic_hidden: Sequence[int] = (128,) * 4,
                 activation: str = "swish", init_noise_std: float = 0.6, normalize_observations: bool = True):
        super().__init__()
        self.obs_dim, self.action_dim, self.num_durations = obs_dim, action_dim, int(num_durations)
        self.critic_obs_dim = critic_obs_dim or obs_dim
        self.asymmetric = critic_obs_dim is not None
        self.actor = mlp(obs_dim, policy_hidden, action_dim + (self.num_durations if self.num_durations > 1 else 0),
                         activation=activation)
        self.critic = mlp(self.critic_obs_dim, critic_hidden, 1, activation=activation)
        self.log_std = nn.Parameter(torch.full((action_dim,), math.log(init_noise_std)))
        self.obs_norm = RunningNormalizer(obs_dim, enabled=normalize_observations)
        self.critic_norm = RunningNormalizer(self.critic_obs_dim, enabled=normalize_observations) \
            if self.asymmetric else None
        with torch.no_grad():  # small last layers: near-zero mean action, near-uniform durations
            self.actor[-1].weight.mul_(0.01)
            self.actor[-1].bias.zero_()

    # --- distributions ---------------------------------------------------------------------------
    def _heads(self, obs: Tensor) -> tuple[Normal, Categorical | None]:
        out = self.actor(self.obs_norm(obs))
        mean = out[..., : self.action_dim]
        normal = Normal(mean, self.log_std.exp().expand_as(mean))
        cat = Categorical(logits=out[..., self.action_dim :]) if self.num_durations > 1 else None
        return normal, cat

    def value(self, critic_obs: Tensor) -> Tensor:
        norm = self.critic_norm if self.asymmetric else self.obs_norm
        return self.critic(norm(critic_obs)).squeeze(-1)

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Sample (raw u, duration index in 0..i-1, joint log-prob). Raw u is unclipped."""
        normal, cat = self._heads(obs)
        noise = torch.randn(normal.loc.shape, generator=generator, device=obs.device, dtype=normal.loc.dtype)
        u = normal.loc + normal.scale * noise
        logp = normal.log_prob(u).sum(-1)
        if cat is None:
            idx = torch.zeros(u.shape[:-1], dtype=torch.long, device=obs.device)
        else:
            probs = cat.probs.reshape(-1, self.num_durations)
            idx = torch.multinomial(probs, 1, generator=generator).reshape(u.shape[:-1])
            logp = logp + cat.log_prob(idx)
        return u, idx, logp

    def evaluate(self, obs: Tensor, u: Tensor, idx: Tensor) -> tuple[Tensor, Tensor]:
        """Joint log-prob and entropy of stored (raw u, duration index)."""
        normal, cat = self._heads(obs)
        logp = normal.log_prob(u).sum(-1)
        ent = normal.entropy().sum(-1)
        if cat is not None:
            logp = logp + cat.log_prob(idx)
            ent = ent + cat.entropy()
        return logp, ent

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = True,
            generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Policy for deployment: (u clipped to [-1, 1], duration in 1..i); mode of both heads if
        ``deterministic``, else a sample drawn with ``generator``."""
        if not deterministic:
            u, idx, _ = self.sample(obs, generator)
            return u.clamp(-1.0, 1.0), idx + 1
        normal, cat = self._heads(obs)
        idx = cat.probs.argmax(-1) if cat is not None else torch.zeros(obs.shape[:-1], dtype=torch.long,
                                                                       device=obs.device)
        return normal.loc.clamp(-1.0, 1.0), idx + 1
