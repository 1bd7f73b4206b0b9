"""Command-line flags generated from a dataclass: one field, one flag.

A robot declares the options of a command (``train``, ``eval``, ...) as a dataclass; :func:`option`
attaches each field's help text, value parser and flag name, and :func:`add_flags` /
:func:`from_args` turn the dataclass into argparse flags and back. Value parsers reject bad input
with one line naming the bad value and what is allowed.

Rules: a field ``max_hold`` becomes ``--max-hold`` (or the ``flag`` given); a ``bool`` field that
defaults to False becomes a switch ``--name``, one that defaults to True the switch ``--no-name``;
a field without a default is a required flag; fields sharing a ``group`` are mutually exclusive;
an ``int`` / ``float`` field without its own ``parse`` is read with ``int`` / ``float``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import typing
from collections.abc import Callable, Iterable
from typing import Any

__all__ = ["option", "add_flags", "from_args", "flag_name", "nonneg_float", "int_at_least", "unit_budget", "one_of"]

_NO_DEFAULT = dataclasses.MISSING


def option(default: Any = _NO_DEFAULT, help: str = "", *, parse: Callable[[str], Any] | None = None,
           choices: Iterable[str] | None = None, flag: str | None = None, group: str | None = None,
           cli: bool = True) -> Any:
    """A dataclass field that is also a command-line flag (``cli=False``: a field with no flag)."""
    meta = {"help": help, "parse": parse, "choices": tuple(choices) if choices is not None else None,
            "flag": flag, "group": group, "cli": cli}
    if default is _NO_DEFAULT:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def flag_name(f: dataclasses.Field) -> str:
    """The flag of field ``f`` without dashes: ``max_hold`` -> ``max-hold``; ``--no-compile`` for a bool
    defaulting to True."""
    name = f.metadata.get("flag") or f.name.replace("_", "-")
    return f"no-{name}" if f.default is True else name


def add_flags(parser: argparse.ArgumentParser, cls: type) -> None:
    """Add one flag per field of dataclass ``cls`` to ``parser`` (module docstring for the rules)."""
    groups: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if not meta.get("cli", True):
            continue
        target = parser
        if meta.get("group"):
            if meta["group"] not in groups:
                groups[meta["group"]] = parser.add_mutually_exclusive_group()
            target = groups[meta["group"]]
        flag, kw = "--" + flag_name(f), {"dest": f.name, "help": meta.get("help") or None}
        if f.default is True or f.default is False:
            target.add_argument(flag, action="store_false" if f.default else "store_true", **kw)
            continue
        if f.default is _NO_DEFAULT:
            kw["required"] = True
        else:
            kw["default"] = f.default
        parse = meta.get("parse") or _plain_type(hints.get(f.name))
        if parse is not None:
            kw["type"] = parse
        if meta.get("choices") is not None:
            kw["choices"] = meta["choices"]
        elif meta.get("flag"):
            kw["metavar"] = meta["flag"].upper().replace("-", "_")
        target.add_argument(flag, **kw)


def _plain_type(hint: Any) -> Callable[[str], Any] | None:
    """``int`` / ``float`` for a field typed ``int``, ``float`` or ``float | None`` without its own parser."""
    for t in (hint, *typing.get_args(hint)):
        if t in (int, float):
            return t
    return None


def from_args(cls: type, args: argparse.Namespace) -> Any:
    """Build dataclass ``cls`` from parsed flags (its ``__post_init__`` validates across fields)."""
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
                  if f.metadata.get("cli", True) and hasattr(args, f.name)})


# --- value parsers ------------------------------------------------------------------------------------

def nonneg_float(name: str) -> Callable[[str], float]:
    """A finite number >= 0."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number >= 0, got {text!r}") from None
        if not math.isfinite(v) or v < 0:
            raise argparse.ArgumentTypeError(f"{name} must be a number >= 0, got {text}")
        return v

    return parse


def int_at_least(name: str, lo: int) -> Callable[[str], int]:
    """An integer >= ``lo``; also accepts integral scientific notation such as 7.5e7."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            try:
                f = float(text)
            except ValueError:
                f = math.nan
            if not (math.isfinite(f) and f.is_integer()):
                raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo}, got {text!r}") from None
            v = int(f)
        if v < lo:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo}, got {text}")
        return v

    return parse


def unit_budget(text: str) -> float:
    """The query budget K in (0, 1] (eq. 1)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"budget K must be a number in (0, 1], got {text!r}") from None
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"budget K must be in (0, 1], got {text}")
    return v


def one_of(name: str, values: Iterable[float], unit: str = "") -> Callable[[str], float]:
    """A number from ``values`` (e.g. the fixed control rates of the baselines)."""
    values = tuple(float(v) for v in values)
    allowed = ", ".join(f"{v:g}" for v in values) + (f" ({unit})" if unit else "")

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be one of {allowed}, got {text!r}") from None
        if v not in values:
            raise argparse.ArgumentTypeError(f"{name} must be one of {allowed}, got {text}")
        return v

    return parse
