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
An update's random draws are made first, outside its loss graphs, so ``SACConfig.compile`` can run
the critic and actor losses through ``torch.compile`` with the same code and the same generator
stream as the eager learner (results equal up to the compiler's float reassociation).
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

__all__ = ["SACConfig", "SAC", "EntropyGroup", "CRITIC_REDUCTIONS"]

CRITIC_REDUCTIONS = ("mean", "min", "pair", "lcb")
"""How the Q ensemble is reduced: ``mean`` (DSRL), ``min`` (all members), ``pair`` (REDQ: the min of a
random pair of target members in the TD target, the ensemble mean for the actor), ``lcb`` (mean - k std)."""


@dataclass
class SACConfig:
    """SAC hyperparameters; defaults = DSRL's pi0/LIBERO settings (its rewards: -1 per query). The
    :func:`~tarc_core.settings.setting` fields are the ones a command line exposes; a caller whose
    rewards are on another scale sets the temperatures for that scale (``tarc_vla`` does)."""

    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    temperature_lr: float = setting(3e-4, "learning rate of the log-temperatures (DSRL: 3e-4)")
    batch_size: int = setting(256, "decision transitions per gradient step")
    tau: float = 0.005  # Polyak rate of the target critic
    init_temperature: float = setting(1.0, "initial temperature of the action (noise) dims (DSRL: 1.0)")
    backup_entropy: bool = False  # DSRL: no entropy term in the TD target
    target_entropy: float | None = setting(None, "target entropy of the noise dims (default -dims/2, DSRL)")
    # The duration (chunk-length) dim, when the caller gives it its own entropy group (DSRL has none):
    duration_init_temperature: float = setting(1.0, "initial temperature of the chunk-length dim (its own entropy "
                                               "control)")
    duration_target_entropy: float = setting(-0.5, "target entropy of the chunk-length dim (nats; DSRL's -1/2 per dim; "
                                             "its max is log 2 = 0.69)")
    critic_reduction: str = setting("mean", "Q-ensemble reduction: mean (DSRL), min, pair (REDQ: min of a random pair "
                                    "in the target, mean for the actor), lcb (mean - k std)", choices=CRITIC_REDUCTIONS)
    lcb_k: float = setting(1.0, "k of the lcb reduction (mean - k std)")
    utd: int = setting(20, "gradient steps per decision transition")
    warmup: int = setting(500, "decision transitions with random actions before updates (DSRL: 500)")
    replay_size: int = setting(25_000, "decision transitions kept")
    gamma: float = 0.999  # discount per env step; a decision held k steps is discounted gamma**k
    compile: bool = setting(False, "torch.compile the critic and actor losses of a gradient step (forward and "
                            "backward; the same updates up to float reassociation)")

    def __post_init__(self) -> None:
        if self.critic_reduction not in CRITIC_REDUCTIONS:
            raise ValueError(f"critic_reduction (--critic-reduction) {self.critic_reduction!r} is unknown; allowed: "
                             f"{', '.join(CRITIC_REDUCTIONS)}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        for name in ("init_temperature", "duration_init_temperature", "temperature_lr"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {v}")
        if not isinstance(self.compile, bool):
            raise ValueError(f"--compile must be true or false, got {self.compile!r}")
        for name in ("batch_size", "utd", "warmup", "replay_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v}")


@dataclass(frozen=True)
class EntropyGroup:
    """Action dims ``[start, stop)`` with their own temperature and target entropy (eq. of SAC's
    temperature loss per group: ``alpha_g (H_g - target_g)``)."""

    name: str
    start: int
    stop: int
    target: float
    init_temperature: float


class SAC(nn.Module):
    """SAC learner on decision transitions.

    Args:
        actor: ``actor(obs) -> SquashedNormal``.
        critic: ``critic(obs, action, members=None) -> Tensor [E, B]`` (``members``: evaluate only those
            ensemble members, ``[M, B]``; needed by ``pair``, which also reads ``critic.num_q``); it is
            deep-copied into the target.
        action_dim: size of the flat action.
        cfg: :class:`SACConfig`.
        seed: seed of the generator used for the actor's samples and the pair choice inside updates.
        groups: the entropy groups (default: one group over all dims with ``cfg``'s temperature and
            target ``-action_dim / 2``); e.g. the noise dims and a chunk-length dim with their own controls.
        reward_scale: multiplies the penalised decision reward ``G - c`` in the TD target (e.g.
            ``1 - gamma`` for a -1-per-step reward, so that failing forever is worth -1).
    """

    def __init__(self, actor: nn.Module, critic: nn.Module, action_dim: int, cfg: SACConfig | None = None, seed: int = 0,
                 groups: list[EntropyGroup] | None = None, reward_scale: float = 1.0):
        super().__init__()
        self.cfg = cfg or SACConfig()
        self.actor = actor
        self.critic = critic
        self.target_critic = copy.deepcopy(critic).requires_grad_(False)
        device = next(critic.parameters()).device
        if groups is None:
            target = -action_dim / 2.0 if self.cfg.target_entropy is None else float(self.cfg.target_entropy)
            groups = [EntropyGroup("action", 0, action_dim, target, self.cfg.init_temperature)]
        self.groups = list(groups)
        self.reward_scale = float(reward_scale)
        self.log_alpha = nn.Parameter(torch.tensor([math.log(g.init_temperature) for g in self.groups],
                                                   dtype=torch.float32, device=device))
        self.register_buffer("target_entropy", torch.tensor([g.target for g in self.groups], dtype=torch.float32,
                                                            device=device))
        fused = device.type == "cpu"  # one kernel per step instead of one per tensor (same arithmetic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.cfg.actor_lr, fused=fused)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=self.cfg.critic_lr, fused=fused)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=self.cfg.temperature_lr)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.num_updates = 0
        self.action_dim = int(action_dim)
        self._params = list(self.critic.parameters())
        self._target_params = list(self.target_critic.parameters())
        # The two loss graphs of a gradient step, compiled (static shapes: one batch size) or eager: the same code.
        compiled = (lambda f: torch.compile(f, dynamic=False)) if self.cfg.compile else (lambda f: f)
        self._critic_loss, self._actor_loss = compiled(self.critic_loss), compiled(self.actor_loss)

    @property
    def alpha(self) -> Tensor:
        """The temperatures, one per entropy group ``[G]``."""
        return self.log_alpha.exp()

    def _reduce(self, qs: Tensor) -> Tensor:
        """Ensemble ``[E, B]`` -> ``[B]`` by ``cfg.critic_reduction`` (``pair``: the members were chosen already)."""
        red = self.cfg.critic_reduction
        if red == "mean":
            return qs.mean(0)
        if red in ("min", "pair"):
            return qs.min(0).values
        return qs.mean(0) - self.cfg.lcb_k * qs.std(0)

    def _sample(self, obs: dict[str, Tensor], eps: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Action and per-group log-probabilities ``[B, G]`` (``eps``: the standard-normal draw, else drawn)."""
        dist = self.actor(obs)
        gen = self.generator if dist.mean.device.type == "cpu" else None  # an accelerator uses its own generator
        action, logp = dist.rsample_dims(gen, eps)
        return action, torch.stack([logp[..., g.start:g.stop].sum(-1) for g in self.groups], dim=-1)

    def _draws(self, n: int, device: torch.device) -> tuple[Tensor, Tensor | None, Tensor]:
        """The random draws of one update, made before its losses (outside a compiled graph) in the order
        the losses consume them: the next action's normal draw, the ``pair`` members, the actor's draw."""
        gen = self.generator if device.type == "cpu" else None
        next_eps = torch.randn(n, self.action_dim, generator=gen, device=device)
        members = (torch.randperm(self.critic.num_q, generator=self.generator)[:2].to(device)
                   if self.cfg.critic_reduction == "pair" else None)
        return next_eps, members, torch.randn(n, self.action_dim, generator=gen, device=device)

    @property
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The three Adam optimisers by name (what a checkpoint saves with lerobot's optimiser helpers)."""
        return {"actor": self.actor_opt, "critic": self.critic_opt, "temperature": self.alpha_opt}

    def critic_target(self, batch: Transition, cost: float | Tensor = 0.0, next_eps: Tensor | None = None,
                      members: Tensor | None = None) -> Tensor:
        """Semi-Markov TD target ``s (G - c) + gamma**k (1 - terminated) Q'(s', a')`` with ``a' ~ pi(s')``:
        ``batch.reward`` is the unpenalised hold return G, ``cost`` the query cost c (eq. 3), s the
        reward scale. ``next_eps`` / ``members``: the draws of a' and of the ``pair`` members (drawn
        here, in that order, when not given)."""
        with torch.no_grad():
            next_a, next_logp = self._sample(batch.next_obs, next_eps)
            if self.cfg.critic_reduction == "pair":  # only the two chosen members are evaluated
                if members is None:
                    members = torch.randperm(self.critic.num_q, generator=self.generator)[:2].to(next_a.device)
                next_qs = self.target_critic(batch.next_obs, next_a, members)
            else:
                next_qs = self.target_critic(batch.next_obs, next_a)
            next_q = self._reduce(next_qs)
            if self.cfg.backup_entropy:
                next_q = next_q - (self.alpha * next_logp).sum(-1)
            reward = self.reward_scale * penalize(batch.reward, 1.0, cost)  # one query per decision
            return td_target(reward, batch.steps, batch.terminated, next_q, self.cfg.gamma)

    def critic_loss(self, batch: Transition, cost: Tensor, next_eps: Tensor,
                    members: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """Mean squared TD error over the ensemble members and the batch; also the mean Q and target."""
        target = self.critic_target(batch, cost, next_eps, members)
        qs = self.critic(batch.obs, batch.action)
        return (qs - target.unsqueeze(0)).pow(2).mean(), qs.detach().mean(), target.mean()

    def actor_loss(self, obs: dict[str, Tensor], eps: Tensor) -> tuple[Tensor, Tensor]:
        """``E[sum_g alpha_g log pi_g(a|s) - Q(s, a)]`` with ``a = f(eps; s)`` (reparameterised), and the
        per-group log-probabilities ``[B, G]``. The critic is only read (REDQ's actor, and DSRL's, use
        the ensemble mean under ``pair``)."""
        action, logp = self._sample(obs, eps)
        q_all = self.critic(obs, action)
        q_pi = q_all.mean(0) if self.cfg.critic_reduction == "pair" else self._reduce(q_all)
        return ((self.alpha.detach() * logp).sum(-1) - q_pi).mean(), logp

    def update(self, batch: Transition, augment: Callable[[dict[str, Tensor]], dict[str, Tensor]] | None = None,
               cost: float | Tensor = 0.0) -> dict[str, Tensor]:
        """One gradient step of critic, actor and temperatures (in that order), then the Polyak update.
        Returns the step's statistics as 0-d tensors (no host synchronisation; the caller reduces them).

        ``cost`` is the current query cost c (fixed, or lambda); the batch is never modified.
        ``augment`` (e.g. random crop + colour jitter) is applied to ``obs`` and ``next_obs`` first;
        actor and critic see the same augmented observation, as in DSRL. The losses are
        :meth:`critic_loss` and :meth:`actor_loss`, compiled with ``cfg.compile``; the random draws
        and the Adam steps stay outside them.
        """
        if augment is not None:
            batch = replace(batch, obs=augment(batch.obs), next_obs=augment(batch.next_obs))
        device = batch.action.device
        next_eps, members, eps = self._draws(batch.action.shape[0], device)
        cost = torch.as_tensor(cost, dtype=torch.float32, device=device)  # a tensor: a new lambda is not a new graph
        critic_loss, q, target_q = self._critic_loss(batch, cost, next_eps, members)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._params, self.cfg.tau)

        self.critic.requires_grad_(False)
        actor_loss, logp = self._actor_loss(batch.obs, eps)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        self.critic.requires_grad_(True)

        entropy = -logp.detach().mean(0)  # [G]
        alpha_loss = (self.alpha * (entropy - self.target_entropy)).sum()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        self.num_updates += 1
        alphas = self.alpha.detach()
        info = {"critic_loss": critic_loss.detach(), "actor_loss": actor_loss.detach(), "alpha": alphas[0],
                "entropy": entropy[0], "q": q, "target_q": target_q}
        for i, g in enumerate(self.groups[1:], start=1):
            info[f"alpha_{g.name}"] = alphas[i]
            info[f"entropy_{g.name}"] = entropy[i]
        return info

    # ------------------------------------------------------------------ checkpointing
    def training_state(self) -> dict[str, Tensor]:
        """What a resume needs beyond the actor/critic weights and :attr:`optimizers`, as a flat tensor
        dict (safetensors-ready): target critic, temperatures, the update generator, the update count."""
        state = {f"target_critic.{k}": v.detach().cpu() for k, v in self.target_critic.state_dict().items()}
        state["log_alpha"] = self.log_alpha.detach().cpu().clone()
        state["generator"] = self.generator.get_state()
        state["num_updates"] = torch.tensor(self.num_updates, dtype=torch.int64)
        return state

    def load_training_state(self, state: dict[str, Tensor]) -> None:
        prefix = "target_critic."
        self.target_critic.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"].reshape(self.log_alpha.shape))
        self.generator.set_state(state["generator"])
        self.num_updates = int(state["num_updates"])
