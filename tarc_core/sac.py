"""Soft actor-critic on the semi-Markov decision problem (robot-agnostic pieces).

A time-adaptive policy makes one *decision* per query and holds it for ``k`` env steps, so the
off-policy learner works on decision transitions ``(s, a, G, k, done, s')`` (``tarc_core.replay``)
where ``G = sum_{j<k} gamma^j r_j`` is the unpenalised hold return. The learner prices the query
itself: with the current cost ``c`` (fixed, or the dual variable lambda of eq. 4) the per-decision
reward is eq. 3's ``R = G - c`` (``tarc_core.smdp.penalize``, one query per decision), and the
semi-Markov TD target is ``y = R + gamma**k (1 - terminated) Q_target(s', a' ~ pi(s'))``
(``tarc_core.smdp.td_target``, appendix A's remark). Because the replay keeps ``G``, every stored
transition is priced at the cost of the update that uses it. With ``k == 1`` and ``c == 0`` this is
ordinary SAC.

What lives here: the :class:`SAC` learner (critic, actor and temperature updates, Polyak target).
The networks are in :mod:`tarc_core.networks`; observation encoders and the meaning of the action
vector belong to the caller (e.g. ``tarc_vla``), which passes an ``actor(obs) -> SquashedNormal``
and a ``critic(obs, action) -> Q [E, B]`` module.
The defaults of :class:`SACConfig` are DSRL's settings for pi0 on LIBERO.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from tarc_core.replay import Transition
from tarc_core.settings import setting
from tarc_core.smdp import penalize, td_target

__all__ = ["SACConfig", "SAC"]


@dataclass
class SACConfig:
    """SAC hyperparameters; defaults = DSRL's pi0/LIBERO settings. The :func:`~tarc_core.settings.setting`
    fields are the ones a command line exposes."""

    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    temperature_lr: float = 3e-4
    batch_size: int = setting(256, "decision transitions per gradient step")
    tau: float = 0.005  # Polyak rate of the target critic
    init_temperature: float = 1.0
    backup_entropy: bool = False  # DSRL: no entropy term in the TD target
    target_entropy: float | None = None  # None -> -action_dim / 2 (DSRL)
    critic_reduction: str = "mean"  # how the ensemble is reduced for targets and the actor: "mean" | "min"
    utd: int = setting(20, "gradient steps per decision transition")
    warmup: int = setting(500, "decision transitions with random actions before updates")
    replay_size: int = setting(25_000, "decision transitions kept")
    gamma: float = 0.999  # discount per env step; a decision held k steps is discounted gamma**k

    def __post_init__(self) -> None:
        if self.critic_reduction not in ("mean", "min"):
            raise ValueError(f"critic_reduction must be 'mean' or 'min', got {self.critic_reduction!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        for name in ("batch_size", "utd", "warmup", "replay_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v}")


class SAC(nn.Module):
    """SAC learner on decision transitions.

    Args:
        actor: ``actor(obs) -> SquashedNormal``.
        critic: ``critic(obs, action) -> Tensor [E, B]``; it is deep-copied into the target.
        action_dim: size of the flat action (for the default target entropy ``-action_dim / 2``).
        cfg: :class:`SACConfig`.
        seed: seed of the generator used for the actor's samples inside updates.
    """

    def __init__(self, actor: nn.Module, critic: nn.Module, action_dim: int, cfg: SACConfig | None = None, seed: int = 0):
        super().__init__()
        self.cfg = cfg or SACConfig()
        self.actor = actor
        self.critic = critic
        self.target_critic = copy.deepcopy(critic).requires_grad_(False)
        device = next(critic.parameters()).device
        self.log_alpha = nn.Parameter(torch.tensor(math.log(self.cfg.init_temperature), dtype=torch.float32, device=device))
        self.target_entropy = (
            -action_dim / 2.0 if self.cfg.target_entropy is None else float(self.cfg.target_entropy)
        )
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=self.cfg.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=self.cfg.temperature_lr)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.num_updates = 0

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.exp()

    def _reduce(self, qs: Tensor) -> Tensor:
        return qs.mean(0) if self.cfg.critic_reduction == "mean" else qs.min(0).values

    def _sample(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        dist = self.actor(obs)
        device = dist.mean.device
        if device.type == "cpu":
            return dist.rsample(self.generator)
        return dist.rsample()  # an accelerator draws from its own default generator

    @property
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The three Adam optimisers by name (what a checkpoint saves with lerobot's optimiser helpers)."""
        return {"actor": self.actor_opt, "critic": self.critic_opt, "temperature": self.alpha_opt}

    def critic_target(self, batch: Transition, cost: float | Tensor = 0.0) -> Tensor:
        """Semi-Markov TD target ``(G - c) + gamma**k (1 - terminated) Q'(s', a')`` with ``a' ~ pi(s')``:
        ``batch.reward`` is the unpenalised hold return G, ``cost`` the query cost c (eq. 3)."""
        with torch.no_grad():
            next_a, next_logp = self._sample(batch.next_obs)
            next_q = self._reduce(self.target_critic(batch.next_obs, next_a))
            if self.cfg.backup_entropy:
                next_q = next_q - self.alpha * next_logp
            reward = penalize(batch.reward, 1.0, cost)  # one query per decision
            return td_target(reward, batch.steps, batch.terminated, next_q, self.cfg.gamma)

    def update(self, batch: Transition, augment: Callable[[dict[str, Tensor]], dict[str, Tensor]] | None = None,
               cost: float | Tensor = 0.0) -> dict[str, float]:
        """One gradient step of critic, actor and temperature (in that order), then the Polyak update.

        ``cost`` is the current query cost c (fixed, or lambda); the batch is never modified.
        ``augment`` (e.g. random crop + colour jitter) is applied to ``obs`` and ``next_obs`` first;
        actor and critic see the same augmented observation, as in DSRL.
        """
        if augment is not None:
            batch = replace(batch, obs=augment(batch.obs), next_obs=augment(batch.next_obs))
        target = self.critic_target(batch, cost)
        qs = self.critic(batch.obs, batch.action)
        critic_loss = (qs - target.unsqueeze(0)).pow(2).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.target_critic.parameters()):
                tp.lerp_(p, self.cfg.tau)

        # Actor: maximise E[Q(s, a~pi) - alpha log pi]; the critic is only read here.
        self.critic.requires_grad_(False)
        action, logp = self._sample(batch.obs)
        q_pi = self._reduce(self.critic(batch.obs, action))
        actor_loss = (self.alpha.detach() * logp - q_pi).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critic.requires_grad_(True)

        entropy = -logp.detach().mean()
        alpha_loss = self.alpha * (entropy - self.target_entropy)
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        self.num_updates += 1
        return {
            "critic_loss": float(critic_loss.detach()),
            "actor_loss": float(actor_loss.detach()),
            "alpha": float(self.alpha.detach()),
            "entropy": float(entropy),
            "q": float(qs.detach().mean()),
            "target_q": float(target.mean()),
        }

    # ------------------------------------------------------------------ checkpointing
    def training_state(self) -> dict[str, Tensor]:
        """What a resume needs beyond the actor/critic weights and :attr:`optimizers`, as a flat tensor
        dict (safetensors-ready): target critic, temperature, the update generator, the update count."""
        state = {f"target_critic.{k}": v.detach().cpu() for k, v in self.target_critic.state_dict().items()}
        state["log_alpha"] = self.log_alpha.detach().cpu().clone()
        state["generator"] = self.generator.get_state()
        state["num_updates"] = torch.tensor(self.num_updates, dtype=torch.int64)
        return state

    def load_training_state(self, state: dict[str, Tensor]) -> None:
        prefix = "target_critic."
        self.target_critic.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.generator.set_state(state["generator"])
        self.num_updates = int(state["num_updates"])
