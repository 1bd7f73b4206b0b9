"""Settings declared once: a dataclass field with its default and help; the command-line flags, the
nested JSON form of a run's configuration and the resume rule are derived from it.

A field declared with :func:`setting` is a flag of every command that adds its class
(:func:`add_flags`); a plain field is not. The rules:

* the field ``max_hold`` is the flag ``--max-hold`` (or the ``flag`` given); its ``dest`` is the
  field's dotted path below the ``prefix`` (``"train.policy.l_min"``), and :func:`values_of` /
  :func:`from_args` turn the parsed flags back into the nested configuration;
* a ``bool`` field that defaults to False is the switch ``--name``, one that defaults to True the
  switch ``--no-name``; a field without a default is a required flag; fields sharing a ``group``
  are mutually exclusive;
* a field typed ``int``, ``float``, ``str`` (or ``X | None``) is read with that type and one typed
  ``list[int]`` / ``tuple[int, ...]`` with :func:`int_list`, unless it has its own ``parse``.

Value parsers reject bad input in argparse with one line naming the bad value and what is allowed;
each configuration validates across its fields in ``__post_init__`` with one-line ``ValueError``s
that name the flag (:func:`flag_of`). Configurations nest (a run holds its policy, SAC and budget
configurations, as lerobot's training pipeline config holds its policy) and are written and read
with draccus, the library lerobot's configs use.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["setting", "flag_of", "add_flags", "values_of", "from_args", "to_dict", "from_dict", "save_config",
           "resume_config", "check_positive_int", "int_at_least", "nonneg_float", "unit_budget", "one_of",
           "comma_ints", "int_list"]

T = TypeVar("T")
_MISSING = dataclasses.MISSING
_KEY = "setting"  # field metadata key marking a field declared with setting()


def setting(default: Any = _MISSING, help: str = "", *, flag: str | None = None,
            parse: Callable[[str], Any] | None = None, choices: Iterable[Any] | None = None,
            metavar: str | None = None, group: str | None = None, cli: bool = True) -> Any:
    """A dataclass field that is also a command-line flag (module docstring for the rules).

    ``flag``: the flag's name, with or without the leading dashes (default: the field's name with
    ``-`` for ``_``); ``parse``: an argparse type; ``group``: name of a mutually exclusive group;
    ``cli=False``: a documented field that no command exposes. A list, dict or set default is
    copied for each instance (a dataclass default factory)."""
    meta = {_KEY: True, "help": help, "flag": flag.lstrip("-") if flag else None, "parse": parse,
            "choices": tuple(choices) if choices is not None else None, "metavar": metavar, "group": group,
            "cli": cli}
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_flag(f: dataclasses.Field) -> bool:
    return bool(f.metadata.get(_KEY)) and f.metadata.get("cli", True)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not _MISSING:
        return f.default
    if f.default_factory is not _MISSING:
        return f.default_factory()
    return _MISSING


def _flag_name(f: dataclasses.Field) -> str:
    name = f.metadata.get("flag") or f.name.replace("_", "-")
    return f"no-{name}" if f.default is True else name


def flag_of(cls: type, name: str) -> str:
    """The command-line flag of field ``name`` of dataclass ``cls``, e.g. ``--l-min`` (for messages)."""
    return "--" + _flag_name({f.name: f for f in dataclasses.fields(cls)}[name])


def _parser_of(hint: Any) -> Callable[[str], Any] | None:
    """The argparse type of a field typed ``hint``: ``int | None`` -> int, ``list[int]`` -> int_list."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else None
    if typing.get_origin(hint) in (list, tuple) and typing.get_args(hint)[:1] == (int,):
        return int_list
    return hint if hint in (int, float, str, Path) else None


def add_flags(parser, cls: type, prefix: str = "", names: Iterable[str] | None = None) -> None:
    """Add one flag per :func:`setting` field of dataclass ``cls`` (only those in ``names``, when
    given) to ``parser`` or an argument group, in field order; each ``dest`` is ``prefix`` + the
    field's name."""
    fields = [f for f in dataclasses.fields(cls) if _is_flag(f)]
    if names is not None:
        names = tuple(names)
        missing = set(names) - {f.name for f in fields}
        if missing:
            raise TypeError(f"{cls.__name__} has no setting fields {sorted(missing)}")
        fields = [f for f in fields if f.name in names]
    hints = typing.get_type_hints(cls)
    groups: dict[str, Any] = {}
    for f in fields:
        meta = f.metadata
        target = parser
        if meta["group"]:
            if meta["group"] not in groups:
                groups[meta["group"]] = parser.add_mutually_exclusive_group()
            target = groups[meta["group"]]
        flag = _flag_name(f)
        kw: dict[str, Any] = {"dest": prefix + f.name, "help": meta["help"] or None}
        default = _default(f)
        if isinstance(default, bool):
            target.add_argument("--" + flag, action="store_false" if default else "store_true", **kw)
            continue
        if default is _MISSING:
            kw["required"] = True
        else:
            kw["default"] = default
        parse = meta["parse"] or _parser_of(hints[f.name])
        if parse is None:
            raise TypeError(f"{cls.__name__}.{f.name}: give setting(parse=...) for a field typed {hints[f.name]}")
        kw["type"] = parse
        if meta["choices"] is not None:
            kw["choices"] = meta["choices"]
        if meta["metavar"] or meta["choices"] is None:
            kw["metavar"] = meta["metavar"] or flag.upper().replace("-", "_")
        target.add_argument("--" + flag, **kw)


def values_of(args: argparse.Namespace, prefix: str = "") -> dict[str, Any]:
    """The parsed flags below ``prefix`` as a nested dict (``"policy.l_min"`` -> ``{"policy": {"l_min": ...}}``)."""
    out: dict[str, Any] = {}
    for dest, value in vars(args).items():
        if not dest.startswith(prefix) or dest == prefix:
            continue
        *parents, leaf = dest[len(prefix):].split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def from_args(cls: type[T], args: argparse.Namespace, prefix: str = "", **override: Any) -> T:
    """Build ``cls`` from the flags :func:`add_flags` added with ``prefix`` (other parsed flags are
    ignored; fields without a flag take their defaults), then ``override``."""
    names = {f.name for f in dataclasses.fields(cls)}
    data = {k: v for k, v in values_of(args, prefix).items() if k in names}
    return from_dict(cls, {**data, **override})


def to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested) configuration as plain JSON data."""
    import draccus

    return draccus.encode(cfg)


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Build ``cls`` from (possibly partial) nested data; missing fields take their defaults and every
    configuration validates itself. Any failure is one ``ValueError`` line: the configuration's own
    message, or draccus's for data of the wrong type."""
    import draccus

    try:
        return draccus.decode(cls, data)
    except Exception as exc:  # noqa: BLE001 - draccus wraps the configuration's error in its own
        root = exc
        while (root.__cause__ or root.__context__) is not None:
            root = root.__cause__ or root.__context__
        if isinstance(root, ValueError) and type(root).__module__.split(".")[0] != "draccus":
            raise ValueError(str(root).strip().splitlines()[-1]) from None
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        raise ValueError(lines[-1].strip()) from None


def save_config(cfg: Any, path: Path) -> None:
    """Write ``cfg`` (:func:`to_dict`) as JSON to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_dict(cfg), indent=2))


def resume_config(cls: type[T], path: Path, steps: int, **override: Any) -> T:
    """A resumed run's configuration: its own saved settings (``path``), ``steps`` raised to the given
    value when that is larger (a resumed run may be extended, not shortened), and ``override``
    (e.g. the folder it now lives in)."""
    data = json.loads(Path(path).read_text())
    data["steps"] = max(int(data["steps"]), int(steps))
    data.update(override)
    return from_dict(cls, data)


def check_positive_int(cfg: Any, *names: str, optional: bool = False) -> None:
    """``ValueError`` naming the flag when one of the fields ``names`` of ``cfg`` is not an integer >= 1
    (``optional``: ``None`` is allowed)."""
    for name in names:
        v = getattr(cfg, name)
        if optional and v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{flag_of(type(cfg), name)} must be a positive integer, got {v}")


# --- value parsers (argparse types) ----------------------------------------------------------------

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


def comma_ints(what: str = "integers", example: str = "0,1,2") -> Callable[[str], list[int]]:
    """A comma list of at least one integer (``what`` and ``example`` go into the error message)."""

    def parse(text: str) -> list[int]:
        try:
            values = [int(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a comma list of {what}, e.g. {example}") from None
        if not values:
            raise argparse.ArgumentTypeError(f"give at least one integer, e.g. {example}")
        return values

    return parse


int_list = comma_ints()
"""A comma list of integers, e.g. ``0,1,2``."""
