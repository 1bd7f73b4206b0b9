"""PPO's settings and its loss on decisions of the semi-Markov problem (the algorithm, no loop, no IO).

Batch semantics follow Brax's PPO, with decisions in place of env steps: one training step collects
``batch_size * num_minibatches`` sequences of ``unroll_length`` consecutive decisions, uses them
``num_updates_per_batch`` times, each pass shuffled into ``num_minibatches`` minibatches of
``batch_size`` sequences. As in Brax's ``compute_ppo_loss``, advantages and value targets are
recomputed in every minibatch with the current critic, here with the semi-Markov GAE
(:func:`tarc_core.smdp.gae`: per-transition discount gamma^k, appendix A), and normalised per
minibatch. Unlike Brax, a timeout bootstraps from V(final observation) instead of being masked out.

V(s_{n+1}) comes from the same critic pass as V(s_n), as in Brax: inside a sequence the next
decision's observation is the next row's (``next_critic_obs[n] == critic_obs[n + 1]`` wherever
decision n did not end its episode, an invariant of :class:`~tarc_core.ppo.storage.RolloutStorage`),
so one pass over the U + 1 observations plus the few pre-reset final observations replaces a second
pass over all U next observations. The final observations are gathered at the minibatch's
``final_index`` (fixed size, padded), so the loss has no data-dependent shape and compiles as one graph.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import Tensor

from tarc_core.networks import ACTIVATIONS
from tarc_core.smdp import gae

__all__ = ["PPOConfig", "compute_ppo_loss"]


@dataclass
class PPOConfig:
    """PPO settings; defaults are the paper's RC-car table (appendix B). Fields marked "(ours)" are not
    given in the paper and are this implementation's choice. Other robots pass their own table."""

    # environment scale
    num_envs: int = 2048                 # parallel environments
    total_env_steps: int = 75_000_000    # env steps (not decisions) of a full run
    # PPO, Brax semantics (module docstring)
    learning_rate: float = 3e-4          # Adam
    batch_size: int = 1024               # sequences per minibatch
    num_minibatches: int = 32
    num_updates_per_batch: int = 4       # passes over each batch
    unroll_length: int = 10              # decisions per sequence
    gamma: float = 0.9
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.3
    entropy_cost: float = 0.01
    value_cost: float = 0.5              # (ours) weight of 0.5 * MSE value loss
    max_grad_norm: float | None = 1.0    # (ours) global gradient-norm clip
    normalize_observations: bool = True
    normalize_advantage: bool = True     # per minibatch, as Brax
    reward_scaling: float = 1.0
    # networks
    policy_hidden: tuple[int, ...] = (32, 32, 32, 32, 32)
    critic_hidden: tuple[int, ...] = (128, 128, 128, 128)
    activation: str = "swish"
    init_noise_std: float = 0.6          # (ours) initial std of the Gaussian head
    init_hold: int | None = None         # (ours) start the duration head on this hold with probability
    #                                      INIT_HOLD_PROB (None: near-uniform, the paper's); an ablation of the
    #                                      early hold transient
    separate_hold_net: bool = False      # (ours) the duration head gets its own MLP (policy_hidden) instead of sharing
    #                                      the action head's trunk (the paper's one network); an ablation
    asymmetric_critic: bool = False      # critic on the env's privileged observation
    compile_update: bool = False         # (ours) torch.compile the minibatch step (loss, backward, clip,
    #                                      Adam): faster on the CPU; rounding differs from eager (fused kernels)
    device: str | None = None            # (ours) learner device (networks, storage, updates), e.g. "cuda";
    #                                      None: the env's. Observations move to it, actions back to the env's
    # TARC: query cost (eq. 3) and budget (eq. 1, 4)
    cost: float = 0.1                    # soft constraint c (unused with a budget)
    cost_warmup: int = 0                 # (ours) env steps over which c ramps linearly from 0 (0: the paper's
    #                                      constant c from the start)
    budget: float | None = None          # hard constraint K in (0, 1]; None = soft (fixed cost)
    dual_init: float = 0.0               # (ours) initial lambda with a budget: 0, so the ratio comes down to K
    #                                      from the free policy's (from 0.1 the first updates overshoot to the
    #                                      longest hold and lambda, once 0, cannot pull the policy back)
    dual_lr: float = 0.05                # (ours) dual step size alpha_lambda on the ratio scale: c / 2 per unit
    #                                      of ratio error for the RC car's c = 0.1 (scale it with the reward)
    dual_max: float = 1.0                # (ours) projection bound of lambda
    # bookkeeping
    seed: int = 0
    checkpoint_interval: int = 10        # training steps between checkpoints (0: only at the end)

    def __post_init__(self) -> None:
        self.policy_hidden = tuple(int(h) for h in self.policy_hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        positive = ("num_envs", "total_env_steps", "batch_size", "num_minibatches", "num_updates_per_batch",
                    "unroll_length", "learning_rate", "dual_lr", "dual_max")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"PPOConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"PPOConfig.gamma must be in (0, 1], got {self.gamma!r}")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"PPOConfig.gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        if self.budget is not None and not 0.0 < self.budget <= 1.0:
            raise ValueError(f"PPOConfig.budget (K) must be in (0, 1] or None, got {self.budget!r}")
        for name in ("cost", "cost_warmup", "dual_init"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PPOConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.init_hold is not None and not (isinstance(self.init_hold, int) and self.init_hold >= 1):
            raise ValueError(f"PPOConfig.init_hold must be an integer >= 1 or None, got {self.init_hold!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"PPOConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"batch_size * num_minibatches ({self.batch_size * self.num_minibatches}) must be a "
                             f"multiple of num_envs ({self.num_envs})")

    @property
    def unrolls_per_training_step(self) -> int:
        """Unrolls of every env per training step (RC car: 1024 * 32 / 2048 = 16)."""
        return self.batch_size * self.num_minibatches // self.num_envs

    @property
    def decisions_per_training_step(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PPOConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown PPOConfig fields: {', '.join(unknown)}")
        return cls(**d)


def _state_and_next_values(policy, mb: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
    """V(s_n) (with gradient) and V(s_{n+1}) (detached) of ``[U, B]`` sequences, from one critic pass over
    ``critic_obs`` and the last ``next_critic_obs`` plus one over the final observations of ended episodes
    (at ``mb["final_index"]``; its padding points one past the end, a slot that is dropped)."""
    obs, nxt = mb["critic_obs"], mb["next_critic_obs"]
    both = policy.value(torch.cat((obs, nxt[-1:]), dim=0))  # [U + 1, B]
    values = both[:-1]
    with torch.no_grad():
        at = mb["final_index"]
        final_obs = torch.cat((nxt.flatten(0, 1), nxt.new_zeros(1, nxt.shape[-1])))[at]
        flat = torch.cat((both[1:].flatten(), both.new_zeros(1)))
        next_values = flat.scatter(0, at, policy.value(final_obs))[:-1].view_as(values)
    return values, next_values


def compute_ppo_loss(policy, mb: dict[str, Tensor], cfg: PPOConfig) -> tuple[Tensor, dict[str, Tensor]]:
    """Clipped-surrogate PPO loss of one minibatch of decision sequences (time-major ``[U, B, ...]``).

    ``mb`` holds ``obs``, ``critic_obs``, ``next_critic_obs`` (V(s_{n+1})'s input, the pre-reset final
    observation where an episode ended; elsewhere the next row of ``critic_obs``) with ``final_index``
    (:func:`tarc_core.ppo.storage.final_index`), the stored raw action ``u`` and duration index ``idx``, the
    behaviour ``logp``, the penalised per-decision reward ``reward`` (eq. 3), the executed holds
    ``steps`` and the ``terminated`` / ``truncated`` flags. ``policy`` is a
    :class:`tarc_core.modules.ActorCritic`. Returns the scalar loss and detached diagnostics.
    """
    values, next_values = _state_and_next_values(policy, mb)
    with torch.no_grad():
        adv, ret = gae(mb["reward"], values.detach(), next_values, mb["steps"], mb["terminated"], mb["truncated"],
                       cfg.gamma, cfg.gae_lambda)
        if cfg.normalize_advantage:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    logp, ent = policy.evaluate(mb["obs"], mb["u"], mb["idx"])
    log_ratio = logp - mb["logp"]
    ratio = log_ratio.exp()
    policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip_epsilon, 1 + cfg.clip_epsilon) * adv).mean()
    value_loss = 0.5 * (ret - values).pow(2).mean()
    entropy = ent.mean()
    loss = policy_loss + cfg.value_cost * value_loss - cfg.entropy_cost * entropy
    with torch.no_grad():
        stats = {"policy_loss": policy_loss.detach(), "value_loss": value_loss.detach(), "entropy": entropy.detach(),
                 "approx_kl": ((ratio - 1) - log_ratio).mean(),
                 "clip_fraction": ((ratio - 1).abs() > cfg.clip_epsilon).float().mean()}
    return loss, stats
