"""PPO for the semi-Markov (time-adaptive) problem of TARC, with exact-resume checkpoints.

Data flows one way: ``TimeAdaptiveVecEnv`` (one step = one decision per env, reward R of eq. 3)
-> ``ActorCritic`` (u and duration heads) -> ``PPORunner`` (rollout, semi-Markov GAE, clipped PPO loss,
dual ascent on c) -> checkpoint / metrics.

Batch semantics follow Brax's PPO (``brax/training/agents/ppo/train.py``), with decisions in place of
env steps:

* one *training step* collects ``batch_size * num_minibatches`` sequences of ``unroll_length``
  consecutive decisions: ``batch_size * num_minibatches / num_envs`` unrolls of all envs in turn
  (RC car: 1024 * 32 / 2048 = 16 unrolls of 10 decisions per env);
* the data is then used ``num_updates_per_batch`` times; each pass shuffles the sequences and splits
  them into ``num_minibatches`` minibatches of ``batch_size`` sequences (``batch_size * unroll_length``
  decisions per gradient step);
* as in Brax, advantages and value targets are recomputed in every minibatch with the current critic,
  here with the semi-Markov GAE (``tarc_core.smdp.gae``, per-transition gamma^k, appendix A), and
  advantages are normalised per minibatch; the observation normaliser is updated with each batch
  before the gradient steps.

Unlike Brax, a timeout bootstraps from V(final observation) (``info["final_obs"]``) instead of being
masked out. Hard constraint (section 3.3): with ``budget`` K set, after every training step
``c = DualAscent.update(realised discounted query ratio of the batch)`` (eq. 4, ratio scale,
``tarc_core.smdp.decision_query_ratio``) is written into ``env.cost``; soft constraint: fixed ``cost``.

Usage::

    env = TimeAdaptiveVecEnv(MyVecEnv(num_envs=2048), max_hold=4, gamma=0.9)   # TARC-4
    runner = PPORunner(env, PPOConfig(cost=0.1), out_dir="runs/tarc4")           # or budget=0.3
    history = runner.learn(75_000_000)            # TensorBoard + checkpoint.pt in runs/tarc4
    # resume after an interruption (same target, bit-exact continuation):
    PPORunner.from_checkpoint("runs/tarc4", env, out_dir="runs/tarc4").learn(75_000_000)
    policy, cfg = load_policy("runs/tarc4")       # policy.act(obs) -> (u, duration)

The fixed-rate baselines use the same runner with ``TimeAdaptiveVecEnv(..., fixed_hold=n)`` (no
duration head).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from tarc_core.lagrangian import DualAscent
from tarc_core.modules import ActorCritic
from tarc_core.networks import ACTIVATIONS
from tarc_core.smdp import decision_query_ratio, gae

__all__ = ["PPOConfig", "PPORunner", "load_policy", "evaluate_policy", "CHECKPOINT_NAME"]

CHECKPOINT_NAME = "checkpoint.pt"
_FORMAT = "tarc-ppo-v1"


@dataclass
class PPOConfig:
    """PPO settings; defaults are the paper's RC-car table (appendix B, rccar.md "Training settings").

    Fields marked "(ours)" are not given in the paper and are this implementation's choice.
    """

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
    asymmetric_critic: bool = False      # critic on the env's privileged observation
    # TARC: query cost (eq. 3) and budget (eq. 1, 4)
    cost: float = 0.1                    # soft constraint c; with a budget: the initial lambda
    budget: float | None = None          # hard constraint K in (0, 1]; None = soft (fixed cost)
    dual_lr: float = 0.05                # (ours) dual step size alpha_lambda on the ratio scale
    dual_max: float = 1.0                # (ours) projection bound of lambda
    # bookkeeping
    seed: int = 0
    checkpoint_interval: int = 10        # training steps between checkpoints (0: only at the end)

    @classmethod
    def go1(cls, **overrides) -> "PPOConfig":
        """The paper's Unitree Go1 table (appendix B): MuJoCo Playground JoystickFlatTerrain settings."""
        base = dict(num_envs=8192, total_env_steps=600_000_000, batch_size=256, num_minibatches=32,
                    num_updates_per_batch=4, unroll_length=20, gamma=0.97, gae_lambda=0.95,
                    clip_epsilon=0.2, entropy_cost=0.01, learning_rate=3e-4,
                    policy_hidden=(512, 256, 128), critic_hidden=(512, 256, 128), activation="swish",
                    asymmetric_critic=True, cost=0.005)
        base.update(overrides)
        return cls(**base)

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
        if self.cost < 0:
            raise ValueError(f"PPOConfig.cost must be >= 0, got {self.cost!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"PPOConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"batch_size * num_minibatches ({self.batch_size * self.num_minibatches}) must be a "
                             f"multiple of num_envs ({self.num_envs})")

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


# --- env state snapshot (for exact resume) ------------------------------------------------------------

def _snapshot(obj) -> dict:
    """State of an env: its own ``state_dict()`` if it has one, else its tensor / generator / number
    attributes (enough for simple batched torch envs; others should implement state_dict)."""
    if hasattr(obj, "state_dict") and callable(obj.state_dict):
        return {"__state_dict__": obj.state_dict()}
    snap: dict[str, Any] = {}
    for k, v in vars(obj).items():
        if isinstance(v, Tensor):
            snap[k] = v.clone()
        elif isinstance(v, torch.Generator):
            snap[k] = {"__generator__": v.get_state()}
        elif isinstance(v, (bool, int, float)):
            snap[k] = v
        elif isinstance(v, dict) and v and all(isinstance(x, Tensor) for x in v.values()):
            snap[k] = {"__tensors__": {kk: x.clone() for kk, x in v.items()}}
    return snap


def _restore(obj, snap: dict) -> None:
    if "__state_dict__" in snap:
        obj.load_state_dict(snap["__state_dict__"])
        return
    for k, v in snap.items():
        cur = getattr(obj, k, None)
        if isinstance(v, dict) and "__generator__" in v:
            cur.set_state(v["__generator__"])
        elif isinstance(v, dict) and "__tensors__" in v:
            old = cur if isinstance(cur, dict) else {}
            setattr(obj, k, {kk: x.clone().to(old[kk].device) if isinstance(old.get(kk), Tensor) else x.clone()
                             for kk, x in v["__tensors__"].items()})
        elif isinstance(v, Tensor):
            setattr(obj, k, v.clone().to(cur.device) if isinstance(cur, Tensor) else v.clone())
        else:
            setattr(obj, k, v)


# --- runner -------------------------------------------------------------------------------------------

@dataclass
class _Batch:
    obs: Tensor          # [U, S, obs_dim]
    critic_obs: Tensor   # [U, S, critic_dim]
    next_critic_obs: Tensor  # V(s_{n+1}) input; the pre-reset final obs where the episode ended
    u: Tensor            # raw (unclipped) Gaussian sample [U, S, A]
    idx: Tensor          # duration index 0..i-1 [U, S]
    logp: Tensor         # behaviour log-prob [U, S]
    reward: Tensor       # R of eq. 3 [U, S]
    steps: Tensor        # executed hold k [U, S]
    terminated: Tensor
    truncated: Tensor
    episode_time: Tensor  # t_n at the decision
    reward_unpenalized: Tensor
    episodes: dict = field(default_factory=dict)  # finished episodes' stats (1-D tensors)


class PPORunner:
    """Trains an ``ActorCritic`` with PPO on a ``TimeAdaptiveVecEnv``.

    Args:
        env: a ``tarc_core.wrappers.TimeAdaptiveVecEnv`` (its ``gamma`` must equal ``cfg.gamma`` and its
            ``num_envs`` ``cfg.num_envs``). The runner owns ``env.cost``.
        cfg: ``PPOConfig``.
        out_dir: where TensorBoard events and ``checkpoint.pt`` go (None: nothing is written).
        progress: show a tqdm progress bar.
    """

    def __init__(self, env, cfg: PPOConfig | None = None, out_dir: str | os.PathLike | None = None,
                 progress: bool = True):
        cfg = cfg or PPOConfig()
        if env.num_envs != cfg.num_envs:
            raise ValueError(f"env has {env.num_envs} envs but PPOConfig.num_envs is {cfg.num_envs}")
        if not math.isclose(float(env.gamma), cfg.gamma):
            raise ValueError(f"env.gamma ({env.gamma}) must equal PPOConfig.gamma ({cfg.gamma}): eq. 3 and GAE "
                             "must discount alike")
        if cfg.asymmetric_critic and not env.privileged_obs_dim:
            raise ValueError("asymmetric_critic needs an env with privileged observations (privileged_obs_dim > 0)")
        self.env, self.cfg, self.progress = env, cfg, progress
        self.out_dir = Path(out_dir).expanduser() if out_dir is not None else None
        self.device = torch.device(env.device)
        self.model_args = dict(
            obs_dim=int(env.obs_dim), action_dim=int(env.action_dim), num_durations=int(env.num_durations),
            critic_obs_dim=int(env.privileged_obs_dim) if cfg.asymmetric_critic else None,
            policy_hidden=list(cfg.policy_hidden), critic_hidden=list(cfg.critic_hidden),
            activation=cfg.activation, init_noise_std=cfg.init_noise_std,
            normalize_observations=cfg.normalize_observations)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.policy = ActorCritic(**self.model_args).to(self.device)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=cfg.learning_rate)
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.dual = (DualAscent(cfg.budget, cfg.dual_lr, init=min(cfg.cost, cfg.dual_max), max_value=cfg.dual_max)
                     if cfg.budget is not None else None)
        self.env.cost = self.dual.value if self.dual else cfg.cost
        self.env_steps = 0
        self.iteration = 0
        self.history: list[dict] = []
        self._obs: Tensor | None = None
        self._critic_obs: Tensor | None = None

    # --- rollout --------------------------------------------------------------------------------
    def _critic_view(self, obs: Tensor, info: dict | None, final: bool) -> Tensor:
        if not self.cfg.asymmetric_critic:
            return info["final_obs"] if final else obs
        return info["final_privileged_obs"] if final else info["privileged_obs"]

    def _start(self) -> None:
        if self._obs is None:
            self._obs = self.env.reset(seed=self.cfg.seed)
            self._critic_obs = self.env.get_privileged_obs() if self.cfg.asymmetric_critic else self._obs

    @torch.no_grad()
    def _rollout(self) -> _Batch:
        cfg, env = self.cfg, self.env
        n_unrolls = cfg.batch_size * cfg.num_minibatches // cfg.num_envs
        keys = ("obs", "critic_obs", "next_critic_obs", "u", "idx", "logp", "reward", "steps", "terminated",
                "truncated", "episode_time", "reward_unpenalized")
        chunks: dict[str, list[Tensor]] = {k: [] for k in keys}
        episodes: dict[str, list[Tensor]] = {"return": [], "return_penalized": [], "length": [], "queries": [],
                                             "query_ratio": []}
        fixed = env.num_durations == 1
        for _ in range(n_unrolls):
            seq: dict[str, list[Tensor]] = {k: [] for k in keys}
            for _ in range(cfg.unroll_length):
                obs, cobs = self._obs, self._critic_obs
                u, idx, logp = self.policy.sample(obs, self.generator)
                duration = None if env.fixed_hold is not None else (
                    torch.ones_like(idx) if fixed else idx + 1)
                cost = float(torch.as_tensor(env.cost))
                next_obs, reward, term, trunc, info = env.step(u.clamp(-1.0, 1.0), duration)
                done = term | trunc
                next_c = self._critic_view(next_obs, info, final=False)
                final_c = self._critic_view(next_obs, info, final=True)
                for k, v in (("obs", obs), ("critic_obs", cobs),
                             ("next_critic_obs", torch.where(done.unsqueeze(-1), final_c, next_c)),
                             ("u", u), ("idx", idx), ("logp", logp), ("reward", reward * cfg.reward_scaling),
                             ("steps", info["steps"]), ("terminated", term), ("truncated", trunc),
                             ("episode_time", info["episode_time"]),
                             ("reward_unpenalized", info["reward_unpenalized"])):
                    seq[k].append(v)
                if bool(done.any()):
                    ret = info["episode_return"][done]
                    q = info["episode_queries"][done]
                    episodes["return"].append(ret)
                    episodes["return_penalized"].append(ret - cost * q.to(ret.dtype))
                    episodes["length"].append(info["episode_length"][done])
                    episodes["queries"].append(q)
                    episodes["query_ratio"].append(info["episode_query_ratio"][done])
                self._obs, self._critic_obs = next_obs, next_c
            for k in keys:
                chunks[k].append(torch.stack(seq[k]))
        data = {k: torch.cat(v, dim=1) for k, v in chunks.items()}
        eps = {k: (torch.cat(v) if v else torch.zeros(0)) for k, v in episodes.items()}
        return _Batch(**data, episodes=eps)

    # --- update ---------------------------------------------------------------------------------
    def _update(self, b: _Batch) -> dict:
        cfg, pol = self.cfg, self.policy
        pol.obs_norm.update(b.obs)
        if pol.critic_norm is not None:
            pol.critic_norm.update(b.critic_obs)
        S = b.obs.shape[1]
        sums = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
        n_grad = 0
        for _ in range(cfg.num_updates_per_batch):
            perm = torch.randperm(S, generator=self.generator, device=self.device)
            for m in range(cfg.num_minibatches):
                ids = perm[m * cfg.batch_size:(m + 1) * cfg.batch_size]
                sel = lambda x: x[:, ids]  # noqa: E731  (time-major: [U, batch, ...])
                values = pol.value(sel(b.critic_obs))
                with torch.no_grad():
                    next_values = pol.value(sel(b.next_critic_obs))
                    adv, ret = gae(sel(b.reward), values.detach(), next_values, sel(b.steps), sel(b.terminated),
                                   sel(b.truncated), cfg.gamma, cfg.gae_lambda)
                    if cfg.normalize_advantage:
                        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                logp, ent = pol.evaluate(sel(b.obs), sel(b.u), sel(b.idx))
                log_ratio = logp - sel(b.logp)
                ratio = log_ratio.exp()
                pg = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip_epsilon, 1 + cfg.clip_epsilon) * adv).mean()
                v_loss = 0.5 * (ret - values).pow(2).mean()
                entropy = ent.mean()
                loss = pg + cfg.value_cost * v_loss - cfg.entropy_cost * entropy
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm:
                    torch.nn.utils.clip_grad_norm_(pol.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    sums["policy_loss"] += float(pg)
                    sums["value_loss"] += float(v_loss)
                    sums["entropy"] += float(entropy)
                    sums["approx_kl"] += float(((ratio - 1) - log_ratio).mean())
                    sums["clip_fraction"] += float(((ratio - 1).abs() > cfg.clip_epsilon).float().mean())
                n_grad += 1
        return {k: v / n_grad for k, v in sums.items()}

    # --- main loop ------------------------------------------------------------------------------
    def learn(self, total_env_steps: int | None = None,
              callback: Callable[[dict], None] | None = None) -> list[dict]:
        """Train until ``env_steps >= total_env_steps`` (absolute, so a resumed run continues to the same
        target; default ``cfg.total_env_steps``). Returns the history: one metrics dict per training step
        (``env_steps``, ``episode_return`` (mean undiscounted task reward of the episodes finished in the
        batch, NaN if none), ``episode_return_penalized``, ``queries_per_1000_steps``, ``mean_hold``,
        ``query_ratio``, ``cost`` (= lambda), losses, ``fps``). ``callback(metrics)`` is called after each."""
        total = int(total_env_steps if total_env_steps is not None else self.cfg.total_env_steps)
        if total <= 0:
            raise ValueError(f"total_env_steps must be > 0, got {total}")
        from tqdm.auto import tqdm

        writer = None
        if self.out_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.out_dir.mkdir(parents=True, exist_ok=True)
            # on resume, drop events a crashed run wrote past the checkpoint
            writer = SummaryWriter(str(self.out_dir), purge_step=self.env_steps or None)
        self._start()
        bar = tqdm(total=total, initial=min(self.env_steps, total), disable=not self.progress, unit="step",
                   dynamic_ncols=True, desc="ppo")
        try:
            while self.env_steps < total:
                t0 = time.perf_counter()
                cost_used = float(torch.as_tensor(self.env.cost))
                batch = self._rollout()
                losses = self._update(batch)
                ratio = float(decision_query_ratio(batch.episode_time, batch.steps, self.cfg.gamma))
                if self.dual is not None:
                    self.env.cost = self.dual.update(ratio)
                steps = int(batch.steps.sum())
                decisions = int((batch.steps > 0).sum())
                self.env_steps += steps
                self.iteration += 1
                eps = batch.episodes
                mean = lambda x: float(x.double().mean()) if x.numel() else math.nan  # noqa: E731
                metrics = dict(
                    iteration=self.iteration, env_steps=self.env_steps, batch_env_steps=steps,
                    episode_return=mean(eps["return"]), episode_return_penalized=mean(eps["return_penalized"]),
                    episode_length=mean(eps["length"]), episode_queries=mean(eps["queries"]),
                    episodes=int(eps["return"].numel()),
                    queries_per_1000_steps=1000.0 * decisions / max(steps, 1), mean_hold=steps / max(decisions, 1),
                    query_ratio=ratio, cost=cost_used, next_cost=float(torch.as_tensor(self.env.cost)),
                    decision_reward=float(batch.reward.double().mean()),
                    action_std=float(self.policy.log_std.detach().exp().mean()),
                    fps=steps / max(time.perf_counter() - t0, 1e-9), **losses)
                self.history.append(metrics)
                if writer is not None:
                    for k, v in metrics.items():
                        if k != "iteration" and not (isinstance(v, float) and math.isnan(v)):
                            writer.add_scalar(f"train/{k}", v, self.env_steps)
                if callback is not None:
                    callback(metrics)
                bar.update(min(self.env_steps, total) - bar.n)
                bar.set_postfix(ret=f"{metrics['episode_return']:.2f}", q1k=f"{metrics['queries_per_1000_steps']:.0f}",
                                c=f"{metrics['cost']:.3f}")
                if (self.out_dir is not None and self.cfg.checkpoint_interval
                        and self.iteration % self.cfg.checkpoint_interval == 0):
                    self.save()
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        if self.out_dir is not None:
            self.save()
        return self.history

    # --- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        rng = {"generator": self.generator.get_state(), "torch": torch.get_rng_state()}
        if self.device.type == "cuda":
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        return {
            "format": _FORMAT, "config": self.cfg.to_dict(), "model_args": self.model_args,
            "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "dual": self.dual.state_dict() if self.dual else None,
            "env_steps": self.env_steps, "iteration": self.iteration, "history": self.history, "rng": rng,
            "obs": self._obs, "critic_obs": self._critic_obs,
            "wrapper": self.env.state_dict(), "env": _snapshot(self.env.env),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != _FORMAT:
            raise ValueError(f"not a {_FORMAT} checkpoint (format={state.get('format')!r})")
        if state["model_args"] != self.model_args:
            raise ValueError(f"checkpoint networks {state['model_args']} do not match this env/config "
                             f"{self.model_args}")
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.dual is not None and state["dual"] is not None:
            self.dual.load_state_dict(state["dual"])
        self.env_steps, self.iteration = int(state["env_steps"]), int(state["iteration"])
        self.history = list(state["history"])
        self.generator.set_state(state["rng"]["generator"])
        torch.set_rng_state(state["rng"]["torch"])
        if "cuda" in state["rng"] and self.device.type == "cuda":
            torch.cuda.set_rng_state(state["rng"]["cuda"], self.device)
        to_dev = lambda x: None if x is None else x.to(self.device)  # noqa: E731
        self._obs, self._critic_obs = to_dev(state["obs"]), to_dev(state["critic_obs"])
        self.env.load_state_dict(state["wrapper"])
        _restore(self.env.env, state["env"])
        if self.dual is not None:
            self.env.cost = self.dual.value

    def save(self, path: str | os.PathLike | None = None) -> Path:
        """Write the full training state (atomically) to ``path`` or ``out_dir/checkpoint.pt``."""
        if path is None:
            if self.out_dir is None:
                raise ValueError("no path given and the runner has no out_dir")
            path = self.out_dir / CHECKPOINT_NAME
        path = Path(path).expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        return path

    def load(self, path: str | os.PathLike) -> None:
        """Restore a checkpoint written by ``save`` into this runner (same env class and settings)."""
        self.load_state_dict(_read(path))

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, env, out_dir: str | os.PathLike | None = None,
                        progress: bool = True) -> "PPORunner":
        """Rebuild a runner with the checkpoint's config on ``env`` and restore its state (resume)."""
        state = _read(path)
        runner = cls(env, PPOConfig.from_dict(state["config"]), out_dir=out_dir, progress=progress)
        runner.load_state_dict(state)
        return runner


def _read(path) -> dict:
    path = Path(path).expanduser()
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    # RNG states must stay CPU byte tensors; the loaders move everything else to the device
    return torch.load(path, map_location="cpu", weights_only=True)


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[ActorCritic, PPOConfig]:
    """Load the trained ``ActorCritic`` (eval mode, normalisers included) and its config from a checkpoint
    (file or run directory). Use ``policy.act(obs)`` -> (u, duration)."""
    state = _read(path)
    args = dict(state["model_args"])
    policy = ActorCritic(**args).to(device)
    policy.load_state_dict(state["policy"])
    policy.eval()
    return policy, PPOConfig.from_dict(state["config"])


@torch.no_grad()
def evaluate_policy(policy: ActorCritic, env, seed: int | None = None, deterministic: bool = True,
                    generator: torch.Generator | None = None) -> dict[str, Tensor]:
    """Run the first episode of every env of a ``TimeAdaptiveVecEnv`` with ``policy`` (envs that finish
    early keep stepping, their later episodes are ignored). Returns per-episode ``[num_envs]`` tensors:
    ``return`` (undiscounted task reward), ``return_penalized`` (minus ``env.cost`` per query),
    ``length``, ``queries``, ``query_ratio`` ((1 - gamma) sum_t gamma^t q_t) and ``mean_hold``."""
    obs = env.reset(seed=seed)
    n = env.num_envs
    done_once = torch.zeros(n, dtype=torch.bool, device=env.device)
    out = {k: torch.zeros(n, dtype=torch.float64, device=env.device)
           for k in ("return", "length", "queries", "query_ratio")}
    fixed = env.num_durations == 1
    while not bool(done_once.all()):
        if deterministic:
            u, dur = policy.act(obs, deterministic=True)
        else:
            u, idx, _ = policy.sample(obs, generator)
            u, dur = u.clamp(-1.0, 1.0), idx + 1
        duration = None if env.fixed_hold is not None else (torch.ones_like(dur) if fixed else dur)
        obs, _, term, trunc, info = env.step(u, duration)
        new = (term | trunc) & ~done_once
        for k, key in (("return", "episode_return"), ("length", "episode_length"), ("queries", "episode_queries"),
                       ("query_ratio", "episode_query_ratio")):
            out[k] = torch.where(new, info[key].to(torch.float64), out[k])
        done_once |= new
    out["return_penalized"] = out["return"] - float(torch.as_tensor(env.cost)) * out["queries"]
    out["mean_hold"] = out["length"] / out["queries"]
    return out
