"""``tarc``: the robot command line, one subcommand per robot package that exports a ``SPEC``.

    tarc rccar train --variant tarc --max-hold 4 --cost 0.1 --seed 0 --steps 75000000 --out runs/tarc4
    tarc rccar train --variant tarc --max-hold 4 --budget 0.6 --out runs/tarc4_k06
    tarc rccar train --variant fixed --rate 10 --out runs/ppo10
    tarc rccar train --out runs/tarc4 --steps 100000000 --resume
    tarc rccar eval --checkpoint runs/tarc4 --episodes 100 --out runs/tarc4/eval

Every ``robots/<name>/`` package with a ``SPEC`` (``robots.common.spec.RobotSpec``) becomes
``tarc <name>``: ``train`` takes its flags from the robot's train-config dataclass plus the generic
run flags below, ``eval`` and any further command from the robot's ``Command`` objects. Bad input
ends with one line naming the bad value and what is allowed (exit status 2).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from robots.common.spec import Command, RobotSpec
from tarc_core.settings import add_flags, from_args, int_at_least

__all__ = ["main", "build_parser", "discover"]

_ERRORS = (ValueError, FileExistsError, FileNotFoundError)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (no usage dump, no traceback)."""

    def error(self, message: str):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def discover() -> dict[str, RobotSpec]:
    """Every robot package under ``robots/`` that exports ``SPEC``, by CLI name."""
    import robots

    specs: dict[str, RobotSpec] = {}
    for mod in pkgutil.iter_modules(robots.__path__):
        if not mod.ispkg or mod.name == "common":
            continue
        spec = getattr(importlib.import_module(f"robots.{mod.name}"), "SPEC", None)
        if isinstance(spec, RobotSpec):
            specs[spec.name] = spec
    return specs


def _add_train(cmds, spec: RobotSpec) -> None:
    tr = cmds.add_parser("train", help="train with PPO (time-adaptive or a fixed-rate baseline)")
    add_flags(tr, spec.train_config)
    tr.add_argument("--out", required=True, help="run directory (checkpoint, TensorBoard, metrics.json)")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out up to --steps")
    tr.add_argument("--threads", type=int_at_least("threads", 1), default=None, help="torch CPU threads")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.set_defaults(_run=lambda args: _train(spec, args))


def _add_command(cmds, command: Command) -> None:
    p = cmds.add_parser(command.name, help=command.help)
    add_flags(p, command.options)
    p.set_defaults(_run=lambda args: print(command.run(from_args(command.options, args))))


def build_parser(specs: dict[str, RobotSpec] | None = None) -> argparse.ArgumentParser:
    specs = discover() if specs is None else specs
    p = _Parser(prog="tarc", description="TARC robots: time-adaptive control, one subcommand per robot.")
    robots = p.add_subparsers(dest="robot", metavar="ROBOT", parser_class=_Parser)
    robots.required = True
    for name, spec in sorted(specs.items()):
        rp = robots.add_parser(name, help=spec.help)
        cmds = rp.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
        cmds.required = True
        _add_train(cmds, spec)
        for command in (spec.eval, *spec.commands):
            _add_command(cmds, command)
    return p


def _train(spec: RobotSpec, args) -> None:
    import torch

    from robots.common.run import train

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = from_args(spec.train_config, args)
    summary = train(spec, cfg, args.out, resume=args.resume, progress=not args.no_progress)
    f = summary["final"]
    print(f"{summary['label']}: {summary['env_steps']} env steps, episode return "
          f"{f.get('episode_return', float('nan')):.2f}, {f.get('queries_per_1000_steps', float('nan')):.0f} "
          f"queries / 1000 steps -> {args.out}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args._run(args)
    except _ERRORS as e:
        raise SystemExit(f"tarc {args.robot} {args.command}: error: {e}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
