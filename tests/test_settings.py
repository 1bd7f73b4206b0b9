"""tarc_core.settings: dataclass fields -> flags -> the same (nested) configuration, one-line errors."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field

import pytest

from tarc_core.settings import (add_flags, check_positive_int, flag_of, from_args, from_dict, int_at_least,
                                int_list, nonneg_float, one_of, resume_config, save_config, setting, to_dict,
                                unit_budget, values_of)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise ValueError(message)


@dataclass
class Inner:
    rate: float = setting(0.5, "a rate", parse=nonneg_float("rate"))
    sizes: list[int] = setting([64, 64], "layer widths")
    width: int = 3  # a plain field: no flag

    def __post_init__(self):
        check_positive_int(self, "width")


@dataclass
class Outer:
    name: str = setting(help="required name")
    steps: int = setting(10, "steps", parse=int_at_least("steps", 1))
    limit: int | None = setting(None, "optional limit", flag="--max")
    fast: bool = setting(False, "go fast")
    compile: bool = setting(True, "skip compiling")
    cost: float = setting(0.1, "soft cost", group="constraint")
    budget: float | None = setting(None, "hard budget", parse=unit_budget, group="constraint")
    mode: str = setting("a", "mode", choices=("a", "b"))
    hidden: int = setting(7, "not a flag", cli=False)
    inner: Inner = field(default_factory=Inner)


def _parser(prefix=""):
    p = _Parser()
    add_flags(p, Outer, prefix)
    add_flags(p, Inner, prefix + "inner.")
    return p


def test_flags_follow_the_fields_and_round_trip_to_the_nested_config():
    p = _parser("run.")
    args = p.parse_args(["--name", "x", "--steps", "2e3", "--max", "4", "--fast", "--no-compile", "--budget", "0.5",
                         "--mode", "b", "--rate", "1.5", "--sizes", "8,16"])
    assert vars(args)["run.inner.rate"] == 1.5 and vars(args)["run.limit"] == 4
    assert values_of(args, "run.")["inner"] == {"rate": 1.5, "sizes": [8, 16]}
    cfg = from_args(Outer, args, "run.")
    assert cfg == Outer(name="x", steps=2000, limit=4, fast=True, compile=False, budget=0.5, mode="b",
                        inner=Inner(rate=1.5, sizes=[8, 16]))
    assert from_dict(Outer, json.loads(json.dumps(to_dict(cfg)))) == cfg
    defaults = from_args(Outer, p.parse_args(["--name", "y"]), "run.")
    assert defaults == Outer(name="y") and defaults.inner.sizes == [64, 64]
    assert defaults.inner.sizes is not Inner().sizes  # a list default is copied per instance
    assert "run.hidden" not in vars(args) and "run.inner.width" not in vars(args)
    assert (flag_of(Outer, "limit"), flag_of(Outer, "compile"), flag_of(Outer, "steps")) == ("--max", "--no-compile",
                                                                                             "--steps")


@pytest.mark.parametrize("argv, needle", [
    ([], "the following arguments are required: --name"),
    (["--name", "x", "--cost", "1", "--budget", "0.5"], "argument --budget: not allowed with argument --cost"),
    (["--name", "x", "--budget", "2"], "budget K must be in (0, 1], got 2"),
    (["--name", "x", "--steps", "0"], "steps must be an integer >= 1, got 0"),
    (["--name", "x", "--steps", "1.5"], "steps must be an integer >= 1, got '1.5'"),
    (["--name", "x", "--rate", "-1"], "rate must be a number >= 0, got -1"),
    (["--name", "x", "--sizes", "8,a"], "'8,a' is not a comma list of integers, e.g. 0,1,2"),
    (["--name", "x", "--mode", "c"], "invalid choice: 'c'"),
    (["--name", "x", "--max", "z"], "invalid int value: 'z'"),
])
def test_bad_flags_are_one_line(argv, needle):
    with pytest.raises(ValueError) as exc:
        _parser().parse_args(argv)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_value_parsers():
    assert one_of("rate", (30, 10, 7.5), "Hz")("7.5") == 7.5
    with pytest.raises(argparse.ArgumentTypeError, match=r"rate must be one of 30, 10, 7.5 \(Hz\), got 20"):
        one_of("rate", (30, 10, 7.5), "Hz")("20")
    assert int_list("0, 1,2") == [0, 1, 2]
    with pytest.raises(argparse.ArgumentTypeError, match="give at least one integer"):
        int_list(",")


def test_from_dict_errors_are_one_line():
    with pytest.raises(ValueError) as exc:  # the configuration's own message, unwrapped from draccus
        from_dict(Outer, {"name": "x", "inner": {"width": 0}})
    assert str(exc.value) == "--width must be a positive integer, got 0"
    for bad in ({"name": "x", "steps": "many"}, {"name": "x", "nope": 1}, {"steps": 3}):
        with pytest.raises(ValueError) as exc:
            from_dict(Outer, bad)
        assert str(exc.value) and "\n" not in str(exc.value)


def test_resume_extends_steps_only(tmp_path):
    path = tmp_path / "cfg.json"
    save_config(Outer(name="run", steps=100, inner=Inner(rate=2.0)), path)
    longer = resume_config(Outer, path, steps=300, name="moved")
    assert (longer.steps, longer.name, longer.inner.rate) == (300, "moved", 2.0)
    assert resume_config(Outer, path, steps=50).steps == 100  # a resumed run is not shortened


def test_unknown_names_and_untyped_fields_are_refused():
    with pytest.raises(TypeError, match="no setting fields"):
        add_flags(_Parser(), Outer, names=("steps", "hidden"))

    @dataclass
    class Odd:
        things: dict = setting({}, "no parser for a dict")

    with pytest.raises(TypeError, match="parse="):
        add_flags(_Parser(), Odd)
