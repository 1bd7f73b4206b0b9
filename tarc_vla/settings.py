"""Settings declared once: a dataclass field carries its default and its help; the command-line
flags, the nested JSON form of a run's configuration and the resume rule are derived from it.

A field that a command exposes has ``metadata={"help": ...}`` and optionally ``"flag"`` (default
``--field-name``), ``"choices"`` and ``"metavar"``. Configurations nest (a run holds its policy,
SAC and budget configurations, as lerobot's training pipeline config holds its policy) and are
written and read with draccus, the library lerobot's configs use. Each configuration validates
itself in ``__post_init__`` with one-line ``ValueError`` messages that name the flag.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["flag_of", "add_flags", "values_of", "to_dict", "from_dict", "save_config", "resume_config",
           "check_positive_int", "int_list"]

T = TypeVar("T")


def flag_of(cls, name: str) -> str:
    """The command-line flag of field ``name`` of the dataclass ``cls`` (for messages and parsers)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.metadata.get("flag", "--" + name.replace("_", "-"))


def int_list(text: str) -> list[int]:
    """A comma list of integers, e.g. ``0,1,2`` (argparse type)."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma list of integers, e.g. 0,1,2") from None
    if not values:
        raise argparse.ArgumentTypeError("give at least one integer, e.g. 0,1,2")
    return values


def _scalar_type(hint):
    """``int | None`` -> int; ``list[int]`` -> int_list; other hints as they are."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else str
    if typing.get_origin(hint) in (list, tuple) and typing.get_args(hint)[:1] == (int,):
        return int_list
    return hint


def add_flags(parser, cls, prefix: str = "", names: tuple[str, ...] | None = None) -> None:
    """Add one flag per documented field of ``cls`` (or of ``names``) to ``parser`` (or an argument
    group). Each flag's ``dest`` is the field's dotted path below ``prefix``; see :func:`values_of`."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if (names is not None and f.name not in names) or "help" not in f.metadata:
            continue
        kw: dict[str, Any] = {"dest": prefix + f.name, "help": f.metadata["help"]}
        if f.default is not dataclasses.MISSING:
            kw["default"] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            kw["default"] = f.default_factory()
        else:
            kw["required"] = True
        typ = _scalar_type(hints[f.name])
        if typ is bool:
            kw["action"] = "store_true"
        else:
            kw["type"] = typ
            for key in ("choices", "metavar"):
                if key in f.metadata:
                    kw[key] = f.metadata[key]
        parser.add_argument(flag_of(cls, f.name), **kw)
    if names is not None:
        missing = set(names) - {f.name for f in dataclasses.fields(cls) if "help" in f.metadata}
        if missing:
            raise TypeError(f"{cls.__name__} has no documented fields {sorted(missing)}")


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


def to_dict(cfg) -> dict[str, Any]:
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
            raise ValueError(str(root)) from None
        raise ValueError(str(exc).strip().splitlines()[-1]) from None


def save_config(cfg, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_dict(cfg), indent=2))


def resume_config(cls: type[T], path: Path, steps: int, **override) -> T:
    """A resumed run's configuration: its own saved settings (``path``), ``steps`` raised to the given
    value when that is larger (a resumed run may be extended, not shortened), and ``override``
    (e.g. the folder it now lives in)."""
    data = json.loads(Path(path).read_text())
    data["steps"] = max(int(data["steps"]), int(steps))
    data.update(override)
    return from_dict(cls, data)


def check_positive_int(cfg, *names: str, optional: bool = False) -> None:
    """``ValueError`` naming the flag when one of the fields ``names`` of ``cfg`` is not an integer >= 1
    (``optional``: ``None`` is allowed)."""
    for name in names:
        v = getattr(cfg, name)
        if optional and v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{flag_of(type(cfg), name)} must be a positive integer, got {v}")
