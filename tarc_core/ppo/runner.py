"""The PPO runner: rollout -> update -> dual ascent on c -> logging -> checkpoint, top to bottom.

Data flows one way: ``TimeAdaptiveVecEnv`` (one step = one decision per env; it returns the
unpenalised hold sum of eq. 3) -> ``ActorCritic`` (u and duration heads) -> this runner, which
subtracts the query cost c once (:func:`tarc_core.smdp.penalize`), stores the decisions
(:class:`RolloutStorage`), minimises :func:`compute_ppo_loss` and writes checkpoints and metrics.
The env never sees c.

Query cost (section 3.3): soft constraint, a fixed ``cfg.cost`` (ours: optionally ramped up from 0 over
the first ``cfg.cost_warmup`` env steps); hard constraint, with ``cfg.budget``
K set, c is the dual variable lambda, updated after every training step from the batch's realised
discounted query ratio (:func:`tarc_core.smdp.decision_query_ratio`, eq. 4 on the ratio scale).

Usage::

    env = TimeAdaptiveVecEnv(MyVecEnv(num_envs=2048), max_hold=4, gamma=0.9)   # TARC-4
    runner = PPORunner(env, PPOConfig(cost=0.1), out_dir="runs/tarc4")           # or budget=0.3
    history = runner.learn(75_000_000)            # TensorBoard + checkpoint.pt in runs/tarc4
    PPORunner.from_checkpoint("runs/tarc4", env, out_dir="runs/tarc4").learn(75_000_000)  # exact resume
    policy, cfg = load_policy("runs/tarc4")       # policy.act(obs) -> (u, duration)

The fixed-rate baselines use the same runner on ``TimeAdaptiveVecEnv(..., fixed_hold=n)`` (no
duration head).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from tarc_core.allocator import retain_freed_memory
from tarc_core.lagrangian import DualAscent
from tarc_core.logger import TrainLogger
from tarc_core.modules import ActorCritic
from tarc_core.ppo.algorithm import PPOConfig, compute_ppo_loss
from tarc_core.ppo.checkpoint import CHECKPOINT_NAME, FORMAT, read_checkpoint, save_checkpoint
from tarc_core.ppo.storage import RolloutStorage
from tarc_core.smdp import decision_query_ratio, penalize

__all__ = ["PPORunner"]

RESUME_FIELDS = ("total_env_steps", "compile_update", "checkpoint_interval", "device")
"""``PPOConfig`` fields a resume may change (:meth:`PPORunner.from_checkpoint`)."""
MODEL_ARG_DEFAULTS = {"separate_hold_net": False}
"""Network arguments that checkpoints written before they existed do not record, at the value those had."""
_MOVED_SEED_STRIDE = 1_000_003
LOSS_KEYS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
INIT_HOLD_PROB = 0.9
"""Probability of ``PPOConfig.init_hold`` at the start (TARC-4: mean hold 3.8, near where a uniform start
arrives after its first ~10M RC-car env steps)."""
_LOSS_INPUTS = ("obs", "critic_obs", "next_critic_obs", "u", "idx", "logp", "reward", "steps", "terminated",
                "truncated")


class _LossModule(nn.Module):
    """``compute_ppo_loss`` of ``policy`` as a module, so that ``torch.func`` differentiates it with respect to
    substituted parameters (``param_names``, in ``policy.parameters()`` order)."""

    def __init__(self, policy: ActorCritic, cfg: PPOConfig):
        super().__init__()
        self.policy, self.cfg = policy, cfg
        self.param_names = [name for name, _ in self.named_parameters()]

    def forward(self, mb: dict[str, Tensor]):
        return compute_ppo_loss(self.policy, mb, self.cfg)


class PPORunner:
    """Trains an ``ActorCritic`` with PPO on a ``TimeAdaptiveVecEnv``.

    Args:
        env: a ``tarc_core.wrappers.TimeAdaptiveVecEnv`` (its ``gamma`` must equal ``cfg.gamma`` and its
            ``num_envs`` ``cfg.num_envs``).
        cfg: ``PPOConfig``.
        out_dir: where TensorBoard events and ``checkpoint.pt`` go (None: nothing is written).
        progress: show a progress bar.

    The learner (networks, rollout storage, updates) runs on ``cfg.device`` (default: the env's device),
    e.g. on a GPU while the simulator stays on the CPU.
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
        self.env_device = torch.device(env.device)
        self.device = torch.device(cfg.device) if cfg.device else self.env_device  # the learner's
        if self.device.type == "cpu":  # the update's activations are reused, not page-faulted in anew each minibatch
            retain_freed_memory()
        self.model_args = dict(
            obs_dim=int(env.obs_dim), action_dim=int(env.action_dim), num_durations=int(env.num_durations),
            critic_obs_dim=int(env.privileged_obs_dim) if cfg.asymmetric_critic else None,
            policy_hidden=list(cfg.policy_hidden), critic_hidden=list(cfg.critic_hidden),
            activation=cfg.activation, init_noise_std=cfg.init_noise_std,
            normalize_observations=cfg.normalize_observations, separate_hold_net=cfg.separate_hold_net)
        holds = self.model_args["num_durations"]
        if cfg.init_hold is not None and (holds == 1 or cfg.init_hold > holds):
            raise ValueError(f"PPOConfig.init_hold ({cfg.init_hold}) needs a duration head with that hold; the env "
                             f"allows holds 1..{holds}" + (" (a fixed hold: no duration head)" if holds == 1 else ""))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.policy = ActorCritic(**self.model_args).to(self.device)
        if cfg.init_hold is not None:
            self.policy.start_at_hold(cfg.init_hold, INIT_HOLD_PROB)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=cfg.learning_rate)
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.dual = (DualAscent(cfg.budget, cfg.dual_lr, init=min(cfg.dual_init, cfg.dual_max), max_value=cfg.dual_max)
                     if cfg.budget is not None else None)
        self.env_steps = 0
        self.iteration = 0
        self.history: list[dict] = []
        self._obs: Tensor | None = None
        self._critic_obs: Tensor | None = None
        self._step: Callable[..., Tensor] | None = None  # the compiled minibatch step (compile_update)
        self._loss_module: _LossModule | None = None

    @property
    def cost(self) -> float:
        """The query cost c now: the soft-constraint cost (during ``cost_warmup`` a linear ramp from 0 by env
        steps), or the dual variable lambda (eq. 4)."""
        if self.dual is not None:
            return self.dual.value
        ramp = min(1.0, self.env_steps / self.cfg.cost_warmup) if self.cfg.cost_warmup else 1.0
        return float(self.cfg.cost) * ramp

    # --- rollout --------------------------------------------------------------------------------
    def _critic_view(self, obs: Tensor, info: dict, final: bool) -> Tensor:
        if not self.cfg.asymmetric_critic:
            return info["final_obs"] if final else obs
        return info["final_privileged_obs"] if final else info["privileged_obs"]

    def _start(self) -> None:
        if self._obs is None:
            self._obs = self.env.reset(seed=self.cfg.seed).to(self.device)
            self._critic_obs = (self.env.get_privileged_obs().to(self.device) if self.cfg.asymmetric_critic
                                else self._obs)

    @torch.no_grad()
    def _rollout(self, cost: float) -> RolloutStorage:
        cfg, env = self.cfg, self.env
        storage = RolloutStorage()
        fixed = env.num_durations == 1
        for _ in range(cfg.unrolls_per_training_step):
            for _ in range(cfg.unroll_length):
                obs, cobs = self._obs, self._critic_obs
                u, idx, logp = self.policy.sample(obs, self.generator)
                duration = None if env.fixed_hold is not None else (torch.ones_like(idx) if fixed else idx + 1)
                next_obs, _, term, trunc, info = self._env_step(u.clamp(-1.0, 1.0), duration)
                done = term | trunc
                next_c = self._critic_view(next_obs, info, final=False)
                final_c = self._critic_view(next_obs, info, final=True)
                reward = penalize(info["reward_unpenalized"], 1, cost).to(env.dtype)  # eq. 3
                storage.add(obs=obs, critic_obs=cobs, next_critic_obs=torch.where(done.unsqueeze(-1), final_c, next_c),
                            u=u, idx=idx, logp=logp, reward=reward * cfg.reward_scaling, steps=info["steps"],
                            terminated=term, truncated=trunc, episode_time=info["episode_time"])
                if bool(done.any()):
                    ret, q = info["episode_return"][done], info["episode_queries"][done]
                    storage.add_episodes(**{"return": ret, "return_penalized": penalize(ret, q.to(ret.dtype), cost),
                                            "length": info["episode_length"][done], "queries": q,
                                            "query_ratio": info["episode_query_ratio"][done]})
                self._obs, self._critic_obs = next_obs, next_c
            storage.close_sequence()
        return storage.finish()

    def _env_step(self, u: Tensor, duration: Tensor | None):
        """``env.step`` across devices: the decision to the env's device, its results to the learner's
        (no copies when both are the same device)."""
        if self.env_device == self.device:
            return self.env.step(u, duration)
        on_env = lambda x: None if x is None else x.to(self.env_device)  # noqa: E731
        out = self.env.step(on_env(u), on_env(duration))
        info = {k: v.to(self.device) if isinstance(v, Tensor) else v for k, v in out[4].items()}
        return (*(x.to(self.device) for x in out[:4]), info)

    # --- update ---------------------------------------------------------------------------------
    def _update(self, storage: RolloutStorage) -> dict:
        cfg, pol = self.cfg, self.policy
        pol.obs_norm.update(storage.data["obs"])
        if pol.critic_norm is not None:
            pol.critic_norm.update(storage.data["critic_obs"])
        if cfg.compile_update:
            return self._fused_update(storage)
        sums = torch.zeros(len(LOSS_KEYS), dtype=torch.float64, device=self.device)
        n_grad = 0
        for _ in range(cfg.num_updates_per_batch):
            for mb in storage.minibatches(cfg.num_minibatches, cfg.batch_size, self.generator, self.device):
                sums += self._minibatch_step(mb).double()
                n_grad += 1
        return dict(zip(LOSS_KEYS, (sums / n_grad).tolist()))

    def _minibatch_step(self, mb: dict[str, Tensor]) -> Tensor:
        """One gradient step (loss, backward, clip, Adam); returns the loss statistics in ``LOSS_KEYS`` order."""
        loss, stats = compute_ppo_loss(self.policy, mb, self.cfg)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.max_grad_norm)
        self.optimizer.step()
        return torch.stack([stats[k] for k in LOSS_KEYS])

    # The compiled update (``compile_update``): the same gradient steps as ``_minibatch_step``, each one graph
    # (minibatch gather, loss, its gradient by ``torch.func``, the norm clip and Adam on the optimizer's own
    # state tensors). Eager autograd plus ``torch.optim`` break a compiled step into six graphs whose guards,
    # wrappers and autograd bookkeeping cost about as much as the small networks' arithmetic.
    def _fused_update(self, storage: RolloutStorage) -> dict:
        cfg, opt = self.cfg, self.optimizer
        (group,) = opt.param_groups
        if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("the compiled update implements plain Adam (no weight decay, amsgrad or maximize)")
        params = list(self.policy.parameters())
        step_dtype = torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32  # as torch.optim
        for p in params:  # torch.optim.Adam's lazy state, so that its state_dict (and an eager resume) is unchanged
            if not opt.state[p]:
                opt.state[p] = {"step": torch.zeros((), dtype=step_dtype),
                                "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                                "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
        states = [opt.state[p] for p in params]
        if self._step is None:
            # static kernels per final_index size; the thread count is named so that it is part of Inductor's
            # cache key (by default a kernel compiled for 2 OpenMP threads is reused by a 1-thread process,
            # whose loops then wait at every barrier)
            self._loss_module = _LossModule(self.policy, cfg)
            self._step = torch.compile(self._fused_step, dynamic=False, fullgraph=True,
                                       options={"cpp.threads": torch.get_num_threads()})
        data = {k: storage.data[k] for k in _LOSS_INPUTS}
        tensors = ([p.detach() for p in params], [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states])
        lr, (beta1, beta2), eps = float(group["lr"]), group["betas"], group["eps"]
        t0 = int(states[0]["step"])
        n = cfg.num_updates_per_batch * cfg.num_minibatches
        # Adam's bias corrections in Python floats, as torch.optim computes them: sqrt(1 - beta2^t), -lr / (1 - beta1^t)
        scalars = torch.tensor([[(1 - beta2 ** t) ** 0.5, -lr / (1 - beta1 ** t)] for t in range(t0 + 1, t0 + n + 1)],
                               dtype=params[0].dtype, device=self.device)
        consts = torch.tensor([1.0 - beta1, beta2, 1.0 - beta2, eps, cfg.max_grad_norm or 0.0],
                              dtype=params[0].dtype, device=self.device)
        sums = torch.zeros(len(LOSS_KEYS), dtype=torch.float64, device=self.device)
        i = 0
        for _ in range(cfg.num_updates_per_batch):
            for ids, at in storage.minibatch_indices(cfg.num_minibatches, cfg.batch_size, self.generator, self.device):
                # final_index's padded size changes with the number of ended episodes: one graph for every size
                # (recompiling the whole step for a new one would take a minute)
                torch._dynamo.mark_dynamic(at, 0)
                sums += self._step(*tensors, data, ids, at, scalars[i], consts).double()
                i += 1
        torch._foreach_add_([s["step"] for s in states], float(n))
        return dict(zip(LOSS_KEYS, (sums / n).tolist()))

    def _fused_step(self, params: list[Tensor], exp_avgs: list[Tensor], exp_avg_sqs: list[Tensor],
                    data: dict[str, Tensor], ids: Tensor, at: Tensor, scalars: Tensor, consts: Tensor) -> Tensor:
        """One gradient step on the sequences ``ids`` of ``data`` (``at``: their ``final_index``), updating
        ``params`` (the policy's parameters, detached) and Adam's moments in place. ``scalars``: this step's
        sqrt(1 - beta2^t) and -lr / (1 - beta1^t); ``consts``: 1 - beta1, beta2, 1 - beta2, eps, max_grad_norm.
        Returns the loss statistics in ``LOSS_KEYS`` order."""
        mb = {k: v[:, ids] for k, v in data.items()}
        mb["final_index"] = at
        names = self._loss_module.param_names

        def loss(p: list[Tensor]):
            return torch.func.functional_call(self._loss_module, dict(zip(names, p)), (mb,))

        grads, (_, stats) = torch.func.grad_and_value(loss, has_aux=True)(params)
        if self.cfg.max_grad_norm:  # clip_grad_norm_'s operations
            total = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
            coef = (consts[4] / (total + 1e-6)).clamp(max=1.0)
            grads = [g * coef for g in grads]
        for p, g, m, v in zip(params, grads, exp_avgs, exp_avg_sqs):  # torch.optim.Adam's single-tensor step
            m.lerp_(g, consts[0])
            v.mul_(consts[1]).addcmul_(g, g * consts[2])
            p.add_(scalars[1] * (m / (v.sqrt() / scalars[0] + consts[3])))
        return torch.stack([stats[k] for k in LOSS_KEYS])

    # --- main loop ------------------------------------------------------------------------------
    def learn(self, total_env_steps: int | None = None,
              callback: Callable[[dict], None] | None = None) -> list[dict]:
        """Train until ``env_steps >= total_env_steps`` (absolute, so a resumed run continues to the same
        target; default ``cfg.total_env_steps``). Returns the history: one metrics dict per training step
        (``env_steps``, ``episode_return`` (mean undiscounted task reward of the episodes finished in the
        batch, NaN if none), ``episode_return_penalized``, ``queries_per_1000_steps``, ``mean_hold``,
        ``query_ratio``, ``cost`` (c used in the batch), ``next_cost``, losses, ``fps``).
        ``callback(metrics)`` is called after each."""
        total = int(total_env_steps if total_env_steps is not None else self.cfg.total_env_steps)
        if total <= 0:
            raise ValueError(f"total_env_steps must be > 0, got {total}")
        self._start()
        with TrainLogger(self.out_dir, total=total, initial=self.env_steps, desc="ppo",
                         progress=self.progress) as log:
            while self.env_steps < total:
                t0 = time.perf_counter()
                cost = self.cost
                storage = self._rollout(cost)
                losses = self._update(storage)
                steps_k = storage.data["steps"]
                ratio = float(decision_query_ratio(storage.data["episode_time"], steps_k, self.cfg.gamma))
                if self.dual is not None:
                    self.dual.update(ratio)
                steps, decisions = int(steps_k.sum()), int((steps_k > 0).sum())
                self.env_steps += steps
                self.iteration += 1
                eps = storage.episodes
                mean = lambda x: float(x.double().mean()) if x.numel() else math.nan  # noqa: E731
                metrics = dict(
                    iteration=self.iteration, env_steps=self.env_steps, batch_env_steps=steps,
                    episode_return=mean(eps["return"]), episode_return_penalized=mean(eps["return_penalized"]),
                    episode_length=mean(eps["length"]), episode_queries=mean(eps["queries"]),
                    episodes=int(eps["return"].numel()),
                    queries_per_1000_steps=1000.0 * decisions / max(steps, 1), mean_hold=steps / max(decisions, 1),
                    query_ratio=ratio, cost=cost, next_cost=self.cost,
                    decision_reward=float(storage.data["reward"].double().mean()),
                    action_std=float(self.policy.log_std.detach().exp().mean()),
                    unstable_resets=int(getattr(self.env.env, "unstable_resets", 0)),
                    fps=steps / max(time.perf_counter() - t0, 1e-9), **losses)
                self.history.append(metrics)
                log.scalars({k: v for k, v in metrics.items() if k != "iteration"}, self.env_steps, prefix="train")
                if callback is not None:
                    callback(metrics)
                log.advance(self.env_steps, ret=f"{metrics['episode_return']:.2f}",
                            q1k=f"{metrics['queries_per_1000_steps']:.0f}", c=f"{cost:.3f}")
                if (self.out_dir is not None and self.cfg.checkpoint_interval
                        and self.iteration % self.cfg.checkpoint_interval == 0):
                    self.save()
        if self.out_dir is not None:
            self.save()
        return self.history

    # --- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        rng = {"generator": self.generator.get_state(), "torch": torch.get_rng_state()}
        if self.device.type == "cuda":
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        return {
            "format": FORMAT, "config": self.cfg.to_dict(), "model_args": self.model_args,
            "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "dual": self.dual.state_dict() if self.dual else None,
            "env_steps": self.env_steps, "iteration": self.iteration, "history": self.history, "rng": rng,
            "obs": self._obs, "critic_obs": self._critic_obs,
            "wrapper": self.env.state_dict(), "env": self.env.env.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} checkpoint (format={state.get('format')!r})")
        if {**MODEL_ARG_DEFAULTS, **state["model_args"]} != self.model_args:
            raise ValueError(f"checkpoint networks {state['model_args']} do not match this env/config "
                             f"{self.model_args}")
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.dual is not None and state["dual"] is not None:
            self.dual.load_state_dict(state["dual"])
        self.env_steps, self.iteration = int(state["env_steps"]), int(state["iteration"])
        self.history = list(state["history"])
        torch.set_rng_state(state["rng"]["torch"])
        saved = torch.device(state["config"].get("device") or self.env_device)
        if saved.type == self.device.type:
            self.generator.set_state(state["rng"]["generator"])
            if "cuda" in state["rng"] and self.device.type == "cuda":
                torch.cuda.set_rng_state(state["rng"]["cuda"], self.device)
        else:  # a generator's state belongs to its device: a moved learner draws a new stream, seeded per iteration
            self.generator.manual_seed(self.cfg.seed + _MOVED_SEED_STRIDE * self.iteration)
        to_dev = lambda x: None if x is None else x.to(self.device)  # noqa: E731
        self._obs, self._critic_obs = to_dev(state["obs"]), to_dev(state["critic_obs"])
        self.env.load_state_dict(state["wrapper"])
        self.env.env.load_state_dict(state["env"])

    def save(self, path: str | os.PathLike | None = None) -> Path:
        """Write the full training state (atomically) to ``path`` or ``out_dir/checkpoint.pt``."""
        if path is None:
            if self.out_dir is None:
                raise ValueError("no path given and the runner has no out_dir")
            path = self.out_dir / CHECKPOINT_NAME
        return save_checkpoint(self.state_dict(), path)

    def load(self, path: str | os.PathLike) -> None:
        """Restore a checkpoint written by ``save`` into this runner (same env class and settings)."""
        self.load_state_dict(read_checkpoint(path))

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, env, out_dir: str | os.PathLike | None = None,
                        progress: bool = True, **overrides: Any) -> "PPORunner":
        """Rebuild a runner with the checkpoint's config on ``env`` and restore its state (resume).
        ``overrides`` replace the config fields of :data:`RESUME_FIELDS`, which do not change the method:
        the step target, the compiled update, the checkpoint interval and the learner's device (on the same
        device the resume is exact; on another one the minibatch order continues from a new stream)."""
        bad = sorted(set(overrides) - set(RESUME_FIELDS))
        if bad:
            raise ValueError(f"cannot change {', '.join(bad)} when resuming; allowed: {', '.join(RESUME_FIELDS)}")
        state = read_checkpoint(path)
        runner = cls(env, PPOConfig.from_dict({**state["config"], **overrides}), out_dir=out_dir, progress=progress)
        runner.load_state_dict(state)
        return runner
