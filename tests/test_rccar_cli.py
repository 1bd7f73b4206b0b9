"""`tarc rccar` command line: one-line errors for bad input, and a short end-to-end train + eval."""


import pytest

from robots.cli import main


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--variant", "sac"], "invalid choice: 'sac'"),
        (["--cost", "-0.5"], "cost must be a number >= 0, got -0.5"),
        (["--cost", "abc"], "cost must be a number >= 0"),
        (["--max-hold", "0"], "max-hold must be an integer >= 1, got 0"),
        (["--max-hold", "2.5"], "max-hold must be an integer >= 1"),
        (["--budget", "0"], "budget K must be in (0, 1], got 0"),
        (["--budget", "1.2"], "budget K must be in (0, 1], got 1.2"),
        (["--variant", "fixed", "--rate", "20"], "rate must be one of 30, 10, 7.5 (Hz), got 20"),
        (["--steps", "-5"], "steps must be an integer >= 1"),
        (["--budget", "0.5", "--cost", "0.1"], "not allowed with argument"),
        (["--variant", "fixed", "--budget", "0.5"], "--budget applies to --variant tarc only"),
        (["--lambda0", "0.2"], "--lambda0 applies with --budget only"),
        (["--budget", "0.5", "--lambda0", "-1"], "lambda0"),
        (["--budget", "0.5", "--dual-lr", "0"], "dual-lr must be a finite number > 0, got 0"),
        (["--variant", "fixed", "--pin-hold"], "--pin-hold applies to --variant tarc only"),
        (["--pin-hold", "--budget", "0.5"], "--pin-hold fixes the query ratio, so --budget cannot apply"),
        (["--init-hold", "5"], "init-hold must be in 1..4 (--max-hold), got 5"),
        (["--init-hold", "0"], "init-hold must be an integer >= 1, got 0"),
        (["--pin-hold", "--init-hold", "4"], "--init-hold applies to --variant tarc without --pin-hold only"),
        (["--pin-hold", "--separate-hold-net"], "--separate-hold-net applies to --variant tarc with a choice of hold"),
        (["--max-hold", "1", "--separate-hold-net"], "--separate-hold-net applies to --variant tarc with a choice"),
    ],
)
def test_bad_train_input_is_one_line(argv, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["rccar", "train", "--out", str(tmp_path / "run"), *argv])
    err = capsys.readouterr().err + (exc.value.code if isinstance(exc.value.code, str) else "")
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert needle in lines[0] and "error" in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_bad_eval_input_is_one_line(tmp_path, capsys):
    for argv, needle in ((["--checkpoint", str(tmp_path / "nope")], "no checkpoint"),
                         (["--checkpoint", str(tmp_path), "--episodes", "0"], "episodes must be an integer >= 1")):
        with pytest.raises(SystemExit) as exc:
            main(["rccar", "eval", *argv])
        msg = capsys.readouterr().err + (exc.value.code if isinstance(exc.value.code, str) else "")
        assert len(msg.strip().splitlines()) == 1 and needle in msg


def test_cli_discovers_the_rccar_spec_and_a_robots_own_commands(capsys):
    """`tarc` finds robot packages by their SPEC; a robot's extra command gets its flags from its
    options dataclass and reports bad values in one line."""
    from dataclasses import dataclass

    from robots.cli import build_parser, discover
    from tarc_core.settings import int_at_least, setting
    from robots.common.spec import Command, RobotSpec
    from robots.rccar import SPEC

    assert discover()["rccar"] is SPEC

    @dataclass
    class ExportOptions:
        checkpoint: str = setting(help="run directory")
        opset: int = setting(17, "ONNX opset", parse=int_at_least("opset", 7))
        simplify: bool = setting(True, "skip graph simplification")
        fmt: str = setting("onnx", "file format", choices=("onnx", "pt"), flag="format")
        scale: float | None = setting(None, "observation scale")

    seen = []
    export = Command("export", "export the policy", ExportOptions, lambda o: seen.append(o) or f"exported {o.fmt}")
    toy = RobotSpec(help="toy", train_config=SPEC.train_config, make_env=SPEC.make_env,
                    ppo_config=SPEC.ppo_config, eval=SPEC.eval, commands=(export,))
    parser = build_parser({"toy": toy})
    args = parser.parse_args(["toy", "export", "--checkpoint", "runs/x", "--opset", "13", "--no-simplify",
                              "--format", "pt", "--scale", "2.5"])
    args._run(args)
    assert seen == [ExportOptions(checkpoint="runs/x", opset=13, simplify=False, fmt="pt", scale=2.5)]
    assert capsys.readouterr().out.strip() == "exported pt"
    # the train flags come from the train-config dataclass, with its defaults
    tr = parser.parse_args(["toy", "train", "--out", "runs/y", "--envs", "16", "--no-compile"])
    assert (tr.num_envs, tr.compile, tr.max_hold, tr.cost, tr.budget) == (16, False, 4, 0.1, None)
    with pytest.raises(SystemExit):
        parser.parse_args(["toy", "export", "--checkpoint", "x", "--opset", "3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "opset must be an integer >= 7, got 3" in err[0]
