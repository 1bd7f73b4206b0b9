"""The configuration of a TARC run: task, run length, and the nested policy, SAC and budget settings.

``TrainConfig`` holds a :class:`~tarc_vla.policy.configuration_tarc.TarcConfig` (``policy``), a
:class:`~tarc_core.sac.SACConfig` (``sac``) and a :class:`BudgetConfig` (``budget``), the way
lerobot's training pipeline config holds its policy config. Every setting is declared once, here or
in those classes, with its default and help; ``tarc-vla train`` builds its flags from them and each
class validates itself in ``__post_init__``. A run writes the whole nested configuration as
``train_config.json`` (:func:`tarc_core.settings.to_dict`).

Modes, all on one code path (they only change L's source and c):

* soft cost (default, ``budget.cost = 20``): adaptive L in [l_min, l_max], fixed c;
* hard budget ``budget.k = K``: adaptive L, c = lambda by dual ascent (eq. 4), starting at ``budget.cost``;
* fixed query frequency ``policy.fixed_length = N`` (``--qf N``): no chunk-length head;
* plain DSRL ``dsrl = True``: L fixed (default 20) and DSRL's reward, -1 per query and 0 at the
  success query, with c = 0 unless given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from tarc_core.sac import SACConfig
from tarc_core.settings import check_positive_int, flag_of, setting
from tarc_vla.env.libero_env import validate_task
from tarc_vla.policy.configuration_tarc import TarcConfig

__all__ = ["BudgetConfig", "TrainConfig", "PAPER_COST", "DSRL_QF"]

PAPER_COST = 20.0  # the paper's query cost c on LIBERO (section 4)
DSRL_QF = 20  # DSRL's fixed query frequency


@dataclass
class BudgetConfig:
    """The price of a pi0 query: a fixed cost c (eq. 3), or a hard budget K with c = lambda (eq. 4)."""

    cost: float | None = setting(None, "query cost c per pi0 call (eq. 3); default 20, 0 with --dsrl; initial lambda "
                                 "with --budget", flag="c")
    k: float | None = setting(None, "hard budget K in (0,1]: discounted fraction of steps with a query; c follows by "
                              "dual ascent (eq. 4)", flag="budget", metavar="K")
    dual_lr: float = setting(5.0, "dual-ascent step size (with --budget)")
    dual_window: int = 256  # decisions in the query-ratio estimate
    dual_max: float = 1000.0  # projection interval [0, dual_max] for lambda

    def __post_init__(self) -> None:
        if self.cost is not None and not (math.isfinite(self.cost) and self.cost >= 0):
            raise ValueError(f"query cost c must be a finite number >= 0, got {self.cost}")
        if self.k is not None and not (math.isfinite(self.k) and 0.0 < self.k <= 1.0):
            raise ValueError(f"budget K must be in (0, 1] (fraction of steps with a pi0 query), got {self.k}")
        if not (math.isfinite(self.dual_lr) and self.dual_lr > 0):
            raise ValueError(f"--dual-lr must be > 0, got {self.dual_lr}")
        check_positive_int(self, "dual_window")
        if not self.dual_max > 0:
            raise ValueError(f"dual_max must be > 0, got {self.dual_max}")


@dataclass
class TrainConfig:
    """A TARC run. Defaults = the paper's LIBERO experiment (libero_90 task 57, c = 20, L in [5, 50])
    with DSRL's SAC settings."""

    suite: str = setting("libero_90",
                         "LIBERO suite (libero_90, libero_10, libero_spatial, libero_object, libero_goal)")
    task: int = setting(57, "task id within the suite (57 = LIVING_ROOM_SCENE3 cream cheese -> tray)")
    dsrl: bool = setting(False, "plain DSRL: fixed L (--qf, default 20) and DSRL's reward -1 per query")
    steps: int = setting(100_000, "env steps of training")
    eval_every: int = setting(10_000, "env steps between checkpoints; each is evaluated")
    eval_episodes: int = setting(10, "episodes per checkpoint evaluation")
    envs: int = setting(1, "parallel LIBERO envs; one pi0 pass serves all of them per decision round")
    eval_envs: int | None = setting(None, "separate envs for evaluation (default: evaluate on the training envs)")
    seed: int = setting(0, "seed of everything random in the run")
    out: str = setting("outputs/tarc", "run folder (checkpoints/, tensorboard/)")
    policy: TarcConfig = field(default_factory=TarcConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)

    def __post_init__(self) -> None:
        validate_task(self.suite, self.task)
        check_positive_int(self, "steps", "eval_every", "eval_episodes", "envs")
        check_positive_int(self, "eval_envs", optional=True)
        if self.dsrl and self.policy.fixed_length is None:
            self.policy.fixed_length = DSRL_QF
        if self.budget.k is not None and self.policy.fixed_length is not None:
            raise ValueError("--budget needs the adaptive chunk length; it cannot be combined with --qf or --dsrl")
        if self.budget.cost is None:
            self.budget.cost = 0.0 if self.dsrl else PAPER_COST
        base = self.policy.base
        if base != "tiny" and base.startswith((".", "/", "~")) and not Path(base).expanduser().is_dir():
            raise ValueError(f"{flag_of(TarcConfig, 'base')} folder {base} does not exist "
                             "(give a Hub id, a lerobot checkpoint folder, or 'tiny')")

    @property
    def reward_mode(self) -> str:
        """``"query"``: DSRL's -1 per query; ``"step"``: the env's per-step reward (eq. 3)."""
        return "query" if self.dsrl else "step"

    @property
    def mode(self) -> str:
        if self.dsrl:
            return "dsrl"
        if self.policy.fixed_length is not None:
            return f"qf{self.policy.fixed_length}"
        return "budget" if self.budget.k is not None else "soft"
