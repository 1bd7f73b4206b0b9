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

Reward units (``reward_units``). ``"success"`` (default): the learner sees ``s (G - c)`` with
``s = 1 - gamma**u`` (``u`` = 1 env step for the per-step reward, QF steps for DSRL's per-query
reward), so failing forever is worth -1 and succeeding at once 0 in every mode, and the critic
starts at -1, the value of failing. With a critic that starts at Q' = -1 the TD target of a hold of
any length L is ``-(1 - gamma**L) - s c - gamma**L = -1 - s c``: the start does not prefer any L
(a critic starting at 0, i.e. believing in certain immediate success, makes every extra held step
look like pure cost and pushes L to its minimum). ``c`` keeps its meaning: a query costs as much as
c env steps of task reward. ``"env"``: the raw -1-per-step (or per-query) reward and a critic
starting near 0 (the committed 10k-step study's formulation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from tarc_core.sac import CRITIC_REDUCTIONS, SACConfig
from tarc_core.settings import check_positive_int, flag_of, setting
from tarc_vla.env.libero_env import validate_task
from tarc_vla.policy.configuration_tarc import TarcConfig

__all__ = ["BudgetConfig", "SteeringSACConfig", "TrainConfig", "PAPER_COST", "DSRL_QF", "REWARD_UNITS"]

PAPER_COST = 20.0  # the paper's query cost c on LIBERO (section 4)
DSRL_QF = 20  # DSRL's fixed query frequency
REWARD_UNITS = ("success", "env")


@dataclass
class SteeringSACConfig(SACConfig):
    """DSRL's SAC settings (:class:`~tarc_core.sac.SACConfig`) with the temperatures on the success-unit
    reward scale. DSRL's initial temperature 1.0 on its -1-per-query reward is 1 - 0.999**20 = 0.02 on
    this scale, and the committed study measured that such a start is still near maximum entropy
    after 10k updates (temperature 0.12 in DSRL units); 0.002 starts where DSRL's temperature was
    after ~10k updates, so the policy can commit within a 50k-step run (chosen from those numbers,
    not tuned). The chunk-length head has its own temperature (same start) and target (-0.5 nat,
    DSRL's -1/2 per dim). Warm-up 500 decisions and UTD 20 are DSRL's values. The TD target takes the min
    of a random pair of the 10 critics (REDQ's ``pair``) instead of DSRL's ensemble mean: at 20 updates per
    decision and a sparse success the mean ran far above the returns that followed (Q -0.17 against
    -0.95 by 30k env steps, on a scale where never succeeding is -1) and DSRL QF=20 stayed at its base's
    success (0.10 at 40k, 10 sampled rollouts), while with the pair its Q sat closer to the returns
    (-0.36 against -0.90) and it reached 0.40 at 40k (29 successes in 126 training episodes; seed 0 of
    each, so a measured lead, not a settled result). ``--critic-reduction mean`` is DSRL's.
    The losses are compiled (``compile``): a run makes one update per env step, so the one-off
    compilation pays for itself within a few thousand steps; the updates are the same up to float
    reassociation."""

    init_temperature: float = setting(0.002, "initial temperature of the noise dims (success units; DSRL's 1.0 "
                                      "per-query is ~0.02 here)")
    duration_init_temperature: float = setting(0.002, "initial temperature of the chunk-length dim (its own entropy "
                                               "control)")
    critic_reduction: str = setting("pair", "Q-ensemble reduction in the TD target: pair (min of a random pair; "
                                    "the actor uses the mean), mean (DSRL), min, lcb (mean - k std)",
                                    choices=CRITIC_REDUCTIONS)
    compile: bool = setting(True, "torch.compile the critic and actor losses of a gradient step (about a minute once "
                            "per process, then faster updates; the same updates up to float reassociation)")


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
    render_size: int | None = setting(None, "camera resolution of the env (default: the base's recorded training "
                                      "resolution, else 256 = lerobot's LIBERO)")
    reward_units: str = setting("success", "success: rewards scaled so failing forever = -1, critic starts at -1 "
                                "(neutral in L); env: raw -1 per step, critic starts at 0", choices=REWARD_UNITS)
    sac: SteeringSACConfig = field(default_factory=SteeringSACConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)

    def __post_init__(self) -> None:
        validate_task(self.suite, self.task)
        check_positive_int(self, "steps", "eval_every", "eval_episodes", "envs")
        check_positive_int(self, "eval_envs", optional=True)
        if self.reward_units not in REWARD_UNITS:
            raise ValueError(f"--reward-units {self.reward_units!r} is unknown; allowed: {', '.join(REWARD_UNITS)}")
        if self.render_size is not None and (isinstance(self.render_size, bool) or self.render_size < 16):
            raise ValueError(f"--render-size must be an integer >= 16, got {self.render_size}")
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
    def reward_scale(self) -> float:
        """s of the module doc: 1 - gamma**u in success units (u = 1 step, or QF steps per query), else 1."""
        if self.reward_units == "env":
            return 1.0
        unit = self.policy.fixed_length if self.reward_mode == "query" else 1
        return 1.0 - self.sac.gamma ** unit

    @property
    def critic_start(self) -> float:
        """The critic's initial output: -1 (the value of failing) in success units, else 0."""
        return -1.0 if self.reward_units == "success" else 0.0

    @property
    def mode(self) -> str:
        if self.dsrl:
            return "dsrl"
        if self.policy.fixed_length is not None:
            return f"qf{self.policy.fixed_length}"
        return "budget" if self.budget.k is not None else "soft"
