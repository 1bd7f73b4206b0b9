"""Time-adaptive actor-critic: a Gaussian head for u and a categorical head for the hold duration.

The actor maps the (normalised) observation s = (x, t/T) to the augmented action a = (u, Delta t)
of section 3.2: u ~ N(mu(s), sigma) (clipped to [-1, 1] when applied) and
Delta t - 1 ~ Categorical(logits(s)) over {1..i}. The joint log-probability and entropy are the sums of
both heads' (the heads are conditionally independent given s). Both heads read one trunk, as the paper's
single policy network does; ``separate_hold_net`` gives the duration head its own MLP of the same sizes
instead (an ablation: the hold's gradients then never reach the action's features). With a single allowed
duration (fixed-rate baseline) the duration head is absent. The critic may read a different, privileged
observation (asymmetric actor-critic); each input has its own running normaliser.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from tarc_core.networks import mlp
from tarc_core.normalizer import RunningNormalizer

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


class ActorCritic(nn.Module):
    """Actor (u mean + duration logits from one trunk, or each from its own, state-independent log std) and
    critic."""

    def __init__(self, obs_dim: int, action_dim: int, num_durations: int, critic_obs_dim: int | None = None,
                 policy_hidden: Sequence[int] = (32,) * 5, critic_hidden: Sequence[int] = (128,) * 4,
                 activation: str = "swish", init_noise_std: float = 0.6, normalize_observations: bool = True,
                 separate_hold_net: bool = False):
        super().__init__()
        self.obs_dim, self.action_dim, self.num_durations = obs_dim, action_dim, int(num_durations)
        self.critic_obs_dim = critic_obs_dim or obs_dim
        self.asymmetric = critic_obs_dim is not None
        if separate_hold_net and self.num_durations == 1:
            raise ValueError("separate_hold_net needs a duration head (more than one allowed hold)")
        shared = self.num_durations if self.num_durations > 1 and not separate_hold_net else 0
        self.actor = mlp(obs_dim, policy_hidden, action_dim + shared, activation=activation)
        self.critic = mlp(self.critic_obs_dim, critic_hidden, 1, activation=activation)
        self.log_std = nn.Parameter(torch.full((action_dim,), math.log(init_noise_std)))
        self.obs_norm = RunningNormalizer(obs_dim, enabled=normalize_observations)
        self.critic_norm = RunningNormalizer(self.critic_obs_dim, enabled=normalize_observations) \
            if self.asymmetric else None
        self.hold_net = mlp(obs_dim, policy_hidden, self.num_durations, activation=activation) \
            if separate_hold_net else None
        with torch.no_grad():  # small last layers: near-zero mean action, near-uniform durations
            for net in (self.actor, self.hold_net) if separate_hold_net else (self.actor,):
                net[-1].weight.mul_(0.01)
                net[-1].bias.zero_()

    def _hold_logit_bias(self) -> Tensor:
        """The bias of the duration logits (a view into the last layer of the network that outputs them)."""
        if self.hold_net is not None:
            return self.hold_net[-1].bias
        return self.actor[-1].bias[self.action_dim:]

    @torch.no_grad()
    def start_at_hold(self, hold: int, prob: float = 0.9) -> None:
        """Start the duration head at ``hold`` with probability ``prob`` (the other holds share the rest)
        instead of near-uniform: the last layer's bias of that logit is log(prob (i - 1) / (1 - prob)).
        Used before training only; its weights stay as initialised."""
        if self.num_durations == 1:
            raise ValueError("start_at_hold needs a duration head (more than one allowed hold)")
        if not 1 <= hold <= self.num_durations:
            raise ValueError(f"hold must be in 1..{self.num_durations}, got {hold!r}")
        if not 0.0 < prob < 1.0:
            raise ValueError(f"prob must be in (0, 1), got {prob!r}")
        bias = self._hold_logit_bias()
        bias.zero_()
        bias[hold - 1] = math.log(prob * (self.num_durations - 1) / (1.0 - prob))

    # --- distributions ---------------------------------------------------------------------------
    # Closed forms of torch.distributions' Normal and Categorical (the same operations, in the same
    # order), without their per-call argument validation and object overhead, and free of data-dependent
    # branches so that the loss compiles as one graph.
    def _heads(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        """Mean of u ``[..., A]``, its std ``[A]``, and the normalised duration log-probabilities (or None)."""
        x = self.obs_norm(obs)
        out = self.actor(x)
        mean = out[..., : self.action_dim]
        if self.num_durations == 1:
            return mean, self.log_std.exp(), None
        logits = out[..., self.action_dim :] if self.hold_net is None else self.hold_net(x)
        return mean, self.log_std.exp(), logits - logits.logsumexp(dim=-1, keepdim=True)

    @staticmethod
    def _normal_log_prob(u: Tensor, mean: Tensor, std: Tensor) -> Tensor:
        return (-((u - mean) ** 2) / (2 * std**2) - std.log() - _LOG_SQRT_2PI).sum(-1)

    def value(self, critic_obs: Tensor) -> Tensor:
        norm = self.critic_norm if self.asymmetric else self.obs_norm
        return self.critic(norm(critic_obs)).squeeze(-1)

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Sample (raw u, duration index in 0..i-1, joint log-prob). Raw u is unclipped."""
        mean, std, logp_d = self._heads(obs)
        noise = torch.randn(mean.shape, generator=generator, device=obs.device, dtype=mean.dtype)
        u = mean + std * noise
        logp = self._normal_log_prob(u, mean, std)
        if logp_d is None:
            idx = torch.zeros(u.shape[:-1], dtype=torch.long, device=obs.device)
        else:
            probs = logp_d.softmax(-1).reshape(-1, self.num_durations)
            idx = torch.multinomial(probs, 1, generator=generator).reshape(u.shape[:-1])
            logp = logp + logp_d.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
        return u, idx, logp

    def evaluate(self, obs: Tensor, u: Tensor, idx: Tensor) -> tuple[Tensor, Tensor]:
        """Joint log-prob and entropy of stored (raw u, duration index)."""
        mean, std, logp_d = self._heads(obs)
        logp = self._normal_log_prob(u, mean, std)
        ent = (0.5 + 0.5 * math.log(2 * math.pi) + std.log()).expand_as(mean).sum(-1)
        if logp_d is not None:
            logp = logp + logp_d.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
            ent = ent - (logp_d.clamp(min=torch.finfo(logp_d.dtype).min) * logp_d.softmax(-1)).sum(-1)
        return logp, ent

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = True,
            generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Policy for deployment: (u clipped to [-1, 1], duration in 1..i); mode of both heads if
        ``deterministic``, else a sample drawn with ``generator``."""
        if not deterministic:
            u, idx, _ = self.sample(obs, generator)
            return u.clamp(-1.0, 1.0), idx + 1
        mean, _, logp_d = self._heads(obs)
        idx = logp_d.softmax(-1).argmax(-1) if logp_d is not None else torch.zeros(obs.shape[:-1], dtype=torch.long,
                                                                       device=obs.device)
        return mean.clamp(-1.0, 1.0), idx + 1
