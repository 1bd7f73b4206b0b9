"""``benchmarks.study.run_plan``: a plan of runs on a local Ray instance with 2 workers.

The runs are a small seeded computation defined here that checkpoints and resumes like the studies'
trainers (a random walk whose generator state is saved), so the scheduler's behaviour is checked
exactly: every record written, finished runs skipped, failures reported without stopping the rest,
a failed run resumed from its checkpoint by the next call.
"""

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from benchmarks.study import (binding_line, budget_table, compare, equivalence_words, permutation_words, run_plan,
                              write_json)

STEPS = 40


@dataclass(frozen=True)
class Run:
    name: str
    seed: int
    crash_once_at: int | None = None  # raise once after checkpointing this step (an interrupted run)
    broken: bool = False              # always raises


def train(run: Run, work: Path, runs: Path) -> dict:
    """Resume from ``work/<name>/checkpoint.json`` if present, walk to STEPS, write ``runs/<name>.json``."""
    out = work / run.name
    ckpt = out / "checkpoint.json"
    if run.broken:
        raise ValueError(f"{run.name}: broken on purpose")
    rng = np.random.default_rng(run.seed)
    step, x, resumed_from = 0, 0.0, None
    if ckpt.is_file():
        state = json.loads(ckpt.read_text())
        step, x, resumed_from = state["step"], state["x"], state["step"]
        rng.bit_generator.state = state["rng"]
    while step < STEPS:
        x += float(rng.normal())
        step += 1
        write_json(ckpt, {"step": step, "x": x, "rng": rng.bit_generator.state})
        if step == run.crash_once_at and not (out / "crashed").exists():
            (out / "crashed").touch()
            raise RuntimeError(f"{run.name}: interrupted at step {step}")
    import torch

    rec = {"name": run.name, "x": x, "resumed_from": resumed_from, "pid": os.getpid(),
           "omp_threads": os.environ.get("OMP_NUM_THREADS"), "torch_threads": torch.get_num_threads()}
    write_json(runs / f"{run.name}.json", rec)
    return rec


def uninterrupted(seed: int) -> float:
    return float(np.random.default_rng(seed).normal(size=STEPS).cumsum()[-1])


@pytest.fixture
def ray_tmp(tmp_path_factory, monkeypatch):
    """Ray's session folder under pytest's temp (short: Ray's socket paths have a length limit)."""
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path_factory.mktemp("ray")))


def test_plan_on_ray_writes_every_record_skips_finished_and_survives_failures(tmp_path, ray_tmp, capsys):
    work, runs = tmp_path / "work", tmp_path / "runs"
    plan = [Run("a_s0", 0), Run("b_s1", 1), Run("crash_s2", 2, crash_once_at=15), Run("broken_s3", 3, broken=True),
            Run("c_s4", 4)]

    def go() -> list[str]:
        return run_plan(plan, lambda r: train(r, work, runs), lambda r: (runs / f"{r.name}.json").is_file(),
                        lambda rec: f"x {rec['x']:.3f}", workers=2, log_to_driver=False)

    assert sorted(go()) == ["broken_s3", "crash_s2"]
    out = capsys.readouterr().out
    assert sorted(p.stem for p in runs.glob("*.json")) == ["a_s0", "b_s1", "c_s4"]
    for name, seed in (("a_s0", 0), ("b_s1", 1), ("c_s4", 4)):
        rec = json.loads((runs / f"{name}.json").read_text())
        assert rec["x"] == pytest.approx(uninterrupted(seed), abs=1e-12) and rec["resumed_from"] is None
        assert rec["pid"] != os.getpid() and rec["omp_threads"] == "1" and rec["torch_threads"] == 1
        assert f"] {name}: " in out and f"x {rec['x']:.3f}" in out  # one line per finished run
    assert "crash_s2 FAILED" in out and "interrupted at step 15" in out
    assert "broken_s3 FAILED" in out and "broken on purpose" in out
    assert "2 of 5 runs failed" in out

    mtimes = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    assert go() == ["broken_s3"]  # the finished runs are skipped, the interrupted one resumes
    out = capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json") if p.name in mtimes} == mtimes
    assert "a_s0" not in out and "b_s1" not in out and "] crash_s2: " in out
    rec = json.loads((runs / "crash_s2.json").read_text())
    assert rec["resumed_from"] == 15 and rec["x"] == uninterrupted(2)  # bit-identical to the run never cut
    assert "1 of 2 runs failed (broken_s3)" in out


def test_nothing_to_do_starts_nothing_and_bad_workers_is_refused(tmp_path):
    import ray

    assert run_plan([Run("a_s0", 0)], lambda r: train(r, tmp_path, tmp_path), lambda r: True, str, workers=2) == []
    assert not ray.is_initialized()
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        run_plan([Run("a_s0", 0)], lambda r: train(r, tmp_path, tmp_path), lambda r: False, str, workers=0)


def test_binding_line_reads_each_budget_against_the_free_ratio():
    rows = budget_table([{"K": 0.3, "train_ratio": 0.31, "eval_ratio": 0.28, "final_lambda": 0.008},
                         {"K": 0.5, "train_ratio": 0.40, "eval_ratio": 0.50, "final_lambda": 0.0}])
    line = binding_line(rows, 0.42, "TARC-5")
    assert "1 of the 1 budgets below the ratio TARC-5 chooses at c = 0 (0.420) are tracked within 5%" in line
    assert "K = 0.5 lies above it" in line and "(0.400)" in line
    # over seeds the error is each seed's, averaged: two seeds either side of K do not cancel
    two = budget_table([{"K": 0.4, "train_ratio": r, "final_lambda": 0.0} for r in (0.37, 0.43)])[0]
    assert two["train_ratio"] == pytest.approx(0.40) and two["seeds"] == 2
    assert two["train_rel_errors"] == pytest.approx([0.075, 0.075]) and not two["within_5pct"]
    # grouped by a probe's name instead, in the order first met; a row without a budget has no error
    probes = budget_table([{"method": m, "K": k, "train_ratio": r} for m, k, r in
                           (("b K=0.25", 0.25, 0.24), ("a c=0", None, 0.37), ("b K=0.25", 0.25, 0.26))], by="method")
    assert [(p["method"], p["seeds"]) for p in probes] == [("b K=0.25", 2), ("a c=0", 1)]
    assert probes[0]["train_rel_error"] == pytest.approx(0.04) and probes[0]["train_ratio"] == pytest.approx(0.25)
    assert "train_rel_error" not in probes[1] and probes[1]["K"] is None


def test_status_reads_each_run_from_its_record_and_its_checkpoint(tmp_path):
    """``status``: done (a record at the budget), under way (a real PPO checkpoint: its env steps and
    training return), recorded (a record for a smaller budget, no checkpoint) and not started."""
    import torch

    from benchmarks.study import progress, progress_lines
    from tarc_core.ppo import PPORunner
    from tests.test_ppo import _env, _small_cfg

    @dataclass(frozen=True)
    class PlanRun:
        name: str
        group: str

    torch.set_num_threads(1)
    cfg = _small_cfg(checkpoint_interval=1)
    runner = PPORunner(_env(cfg), cfg, out_dir=tmp_path / "work" / "b", progress=False)
    runner.learn(1)
    for name, steps in (("a", 100), ("c", 50)):
        write_json(tmp_path / "runs" / f"{name}.json", {"config": {"steps": steps}})
    runs = [PlanRun(n, "main") for n in "abcd"]
    rows = progress(runs, lambda r: tmp_path / "runs" / f"{r.name}.json", lambda r: 100, tmp_path / "work")
    assert [r["state"] for r in rows] == ["done", "under way", "recorded", "not started"]
    assert rows[1]["env_steps"] == runner.env_steps and rows[1]["episode_return"] == runner.history[-1]["episode_return"]
    lines = progress_lines(rows)
    assert lines[1].startswith("b  main     under way") and f"{runner.env_steps:,} / 100 env steps" in lines[1]
    assert lines[2].endswith("recorded     at 50 of 100 env steps, no checkpoint")
    assert lines[-1] == "1 done, 1 under way, 1 recorded, 1 not started"


def test_equivalence_words_name_the_one_sided_test_that_fails():
    """TOST fails when either one-sided test does; a method a bit better than its baseline with a wide CI is
    shown not worse by more than 5% (non-inferior) though not equivalent."""
    base = [20.0, 19.0, 21.0, 20.5, 19.5]
    better = compare([20.6, 19.2, 21.6, 21.1, 20.0], base)
    assert not better["equivalent"] and better["tost_p_lower"] < 0.05 <= better["tost_p_upper"]
    assert equivalence_words(better).startswith("not shown equivalent within 5%: not worse by more than 5% (p = ")
    worse = compare([19.4, 18.2, 20.4, 19.9, 19.0], base)
    assert worse["tost_p_upper"] < 0.05 <= worse["tost_p_lower"]
    assert equivalence_words(worse) == f"not shown equivalent within 5%: it may be more than 5% worse (p = {worse['tost_p_lower']:.3f})"
    assert equivalence_words(compare(base, base)) == "equivalent within 5%"


def test_permutation_words_say_when_the_seeds_cannot_reach_significance():
    from tarc_core.stats import permutation_test

    apart = [0.6, 0.6, 0.7], [0.2, 0.0, 0.4]  # fully separated: the lowest p three against three allow
    p = permutation_test(*apart)
    assert p == pytest.approx(0.1)
    assert permutation_words(p, 3, 3) == "3 against 3 seeds cannot reach p < 0.05: the lowest p they allow is 0.100"
    assert permutation_words(0.1, 3, 2).endswith("the lowest p they allow is 0.100")  # 1 / C(5, 2): no mirror tie
    assert permutation_words(2 / 252, 5, 5) == "a significant difference"
    assert permutation_words(0.3, 5, 5) == "no significant difference"
