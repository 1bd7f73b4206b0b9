"""A Go1 training run: its settings (the ``tarc go1 train`` flags), PPO preset and env.

Variants (paper sections 4-5, appendix A):

* ``tarc``: the time-adaptive policy, hold duration in {1..max_hold} 50 Hz steps (TARC-i, f_min =
  50 / i Hz), the episode time t / T in the actor's and the critic's observation, per-decision
  reward R = sum_j gamma^j r_j - c (eq. 3) with a fixed query cost c (soft constraint, the paper's
  c = 0.005) or, given a budget K, c tuned by dual ascent (eq. 4); ``--pin-hold`` keeps all of it
  but holds every decision for i steps (no duration head), an ablation of the choice of hold;
* ``fixed``: PPO at a fixed rate of 50, 20, 12.5, 10 or 5 Hz: each action held for 1, 2.5, 4, 5 or
  10 of the 50 Hz steps (``TimeAdaptiveVecEnv(fixed_hold=...)``), no time feature, no query cost
  (every decision is a query, so a constant c would not change the optimal policy).

The baselines repeat actions on the 50 Hz env, so every method is scored on the same per-step
reward over the same 1000-step episodes. (The authors instead multiply Playground's ctrl_dt by
{1, 4, 5, 10} and divide the episode length; with Playground's sim_dt 0.004 their 20 Hz, ctrl_dt
0.05, would be round(12.5) = 12 physics steps, i.e. 20.8 Hz.) 20 Hz is 2.5 steps, not an integer:
the hold alternates 3 and 2 steps so that decision n of an episode starts at step ceil(2.5 n),
exactly 20 Hz on average (400 queries per 1000 steps), each hold 60 or 40 ms.

PPO (:func:`make_ppo_config`) has Playground's Go1 joystick settings (Brax PPO): unroll 20,
4 passes, 32 minibatches, gamma 0.97, learning rate 3e-4, entropy 1e-2, clip 0.3, GAE lambda 0.95,
gradient-norm clip 1.0, policy and value MLPs (512, 256, 128) with swish, observation
normalisation and the asymmetric critic on the 123-D privileged observation. Two differences:
our Gaussian policy's actions are clipped to [-1, 1] where Brax squashes a tanh-normal, with its
initial std (softplus(0) + 0.001 = 0.694) as the Gaussian's state-independent initial std; and a
timeout is bootstrapped where Brax masks it out.

Data flows env -> wrapper -> agent -> trainer: :func:`make_env` builds ``Go1VecEnv`` inside a
``TimeAdaptiveVecEnv``; :func:`make_ppo_config` gives the runner c and K;
``robots.common.run.train`` trains the run into its folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from robots.common.spec import VARIANTS, PPOVariantConfig
from robots.go1.env import F_MAX, Go1EnvConfig, Go1VecEnv
from tarc_core.ppo import PPOConfig
from tarc_core.settings import int_at_least, nonneg_float, one_of, setting, unit_budget
from tarc_core.wrappers import TimeAdaptiveVecEnv

__all__ = ["F_MAX", "RATES", "VARIANTS", "RUN_CONFIG", "PAPER_NUM_ENVS", "Go1TrainConfig", "make_env",
           "make_ppo_config"]

RATES: dict[float, float] = {50.0: 1, 20.0: 2.5, 12.5: 4, 10.0: 5, 5.0: 10}
"""Fixed control rates of the baselines (Hz) and their hold in 50 Hz steps (module docstring for 20 Hz)."""
RUN_CONFIG = "go1.json"
PAPER_NUM_ENVS = 8192
"""Playground's and the paper's parallel envs; with them one training step is one 20-decision unroll of
every env in 32 minibatches of 256 sequences."""
BRAX_INIT_STD = math.log(2.0) + 1e-3
"""Brax's initial policy std: softplus(0) + min_std 0.001 (before its tanh)."""
DUAL_LR, DUAL_MAX = 0.0025, 0.05
"""Dual ascent on the Go1's reward scale: a step of c / 2 per unit of ratio error, as the RC car's
default 0.05 is for its c = 0.1 (Go1 rewards are dt-scaled, ~0.02 per step at best, and the paper's
c is 0.005), and lambda bounded by 0.05, where the paper's reward collapses. With the RC car's 0.05
lambda jumped to 0.019 in one update at K = 0.3 and the policy fell in every episode."""


def _device(text: str) -> str:
    """A torch device name (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    import argparse

    import torch

    try:
        torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"device must be a torch device such as cpu, cuda or cuda:1, "
                                         f"got {text!r}") from None
    return text


@dataclass
class Go1TrainConfig(PPOVariantConfig):
    """One Go1 training run. Defaults are the paper's TARC-4 setting (appendix A), except the number
    of parallel envs (``num_envs``)."""

    ROBOT: ClassVar[str] = "go1"
    RUN_CONFIG: ClassVar[str] = RUN_CONFIG
    RATES: ClassVar[dict[float, float]] = RATES
    RESUME_OVERRIDES: ClassVar[tuple[str, ...]] = ("steps", "compile", "nthread", "device")

    cost: float = setting(0.005, "soft constraint: query cost c per decision (default: the paper's 0.005)",
                          parse=nonneg_float("cost"), group="constraint")
    cost_warmup: int = setting(0, "soft constraint: env steps over which c ramps linearly from 0 (ours; default: 0, "
                               "the paper's constant c)", parse=int_at_least("cost-warmup", 0))
    budget: float | None = setting(None, "hard constraint: discounted query ratio K in (0, 1], c tuned by dual "
                                   "ascent (eq. 4); the paper uses 0.3, 0.4, 0.6, 0.7", parse=unit_budget,
                                   group="constraint")
    lambda0: float = setting(0.0, "hard constraint: initial lambda (default: 0: the policy starts free and lambda "
                             "rises until the realised ratio meets K)", parse=nonneg_float("lambda0"))
    dual_lr: float = setting(DUAL_LR, f"hard constraint: dual step size on the ratio scale (default: {DUAL_LR:g}, "
                             "c / 2 per unit of ratio error)", parse=nonneg_float("dual-lr"))
    rate: float = setting(50.0, "fixed variant: 50, 20, 12.5, 10 or 5 Hz (20 Hz alternates holds of 3 and 2 "
                          "steps) (default: 50)", parse=one_of("rate", RATES, "Hz"))
    seed: int = setting(0, "training seed: policy, random streams, domain randomisation (default: 0)",
                        parse=int_at_least("seed", 0))
    steps: int = setting(600_000_000, "env steps at 50 Hz (default: the paper's 600000000, 3 x Playground's "
                         "200M)", parse=int_at_least("steps", 1))
    num_envs: int = setting(1024, "parallel robots (default: 1024, as many env steps per second on the CPU "
                            "as more; the paper: 8192 on a GPU)", parse=int_at_least("envs", 1), flag="envs")
    nthread: int | None = setting(None, "threads of the MuJoCo physics pool (default: one per CPU)",
                                  parse=int_at_least("physics-threads", 1), flag="physics-threads")
    device: str | None = setting(None, "learner device (networks and PPO updates), e.g. cuda; the simulator "
                                 "stays on the CPU; --resume may change it (default: the CPU)", parse=_device)
    compile: bool = setting(False, "torch.compile the PPO minibatch step (off by default: at these network sizes "
                            "the compiled step measured 4.5x slower than eager on the CPU, after recompiles)")

    def __post_init__(self) -> None:
        self.check_variant()
        if self.cost_warmup and self.budget is not None:
            raise ValueError("--cost-warmup applies to the soft constraint only (with --budget, c is lambda)")
        if self.nthread is not None and int(self.nthread) < 1:
            raise ValueError(f"physics-threads must be >= 1, got {self.nthread!r}")


def make_env(cfg: Go1TrainConfig, gamma: float, num_envs: int | None = None, seed: int | None = None,
             **options: Any) -> TimeAdaptiveVecEnv:
    """The env of a run: ``Go1VecEnv`` inside the time-adaptive wrapper configured for the variant.
    ``num_envs`` / ``seed`` default to the run's; ``options`` are further :class:`Go1EnvConfig`
    fields (e.g. ``command_schedule``, ``scripted_push``, ``pushes``, ``domain_randomization``,
    ``record``) for evaluation."""
    env_cfg = Go1EnvConfig(num_envs=num_envs or cfg.num_envs, nthread=options.pop("nthread", cfg.nthread), **options)
    base = Go1VecEnv(env_cfg, seed=cfg.seed if seed is None else seed)
    fixed = cfg.fixed_hold
    return TimeAdaptiveVecEnv(base, max_hold=math.ceil(fixed or cfg.max_hold), gamma=gamma,
                              time_feature=cfg.time_feature, fixed_hold=fixed)


def _minibatches(num_envs: int, most: int = 32) -> int:
    """The largest number of minibatches <= ``most`` that splits ``num_envs`` sequences evenly."""
    return max(d for d in range(1, most + 1) if num_envs % d == 0)


def make_ppo_config(cfg: Go1TrainConfig, **overrides: Any) -> PPOConfig:
    """Playground's Go1 PPO settings (module docstring) for this run, with the query cost c (0 for the
    fixed-rate baselines), budget K and learner device. With fewer envs than the paper's 8192 the
    batch shrinks with them, as for the RC car: a training step stays one 20-decision unroll of
    every env (Brax's 256 x 32 = 8192 sequences), split into 32 minibatches (or the largest number
    <= 32 that divides the envs), so batch_size = num_envs / 32."""
    if cfg.device is not None and cfg.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ValueError(f"--device {cfg.device}: no CUDA device is available here; use --device cpu")
    ppo = dict(cfg.method_ppo_settings(), cost_warmup=cfg.cost_warmup, dual_max=DUAL_MAX,
               learning_rate=3e-4, batch_size=256, num_minibatches=32, num_updates_per_batch=4, unroll_length=20,
               gamma=0.97, gae_lambda=0.95, clip_epsilon=0.3, entropy_cost=1e-2, value_cost=0.5, max_grad_norm=1.0,
               normalize_observations=True, normalize_advantage=True, reward_scaling=1.0,
               policy_hidden=(512, 256, 128), critic_hidden=(512, 256, 128), activation="swish",
               init_noise_std=BRAX_INIT_STD, asymmetric_critic=True, compile_update=cfg.compile, device=cfg.device)
    if cfg.num_envs != PAPER_NUM_ENVS:
        ppo["num_minibatches"] = _minibatches(cfg.num_envs)
        ppo["batch_size"] = cfg.num_envs // ppo["num_minibatches"]
    ppo.update(overrides)
    return PPOConfig(**ppo)
