"""An RC-car training run: its settings (the ``tarc rccar train`` flags), PPO preset and env.

Variants (paper section 4 and appendix C):

* ``tarc``: the time-adaptive policy, duration in {1..max_hold} (TARC-i, f_min = 30 / i Hz), the
  episode time t / T in the observation, per-decision reward R = sum_j gamma^j r_j - c (eq. 3) with
  a fixed query cost c (soft constraint) or, given a budget K, c tuned by dual ascent (eq. 4);
  ``--pin-hold`` keeps all of it but holds every decision for i steps (no duration head): the
  ablation that separates learning the hold from the rest of TARC's formulation;
* ``fixed``: PPO at a fixed rate of 30, 10 or 7.5 Hz (action repeat 1, 3 or 4), the same network,
  reward and per-step discount, no time feature and no query cost (every decision is a query, so a
  constant c would not change the optimal policy).

Data flows env -> wrapper -> agent -> trainer: :func:`make_env` builds ``RCCarVecEnv`` inside a
``TimeAdaptiveVecEnv`` (unpenalised eq.-3 sums); :func:`make_ppo_config` gives the runner c and K;
``robots.common.run.train`` trains the run into its folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from robots.common.spec import VARIANTS, PPOVariantConfig
from robots.rccar.env import RCCarEnvConfig, RCCarVecEnv
from robots.rccar.sim import DT
from tarc_core.ppo import PPOConfig
from tarc_core.settings import int_at_least, nonneg_float, one_of, setting, unit_budget
from tarc_core.wrappers import TimeAdaptiveVecEnv

__all__ = ["F_MAX", "RATES", "VARIANTS", "RUN_CONFIG", "RCCarTrainConfig", "make_env", "make_ppo_config"]

F_MAX = 1.0 / DT
RATES: dict[float, int] = {30.0: 1, 10.0: 3, 7.5: 4}
"""Fixed control rates of the paper's baselines (Hz) and their action repeat at f_max = 30 Hz."""
RUN_CONFIG = "rccar.json"


@dataclass
class RCCarTrainConfig(PPOVariantConfig):
    """One RC-car training run. Defaults are the paper's TARC-4 setting (appendix B)."""

    ROBOT: ClassVar[str] = "rccar"
    RUN_CONFIG: ClassVar[str] = RUN_CONFIG
    RATES: ClassVar[dict[float, float]] = RATES
    RESUME_OVERRIDES: ClassVar[tuple[str, ...]] = ("steps", "compile")

    cost: float = setting(0.1, "soft constraint: query cost c per decision (default: 0.1)",
                          parse=nonneg_float("cost"), group="constraint")
    budget: float | None = setting(None, "hard constraint: discounted query ratio K in (0, 1], c tuned by dual "
                                   "ascent (eq. 4)", parse=unit_budget, group="constraint")
    lambda0: float = setting(0.0, "hard constraint: initial lambda (default: 0: the policy starts free and lambda "
                             "rises until the realised ratio meets K)", parse=nonneg_float("lambda0"))
    dual_lr: float = setting(0.05, "hard constraint: dual step size on the ratio scale (default: 0.05, c / 2 per "
                             "unit of ratio error)", parse=nonneg_float("dual-lr"))
    rate: float = setting(30.0, "fixed variant: 30, 10 or 7.5 Hz (default: 30)", parse=one_of("rate", RATES, "Hz"))
    seed: int = setting(0, "training seed (default: 0)", parse=int_at_least("seed", 0))
    steps: int = setting(75_000_000, "env steps at 30 Hz (default: the paper's 75000000)",
                         parse=int_at_least("steps", 1))
    num_envs: int = setting(2048, "parallel cars (default: 2048)", parse=int_at_least("envs", 1), flag="envs")
    compile: bool = setting(True, "skip torch.compile of the simulator step and of the PPO minibatch step "
                            "(compiled: much faster for thousands of cars)")

    def __post_init__(self) -> None:
        self.check_variant()


def make_env(cfg: RCCarTrainConfig, gamma: float, num_envs: int | None = None, starts: str = "train",
             seed: int | None = None, record: bool = False, compile: bool | None = None,
             domain_randomization: bool = True) -> TimeAdaptiveVecEnv:
    """The training (or, with ``starts="eval"``, evaluation) env of a run: RCCarVecEnv inside the
    time-adaptive wrapper configured for the variant."""
    env_cfg = RCCarEnvConfig(num_envs=num_envs or cfg.num_envs, starts=starts, record=record,
                             compile=cfg.compile if compile is None else compile,
                             domain_randomization=domain_randomization)
    base = RCCarVecEnv(env_cfg, seed=cfg.seed if seed is None else seed)
    fixed = cfg.fixed_hold
    return TimeAdaptiveVecEnv(base, max_hold=fixed or cfg.max_hold, gamma=gamma, time_feature=cfg.time_feature,
                              fixed_hold=fixed)


def make_ppo_config(cfg: RCCarTrainConfig, **overrides: Any) -> PPOConfig:
    """The paper's RC-car PPO settings (``PPOConfig`` defaults) for this run, with the query cost c
    (0 for the fixed-rate baselines) and budget K. With fewer cars than the paper's 2048 the batch
    shrinks with them, keeping the paper's 16 unrolls of every env per training step
    (1024 x 32 / 2048) and its 32 minibatches: batch_size = num_envs / 2."""
    ppo = dict(cfg.method_ppo_settings(), compile_update=cfg.compile)
    if cfg.num_envs != PPOConfig.num_envs:  # keep the sequences per training step a multiple of the envs
        ppo["num_minibatches"] = max(1, min(PPOConfig.num_minibatches, cfg.num_envs))
        ppo["batch_size"] = max(1, cfg.num_envs * 16 // ppo["num_minibatches"])
    ppo.update(overrides)
    return PPOConfig(**ppo)
