"""The per-robot contract: what a ``robots/<name>/`` package hands to the generic CLI and trainer.

A robot package exports one :class:`RobotSpec` as ``SPEC``; ``tarc`` finds it, so every robot gets

    tarc <name> train ...     flags from the fields of ``spec.train_config`` (plus --out, --resume, ...)
    tarc <name> eval ...      ``spec.eval``, a :class:`Command`
    tarc <name> <cmd> ...     every further :class:`Command` of ``spec.commands`` (e.g. an export)

without the CLI naming any robot. The train config subclasses :class:`TrainConfig`: a dataclass
whose fields are the run's settings (``seed`` and ``steps`` at least) and whose ``label`` names the
method; ``make_env(cfg, gamma)`` builds its ``TimeAdaptiveVecEnv`` and ``ppo_config(cfg)`` its PPO
preset (``tarc_core.ppo.PPOConfig``, query cost c and budget K included).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from tarc_core.settings import from_dict, int_at_least, nonneg_float, setting, to_dict

__all__ = ["TrainConfig", "PPOVariantConfig", "VARIANTS", "EvalOptions", "Command", "RobotSpec"]

VARIANTS = ("tarc", "fixed")
"""``tarc``: the time-adaptive policy (action + hold); ``fixed``: PPO at a fixed rate (action repeat)."""


class TrainConfig:
    """Base of a robot's train-config dataclass: serialisation and the run-folder record."""

    ROBOT: ClassVar[str]
    """CLI name of the robot (``tarc <ROBOT> train``)."""
    RUN_CONFIG: ClassVar[str]
    """File in the run folder that records the config (how to rebuild the env for eval and resume)."""
    RESUME_OVERRIDES: ClassVar[tuple[str, ...]] = ("steps",)
    """Fields a ``--resume`` takes from the new command line; all others come from the run folder."""

    seed: int
    steps: int

    @property
    def label(self) -> str:
        """Method name for tables and messages (e.g. ``TARC-4``)."""
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        """The config from a dict (e.g. a run record); keys that are not fields are ignored."""
        names = {f.name for f in dataclasses.fields(cls)}
        return from_dict(cls, {k: v for k, v in d.items() if k in names})

    def record(self) -> dict[str, Any]:
        """What the run folder's ``RUN_CONFIG`` stores (the fields, the label and derived settings)."""
        return {**self.to_dict(), "label": self.label}


@dataclass
class PPOVariantConfig(TrainConfig):
    """Base of a PPO robot's run config with the two variants of :data:`VARIANTS`: the TARC settings every
    robot has (its first fields, so its first flags), the shared checks, the fixed-rate hold and the
    paper-style label. The subclass is a dataclass that adds the fields ``cost``, ``budget``, ``lambda0``,
    ``dual_lr``, ``rate``, ``seed``, ``steps`` and ``num_envs`` with its own defaults and sets ``RATES``
    (fixed rate in Hz -> hold in control steps); its ``__post_init__`` calls :meth:`check_variant`."""

    RATES: ClassVar[dict[float, float]]

    variant: str = setting("tarc", "tarc: time-adaptive (action + hold); fixed: PPO at --rate (default: tarc)",
                           choices=VARIANTS)
    max_hold: int = setting(4, "TARC-i: largest hold i, in control steps; the paper uses 4, 5, 10 (default: 4)",
                            parse=int_at_least("max-hold", 1))
    pin_hold: bool = setting(False, "tarc variant: hold every decision for --max-hold steps (an ablation: TARC's "
                             "time feature, query cost and returns without the choice of hold)")
    init_hold: int | None = setting(None, "tarc variant: start the hold head on this hold (probability 0.9) instead of "
                                    "near-uniform (an ablation of the early hold transient)",
                                    parse=int_at_least("init-hold", 1))
    separate_hold_net: bool = setting(False, "tarc variant: give the hold head its own network (the policy's sizes) "
                                      "instead of the action head's trunk (an ablation: the hold's gradients no "
                                      "longer reach the action's features)")

    def check_variant(self) -> None:
        """One-line ``ValueError`` for a bad shared setting; then normalises their types."""
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; allowed: {', '.join(VARIANTS)}")
        if int(self.max_hold) != self.max_hold or self.max_hold < 1:
            raise ValueError(f"max-hold must be an integer >= 1, got {self.max_hold!r}")
        for name in ("cost", "lambda0"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.budget is not None and not 0.0 < self.budget <= 1.0:
            raise ValueError(f"budget K must be in (0, 1], got {self.budget!r}")
        if float(self.rate) not in self.RATES:
            raise ValueError(f"rate must be one of {', '.join(f'{r:g}' for r in self.RATES)} Hz, got {self.rate!r}")
        if not (isinstance(self.dual_lr, (int, float)) and math.isfinite(self.dual_lr)) or self.dual_lr <= 0:
            raise ValueError(f"dual-lr must be a finite number > 0, got {self.dual_lr!r}")
        if self.budget is None and self.lambda0:
            raise ValueError("--lambda0 applies with --budget only (it is the initial lambda of dual ascent)")
        if self.variant == "fixed" and self.budget is not None:
            raise ValueError("--budget applies to --variant tarc only (a fixed-rate policy cannot change its rate)")
        if self.pin_hold and self.variant != "tarc":
            raise ValueError("--pin-hold applies to --variant tarc only (it pins TARC-i's hold at i)")
        if self.pin_hold and self.budget is not None:
            raise ValueError("--pin-hold fixes the query ratio, so --budget cannot apply (use --cost)")
        if self.init_hold is not None and (self.variant != "tarc" or self.pin_hold):
            raise ValueError("--init-hold applies to --variant tarc without --pin-hold only (it sets where the "
                             "choice of hold starts)")
        if self.separate_hold_net and (self.variant != "tarc" or self.pin_hold or self.max_hold == 1):
            raise ValueError("--separate-hold-net applies to --variant tarc with a choice of hold only (not with "
                             "--pin-hold or --max-hold 1: there is no hold head)")
        if self.init_hold is not None and not 1 <= self.init_hold <= self.max_hold:
            raise ValueError(f"init-hold must be in 1..{self.max_hold} (--max-hold), got {self.init_hold!r}")
        if int(self.steps) < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps!r}")
        if int(self.num_envs) < 1:
            raise ValueError(f"envs must be >= 1, got {self.num_envs!r}")
        self.max_hold, self.rate, self.steps, self.num_envs = (int(self.max_hold), float(self.rate), int(self.steps),
                                                               int(self.num_envs))

    @property
    def fixed_hold(self) -> float | None:
        """Hold of every decision in control steps: the fixed-rate baseline's, ``max_hold`` for a TARC-i with
        its hold pinned, None for TARC (the policy chooses)."""
        if self.variant == "fixed":
            return self.RATES[self.rate]
        return self.max_hold if self.pin_hold else None

    @property
    def time_feature(self) -> bool:
        """Whether the observations carry t / T: TARC's (pinned or not), not the fixed-rate baseline's."""
        return self.variant == "tarc"

    @property
    def label(self) -> str:
        """Paper-style method name: TARC-4, TARC-4 (K=0.6), TARC-4 (hold pinned), TARC-4 (starts at hold 4),
        TARC-4 (own hold network), PPO-10Hz."""
        if self.variant == "fixed":
            return f"PPO-{self.rate:g}Hz"
        start = f" (starts at hold {self.init_hold})" if self.init_hold is not None else ""
        own = " (own hold network)" if self.separate_hold_net else ""
        return f"TARC-{self.max_hold}" + (f" (K={self.budget:g})" if self.budget is not None else
                                          " (hold pinned)" if self.pin_hold else "") + start + own

    def method_ppo_settings(self) -> dict[str, Any]:
        """The ``PPOConfig`` fields every robot takes from its run config alike: the run's size and seed, the
        query cost c (0 for the fixed-rate baselines), the budget K with its dual ascent, and the hold head's
        start and network."""
        return dict(num_envs=self.num_envs, total_env_steps=self.steps, seed=self.seed,
                    cost=0.0 if self.variant == "fixed" else self.cost, budget=self.budget, dual_init=self.lambda0,
                    dual_lr=self.dual_lr, init_hold=self.init_hold, separate_hold_net=self.separate_hold_net)

    def record(self) -> dict[str, Any]:
        return {**super().record(), "fixed_hold": self.fixed_hold}


@dataclass
class EvalOptions:
    """The flags every robot's ``eval`` has; a robot subclasses it to add its own (and may redeclare a
    field to change its default)."""

    checkpoint: str = setting(help="run directory or its checkpoint.pt")
    episodes: int = setting(100, "evaluation episodes, one per parallel env (default: 100)",
                            parse=int_at_least("episodes", 1))
    cost: float = setting(0.1, "c for the penalised reward, the same for every method (default: 0.1)",
                          parse=nonneg_float("cost"))
    seed: int | None = setting(None, "evaluation set seed (default: the robot's fixed evaluation set)",
                               parse=int_at_least("seed", 0))
    stochastic: bool = setting(False, "sample actions instead of the policy mode")
    out: str | None = setting(None, "directory for the results (default: <run>/eval)")


@dataclass(frozen=True)
class Command:
    """A robot subcommand: its options dataclass (fields -> flags, :mod:`tarc_core.settings`) and
    ``run(options) -> str``, which does the work and returns the one-line summary to print. A
    ``ValueError`` / ``FileNotFoundError`` / ``FileExistsError`` it raises becomes a one-line CLI error."""

    name: str
    help: str
    options: type
    run: Callable[[Any], str]


@dataclass(frozen=True)
class RobotSpec:
    """Everything ``tarc`` needs of one robot (module docstring)."""

    help: str
    """One line for ``tarc --help``."""
    train_config: type[TrainConfig]
    make_env: Callable[..., Any]
    """``make_env(cfg, gamma, **robot_options) -> TimeAdaptiveVecEnv`` (training env by default)."""
    ppo_config: Callable[..., Any]
    """``ppo_config(cfg, **overrides) -> PPOConfig``: the robot's PPO preset for this run."""
    eval: Command
    commands: tuple[Command, ...] = ()
    """Further subcommands, e.g. a policy export."""

    @property
    def name(self) -> str:
        return self.train_config.ROBOT

    def __post_init__(self) -> None:
        names = ["train", self.eval.name, *(c.name for c in self.commands)]
        if len(set(names)) != len(names):
            raise ValueError(f"robot {self.name!r}: duplicate subcommands in {names}")
