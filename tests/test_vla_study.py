"""``benchmarks.vla_study``: the plan, the per-run records and the aggregation into figure 5 and tests.

The aggregation is checked on run records generated here with known numbers (so every statistic has
an expected value); one real run (tiny pi0, a few env steps) goes through ``run`` (on Ray) end to end.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import vla_study
from tarc_vla.training.evaluation import summary_stats


def _episode(success: bool, lengths: list[int]) -> dict:
    steps = sum(lengths) if success else 400
    return {"success": success, "env_steps": steps, "pi0_calls": len(lengths), "chunk_lengths": lengths,
            "init_state": 0, **{f"chunk_length_{k}": v for k, v in summary_stats(lengths).items()}}


def _evaluation(env_steps: int, episodes: list[dict]) -> dict:
    lengths = [L for e in episodes for L in e["chunk_lengths"]]
    return {"env_steps": env_steps, "episodes": len(episodes),
            "success_rate": float(np.mean([e["success"] for e in episodes])),
            "pi0_calls_per_episode": float(np.mean([e["pi0_calls"] for e in episodes])),
            "chunk_length": summary_stats(lengths), "episode_length": summary_stats([e["env_steps"] for e in episodes]),
            "per_episode": episodes, "checkpoint": "/somewhere/on/this/machine"}


def _record(method: str, seed: int, successes: list[int], lengths: list[int]) -> dict:
    """Two checkpoints; the final one has ``successes[i]`` successes out of 10 episodes with ``lengths``."""
    cps = []
    for i, n in enumerate(successes):
        eps = [_episode(j < n, lengths) for j in range(10)]
        cps.append(_evaluation(1000 * (i + 1), eps))
    return {"name": f"{method}_s{seed}", "method": method, "seed": seed,
            "config": {"steps": 2000, "eval_every": 1000, "eval_episodes": 10, "encoder": "prefix", "noise": "tiled",
                       "l_min": 5, "l_max": 50, "sac": {"utd": 20, "batch_size": 256, "warmup": 40, "gamma": 0.999}},
            "base": {"name": "base57", "success_rate_iid_noise": 0.3, "success_rate_ci": [0.2, 0.4],
                     "per_seed": {"0": 0.3}, "length": 20, "episodes_per_seed": 10},
            "train": {"wall_time_s": 60.0 * (seed + 1), "final_cost": 20.0 + seed}, "checkpoints": cps}


def _evaluate_both_ways(rec: dict) -> None:
    """Give every checkpoint of ``rec`` a sampled evaluation (tanh-tiled noise) and a deterministic one
    (zero noise, 6 of 10 successes), as the trainer records them."""
    for cp in rec["checkpoints"]:
        cp.update(deterministic=False, base_noise="tanh-tiled")
        cp["deterministic_eval"] = {**_evaluation(cp["env_steps"], [_episode(j < 6, [20] * 3) for j in range(10)]),
                                    "deterministic": True, "base_noise": "zero"}


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setattr(vla_study, "RESULTS", tmp_path)
    monkeypatch.setattr(vla_study, "RUNS", tmp_path / "vla_runs")
    return tmp_path


def test_plan_starts_every_method_before_the_next_seed():
    runs = vla_study.plan([0, 1, 2])
    assert [r.method for r in runs[:4]] == [m for m, _, _ in vla_study.METHODS]
    assert {r.seed for r in runs[:4]} == {0} and len({r.name for r in runs}) == 12 + len(vla_study.PROBES)
    modes = {r.method: r.mode for r in runs}
    assert modes["DSRL QF=20"] == {"dsrl": True, "qf": 20} and modes["TARC K=0.03"] == {"budget": 0.03}
    probes = [r for r in runs if r.probe]  # the targeted runs come last, seed 0 only, and not without seed 0
    assert runs[-len(probes):] == probes and [r.name for r in probes] == ["DSRL-QF20-mean_s0", "TARC-c20-ownlength_s0"]
    assert not any(r.probe for r in vla_study.plan([1, 2]))


def test_a_probe_changes_only_its_sac_setting(tmp_path):
    import argparse

    args = argparse.Namespace(base="tiny", encoder="prefix", noise="tiled", init_std=0.5, task=57, steps=100,
                              eval_every=50, eval_episodes=2, utd=3, batch_size=8, warmup=5)
    runs = {r.name: r for r in vla_study.plan([0])}
    base, mean = (vla_study.train_config(runs[n], args, tmp_path) for n in ("DSRL-QF20_s0", "DSRL-QF20-mean_s0"))
    assert base.sac.critic_reduction == "pair" and mean.sac.critic_reduction == "mean"  # the study's, DSRL's
    assert (mean.sac.utd, mean.sac.batch_size, mean.sac.warmup) == (3, 8, 5) and mean.dsrl and mean.policy.fixed_length == 20
    assert runs["DSRL-QF20-mean_s0"].mode["sac"] == {"critic_reduction": "mean"}  # the plan itself is not consumed
    own = vla_study.train_config(runs["TARC-c20-ownlength_s0"], args, tmp_path)
    assert own.policy.separate_length_net and own.policy.fixed_length is None and own.budget.cost == 20.0
    spread = vla_study.Run("x_s0", "x", 0, {"dsrl": True, "qf": 20, "policy": {"init_std": 0.25}}, probe=True)
    cfg = vla_study.train_config(spread, args, tmp_path)
    assert cfg.policy.init_std == 0.25 and cfg.policy.noise_shape == "tiled" and cfg.policy.fixed_length == 20


def test_episode_metrics_measure_spread_within_episodes():
    ev = _evaluation(100, [_episode(True, [10, 20, 30]), _episode(False, [40, 40])])
    m = vla_study.episode_metrics(ev)
    assert m["chunk_length_within_episode_std"] == pytest.approx((np.std([10, 20, 30]) + 0.0) / 2)
    assert m["chunk_length_within_episode_range"] == pytest.approx(10.0)
    assert m["chunk_length_first_decision"] == pytest.approx(25.0)  # 10 and 40
    assert m["chunk_length_later_decisions"] == pytest.approx((20 + 30 + 40) / 3)
    assert m["queries_per_100_steps"] == pytest.approx(100 * 5 / (60 + 400))
    assert m["success_rate"] == 0.5 and m["pi0_calls_per_episode"] == 2.5


def test_aggregate_builds_table_tests_and_figures(results):
    for s, (a, b, c) in enumerate([(6, 7, 3), (5, 6, 4), (7, 7, 2)]):
        for method, n, lengths in (("DSRL QF=20", a, [20] * 6), ("TARC c=20", b, [10, 30, 40]),
                                   ("DSRL QF=32", c, [32] * 4), ("TARC K=0.03", b, [30, 40])):
            rec = _record(method, s, [n // 2, n], lengths)
            vla_study.write_json(vla_study.RUNS / f"{rec['name']}.json", rec)
    s = vla_study.aggregate(None)
    t = s["table"]
    assert t["DSRL QF=20"]["success_rate"]["seeds"] == [0.6, 0.5, 0.7]
    assert t["TARC c=20"]["success_rate"]["mean"] == pytest.approx(2 / 3)
    assert t["DSRL QF=20"]["success_rate_all_checkpoints"]["seeds"] == pytest.approx([0.45, 0.35, 0.5])
    assert t["TARC c=20"]["chunk_length_min"]["mean"] == 10 and t["TARC c=20"]["chunk_length_max"]["mean"] == 40
    c = s["comparisons"]["TARC c=20 vs DSRL QF=20"]
    assert c["pi0_call_reduction"] == pytest.approx(1 - 3 / 6)  # 3 calls vs 6 per episode
    assert c["success_rate"]["delta"] == pytest.approx(2 / 3 - 0.6)
    assert c["success_rate"]["tost_margin"] == pytest.approx(0.05 * 0.6)  # 5% of the baseline mean
    assert "TARC c=20 vs DSRL QF=32" in s["comparisons"]
    assert s["budgets"] == {"TARC K=0.03": 0.03} and s["final_lambda"]["TARC K=0.03"] == [20.0, 21.0, 22.0]
    assert s["budget_note"].startswith("2,000 env steps per run = 2% of DSRL's")
    ot = s["over_training"]["DSRL QF=20"]  # every checkpoint, in order, over seeds
    assert [row["env_steps"] for row in ot] == [1000, 2000]
    assert ot[0]["success_rate"]["seeds"] == [0.3, 0.2, 0.3] and ot[1]["success_rate"]["mean"] == pytest.approx(0.6)
    assert ot[1]["pi0_calls_per_episode"]["mean"] == 6 and s["over_training"]["TARC c=20"][0]["chunk_length_mean"]["mean"] \
        == pytest.approx(80 / 3)
    for f in ("vla_summary.json", "vla_study.md", "vla_fig5.png", "vla_chunk_length.png"):
        assert (results / f).stat().st_size > 0, f
    md = (results / "vla_study.md").read_text()
    assert "| TARC c=20 | 3 | 0.67" in md and "pi0 calls per episode: 50% fewer" in md and "p = 0.100" in md
    assert "lambda ended at 20.0, 21.0, 22.0" in md
    # where the success delta's CI lies, and the TOST verdict in the studies' shared words
    assert "delta +0.07 (bootstrap CI -0.03 to +0.17, includes 0), permutation p = 0.700" in md  # TARC vs QF=20
    assert ("delta +0.37 (bootstrap CI +0.27 to +0.47, above 0: not below the baseline), permutation p = 0.100 (3 "
            "against 3 seeds cannot reach p < 0.05: the lowest p they allow is 0.100), TOST p = 0.994 (margin 0.015): "
            "not shown equivalent within 5%: not worse by more than 5% (p = 0.004), but it may be more than 5% better "
            "(p = 0.994)") in md  # TARC vs QF=32
    # K = 0.03 realised: 2 queries per episode, 7 / 6 / 7 of 10 succeeding in 70 steps, the rest at the 400-step cap
    realised = np.mean([20 / (70 * n + 400 * (10 - n)) for n in (7, 6, 7)])
    assert (f"realised {realised:.4f} queries per env step at the final evaluation against K = 0.03 "
            f"({1 - realised / 0.03:.1%} under; goal: within 5%)") in md
    assert "| 1,000 | 0.27 / 6.0 / 20.0 | 0.13 / 4.0 / 32.0 |" in md  # over training: QF=20, QF=32, ...
    first, last = s["comparisons_by_checkpoint"]["TARC c=20 vs DSRL QF=20"]
    assert first["success_rate"]["delta"] == pytest.approx(0.3 - 0.8 / 3) and last["pi0_call_reduction"] == pytest.approx(0.5)
    assert f"| 2,000 | {last['success_rate']['delta']:+.2f} [" in md and "| 50% fewer |" in md
    assert "/somewhere/on/this/machine" not in (results / "vla_summary.json").read_text()


def test_a_partial_record_is_not_done_and_shows_as_in_progress(results, capsys):
    """A run cut short (a session's end) leaves a partial record after each checkpoint: it is resumed, not
    skipped; the tables leave it out and the note lists its checkpoints."""
    run = next(r for r in vla_study.plan([0]) if r.name == "DSRL-QF20_s0")
    partial = {**_record("DSRL QF=20", 0, [2, 4], [20, 20]), "partial": True}
    _evaluate_both_ways(partial)
    vla_study.RUNS.mkdir(parents=True)
    (vla_study.RUNS / "DSRL-QF20_s0.json").write_text(json.dumps(partial))
    assert not vla_study._done(run, 2000)
    assert vla_study.aggregate(None) == {"runs": 0, "in_progress": [partial["name"]]}
    md = (results / "vla_study.md").read_text()
    assert "## Runs in progress" in md and "| DSRL QF=20, seed 0 | 2,000 | 0.40 | - | 0.60 | - | 2.0 |" in md
    # with the base measured under both noises, each evaluation stands beside its own reference
    partial["base"]["success_rate_by_noise"] = {"tanh-tiled": 0.1, "zero": 0.3}
    (vla_study.RUNS / "DSRL-QF20_s0.json").write_text(json.dumps(partial))
    vla_study.aggregate(None)
    assert "| DSRL QF=20, seed 0 | 2,000 | 0.40 | 0.10 | 0.60 | 0.30 | 2.0 |" in (results / "vla_study.md").read_text()
    (vla_study.RUNS / "TARC-c20_s0.json").write_text(json.dumps(_record("TARC c=20", 0, [3, 5], [40, 40])))
    summary = vla_study.aggregate(None)
    assert summary["methods"] == ["TARC c=20"] and summary["runs"] == 1  # the partial run is not in the tables
    # `status`: the finished run is done; the partial one, whose checkpoint went with its session, reads as
    # recorded at the env steps it reached (a new `run` trains it again from the start)
    partial["train"]["env_steps"] = 1000
    (vla_study.RUNS / "DSRL-QF20_s0.json").write_text(json.dumps(partial))
    capsys.readouterr()
    vla_study.main(["status", "--only", "DSRL-QF20,TARC-c20", "--seeds", "0", "--steps", "2000",
                    "--work", str(results / "work")])
    assert capsys.readouterr().out.splitlines() == [
        "DSRL-QF20_s0  main     recorded     at 1,000 of 2,000 env steps, no checkpoint",
        "TARC-c20_s0   main     done", "1 done, 1 recorded"]
    assert "| DSRL QF=20, seed 0 | 1,000 | 0.20 |" in (results / "vla_study.md").read_text()
    (vla_study.RUNS / "DSRL-QF20_s0.json").write_text(json.dumps({k: v for k, v in partial.items() if k != "partial"}))
    assert vla_study._done(run, 2000)


def test_a_finished_probe_is_reported_beside_the_baseline_seed_and_kept_out_of_the_tables(results):
    base = {**_record("DSRL QF=20", 0, [2, 4], [20, 20]), "name": "DSRL-QF20_s0"}
    probe = {**_record("DSRL QF=20, critic mean", 0, [3, 7], [20, 20]), "name": "DSRL-QF20-mean_s0"}
    tarc = _record("TARC c=20", 0, [3, 5], [40, 40])
    for r in (base, probe, tarc):
        _evaluate_both_ways(r)
    probe["config"]["sac"]["critic_reduction"] = "mean"
    vla_study.RUNS.mkdir(parents=True)
    for r in (base, probe, tarc):
        (vla_study.RUNS / f"{r['name']}.json").write_text(json.dumps(r))
    s = vla_study.aggregate(None)
    assert s["methods"] == ["DSRL QF=20", "TARC c=20"] and s["runs"] == 2
    md = (results / "vla_study.md").read_text()
    assert "## Targeted runs (seed 0)" in md
    assert "| DSRL QF=20, critic mean | critic_reduction = mean | 2,000 | 0.70 | 0.60 | 2.0 | 20.0 | 0.40 | 0.60 | 2.0 |" in md


def test_aggregate_without_runs_says_what_to_do(results):
    with pytest.raises(SystemExit, match="no run results"):
        vla_study.aggregate(None)


@pytest.mark.parametrize("argv, message", [
    (["--only", "TARC-c30"], "--only TARC-c30 is unknown"),
    (["--steps", "0"], "--steps must be >= 1, got 0"),
    (["--base", "/nonexistent/base"], "--base folder /nonexistent/base does not exist"),
])
def test_bad_input_ends_with_one_line(argv, message, capsys):
    args = ["run", "--base", "tiny", *argv] if "--base" not in argv else ["run", *argv]
    with pytest.raises(SystemExit) as exc:
        vla_study.main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert message in err, err


@pytest.mark.slow
def test_run_trains_one_run_on_ray_records_it_and_skips_it_next_time(results, tmp_path, tmp_path_factory, monkeypatch):
    from ray import cloudpickle

    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path_factory.mktemp("ray")))  # short: Ray's socket paths are limited
    cloudpickle.register_pickle_by_value(vla_study)  # the Ray worker writes into this test's RUNS, not the committed one
    committed = {p: p.read_bytes() for p in (Path(vla_study.__file__).parent / "results" / "vla_runs").glob("*.json")}
    work = tmp_path / "work"
    argv = ["run", "--workers", "1", "--base", "tiny", "--steps", "30", "--eval-every", "30", "--eval-episodes", "1",
            "--utd", "1", "--batch-size", "4", "--warmup", "1", "--only", "TARC-c20", "--seeds", "0", "--work", str(work)]
    try:
        vla_study.main(argv)
    finally:
        cloudpickle.unregister_pickle_by_value(vla_study)
    assert {p: p.read_bytes() for p in committed} == committed
    path = vla_study.RUNS / "TARC-c20_s0.json"
    text = path.read_text()
    rec = json.loads(text)
    assert rec["method"] == "TARC c=20" and rec["config"]["budget"]["cost"] == 20.0
    assert rec["config"]["policy"]["encoder"] == "prefix" and rec["config"]["policy"]["base"] == "tiny"
    assert rec["train"]["env_steps"] >= 30 and len(rec["checkpoints"]) == 1
    assert "partial" not in rec and "finished_utc" in rec  # the partial record of its checkpoint was replaced
    ev = rec["checkpoints"][0]
    assert ev["episodes"] == 1 and 5 <= ev["chunk_length"]["min"] <= ev["chunk_length"]["max"] <= 50
    assert str(tmp_path) not in text  # no path of this machine in a committed record
    mtime = path.stat().st_mtime_ns
    vla_study.main(argv)  # done: skipped (Ray is not even started)
    assert path.stat().st_mtime_ns == mtime
    # the diagnostics read this run's log and probe its final critic over L
    from benchmarks import vla_diagnostics

    monkeypatch.setattr(vla_diagnostics, "RUNS", vla_study.RUNS)
    monkeypatch.setattr(vla_diagnostics, "RESULTS", results)
    d, = vla_diagnostics.diagnose(work)["runs"]
    cb = d["critic_by_length"]
    assert cb["lengths"] == list(range(5, 51, 5)) and len(cb["q"]) == 10 and cb["states"] == rec["train"]["decisions"]
    assert cb["argmax_length"] in cb["lengths"] and 5 <= cb["actor_length_mean"] <= 50
    assert d["q_final"] < 0 and (results / "vla_diagnostics.png").is_file()
    cs = d["critic_spread"]  # the same decisions, the critic's members as taken
    assert cs["members"] == 10 and cs["states"] == cb["states"] and cs["min"] <= cs["pair"] <= 0 <= cs["std"]


def test_base_provenance_reads_what_the_commands_wrote(tmp_path, monkeypatch):
    from benchmarks import vla_base

    monkeypatch.setattr(vla_base, "RESULTS", tmp_path / "results")
    demos, run = tmp_path / "demos57", tmp_path / "base57"
    demos.mkdir()
    (demos / "demos_summary.json").write_text(json.dumps({
        "episodes": 60, "frames": 6600, "seconds": {"total": 1.0},
        "tasks": [{"suite": "libero_90", "task_id": 57, "attempted": 60, "succeeded": 60, "recorded": 60}],
        "config": {"episodes": 30, "random_starts": 30, "out": str(demos)}}))
    run.mkdir()
    hist = [{"step": 10 * i, "loss": 1.0 / i, "steps_per_s": 2.5} for i in range(1, 5)]
    (run / "pretrain_log.json").write_text(json.dumps({
        "steps": 40, "frames": 6600, "episodes": 60, "parameters": 1_140_000, "size": "small", "dims": {},
        "config": {"batch_size": 16, "lr": 3e-4, "dataset": str(demos)}, "history": hist}))
    for step, rate, ci in ((20, 0.1, [None, None]), (40, 0.4, [0.3, 0.5])):
        snap = run / "snapshots" / f"{step:06d}"
        snap.mkdir(parents=True)
        (snap / "base_eval.json").write_text(json.dumps({
            "success_rate": rate, "success_rate_ci": ci, "per_seed": {"0": rate}, "episodes_per_seed": 10,
            "length": 20, "noise": "iid"}))
    vla_base.main(["--demos", str(demos), "--pretrain", str(run), "--chosen", str(run / "snapshots" / "000040")])
    rec = json.loads((tmp_path / "results" / "vla_base.json").read_text())
    assert [(s["step"], s["success_rate"]) for s in rec["snapshots"]] == [(20, 0.1), (40, 0.4)]
    assert rec["chosen"]["snapshot"] == "base57/snapshots/000040" and rec["chosen"]["success_rate"] == 0.4
    assert rec["chosen"]["zero_noise"] is None and rec["chosen"]["step"] is None  # not written by these fakes
    assert rec["pretrain"]["loss_first"] == 1.0 and rec["demos"]["random_starts"] == 30
    assert str(tmp_path) not in (tmp_path / "results" / "vla_base.json").read_text()
    assert (tmp_path / "results" / "vla_base.png").stat().st_size > 0
    # the study's base is the run folder, evaluated under the actor's noise and zero noise only: both are drawn
    (run / "base_eval_tanh-tiled_std0.5.json").write_text(json.dumps({
        "success_rate": 0.1, "success_rate_ci": [0.0, 0.2], "per_seed": {"0": 0.1, "1": 0.0, "2": 0.2},
        "episodes_per_seed": 10, "length": 20, "noise": "tanh tiled"}))
    (run / "base_eval_zero.json").write_text(json.dumps({
        "success_rate": 0.3, "success_rate_ci": [0.3, 0.3], "per_seed": {"0": 0.3, "1": 0.3, "2": 0.3},
        "episodes_per_seed": 10, "length": 20, "noise": "zero"}))
    (run / "base_eval_zero_L27.json").write_text(json.dumps({
        "success_rate": 0.5, "success_rate_ci": [None, None], "per_seed": {"0": 0.5}, "episodes_per_seed": 10,
        "length": 27, "noise": "zero"}))
    (run / "base_eval_iid_L40.json").write_text(json.dumps({  # `tarc-vla base-eval --length 40`'s default name
        "success_rate": 0.2, "success_rate_ci": [None, None], "per_seed": {"0": 0.2}, "episodes_per_seed": 10,
        "length": 40, "noise": "iid N(0,1) [50, 32] per query"}))
    chosen = vla_base.collect(demos, run, run)["chosen"]
    assert vla_base.chosen_points(chosen) == [("chosen, i.i.d. noise, L = 40 (1 seed): 0.20", 0.2),
                                              ("chosen, tanh-tiled, std 0.5 noise, L = 20 (3 seeds): 0.10", 0.1),
                                              ("chosen, zero noise, L = 20 (3 seeds): 0.30", 0.3),
                                              ("chosen, zero noise, L = 27 (1 seed): 0.50", 0.5)]
    assert vla_base.by_length(chosen) == {"i.i.d.": [(40, 0.2)], "tanh-tiled, std 0.5": [(20, 0.1)],
                                          "zero": [(20, 0.3), (27, 0.5)]}


def test_reference_lines_come_from_the_base_provenance_when_it_names_this_base(results):
    bases = [{"name": "base57", "success_rate_iid_noise": 0.3, "length": 20}]
    assert vla_study.base_references(bases) == [("base, i.i.d. noise, L = 20", 0.3, 20)]
    (results / "vla_base.json").write_text(json.dumps({"chosen": {"snapshot": "base57", "all_evaluations": [
        {"noise": "iid N(0,1) [50, 32] per query", "length": 20, "per_seed": {"0": 0.2, "1": 0.4}, "success_rate": 0.3},
        {"noise": "all-zero [50, 32] (deterministic)", "length": 32, "per_seed": {"0": 0.5}, "success_rate": 0.5}]}}))
    assert vla_study.base_references(bases) == [("base, i.i.d. noise, L = 20 (2 seeds)", 0.3, 20),
                                                ("base, zero noise, L = 32 (1 seed)", 0.5, 32)]
    assert vla_study.base_references([{"name": "other"}]) == []  # a provenance file of another base is not used
    # a run in progress is read beside the base at every L measured (an adaptive L runs it at other lengths)
    partial = {**_record("TARC c=20", 0, [2, 4], [30, 30]), "partial": True, "base": bases[0]}
    _evaluate_both_ways(partial)
    lines = vla_study.progress_lines([partial])
    assert lines[-2] == ("The unsteered base at each chunk length it was measured at: i.i.d. noise, L = 20 (2 seeds): "
                         "0.30; zero noise, L = 32 (1 seed): 0.50.")


def test_both_evaluations_and_the_base_under_the_same_noise_reach_the_table(results):
    """A run evaluated sampled and deterministically puts the mode's success and the base's success under
    each evaluation's noise (from its base-eval files) in the table; older records simply lack them."""
    for seed in range(2):
        rec = _record("DSRL QF=20", seed, [3, 4 + seed], [20] * 3)
        _evaluate_both_ways(rec)
        rec["base"]["success_rate_by_noise"] = {"iid": 0.3, "tanh-tiled": 0.2, "zero": 0.45}
        vla_study.write_json(vla_study.RUNS / f"{rec['name']}.json", rec)
    rec = _record("DSRL QF=32", 0, [3, 3], [32] * 3)  # an older record: one evaluation, no base by noise
    vla_study.write_json(vla_study.RUNS / f"{rec['name']}.json", rec)
    t = vla_study.aggregate(None)["table"]
    q20 = t["DSRL QF=20"]
    assert q20["success_rate"]["seeds"] == pytest.approx([0.4, 0.5])
    assert q20["success_rate_mode"]["seeds"] == pytest.approx([0.6, 0.6])
    assert q20["base_same_noise"]["seeds"] == pytest.approx([0.2, 0.2])
    assert q20["base_same_noise_mode"]["seeds"] == pytest.approx([0.45, 0.45])
    assert "success_rate_mode" not in t["DSRL QF=32"]
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in (results / "vla_study.md").read_text().splitlines()
            if line.startswith("| DSRL QF=")}
    assert [c.split(" [")[0] for c in rows["DSRL QF=20"][2:6]] == ["0.45", "0.20", "0.60", "0.45"]  # sampled, base, mode, base
    assert rows["DSRL QF=32"][3:6] == ["n/a"] * 3
    s = json.loads((results / "vla_summary.json").read_text())
    assert [r["success_rate_mode"]["mean"] for r in s["over_training"]["DSRL QF=20"]] == pytest.approx([0.6] * 2)
    assert "success_rate_mode" not in s["over_training"]["DSRL QF=32"][0]  # only where every seed has it
    md = (results / "vla_study.md").read_text()
    assert " (0.60) / " in md.split("## Over training")[1].split("\n\n")[2]  # the mode beside the sampled success


def test_the_base_is_read_under_the_actors_initial_std(results):
    """A run whose actor starts at init_std 0.5 is compared with ``base_eval_tanh-tiled_std0.5.json``, not
    with the std-1 file of the same noise name."""
    rec = _record("DSRL QF=20", 0, [3, 4], [20] * 3)
    c = rec["config"]  # a nested record, as the study writes them now
    rec["config"] = {**c, "policy": {"encoder": "prefix", "noise_shape": "tiled", "l_min": 5, "l_max": 50, "init_std": 0.5}}
    _evaluate_both_ways(rec)
    rec["base"]["success_rate_by_noise"] = {"tanh-tiled": 0.07, "tanh-tiled_std0.5": 0.13, "zero": 0.2}
    vla_study.write_json(vla_study.RUNS / f"{rec['name']}.json", rec)
    q20 = vla_study.aggregate(None)["table"]["DSRL QF=20"]
    assert q20["base_same_noise"]["seeds"] == pytest.approx([0.13])
    assert q20["base_same_noise_mode"]["seeds"] == pytest.approx([0.2])
    assert vla_study.base_noise_key("tanh-full", 1.0) == "tanh-full" and vla_study.base_noise_key("zero", 0.5) == "zero"
    assert vla_study.base_noise_key("zero", 0.5, 32) == "zero_L32" and vla_study.base_noise_key("zero", 0.5, 20) == "zero"


def test_a_fixed_length_baseline_is_read_beside_the_base_at_its_own_length(results):
    """QF=32 is compared with ``base_eval_<noise>_L32.json`` (`tarc-vla base-eval --length 32`), not with L = 20's."""
    rec = _record("DSRL QF=32", 0, [3, 4], [32] * 3)
    rec["config"] = {**rec["config"], "policy": {"encoder": "prefix", "noise_shape": "tiled", "l_min": 5, "l_max": 50,
                                                 "init_std": 0.5, "fixed_length": 32}}
    _evaluate_both_ways(rec)
    rec["base"]["success_rate_by_noise"] = {"tanh-tiled_std0.5": 0.1, "tanh-tiled_std0.5_L32": 0.27, "zero": 0.3,
                                            "zero_L32": 0.5}
    vla_study.write_json(vla_study.RUNS / f"{rec['name']}.json", rec)
    q32 = vla_study.aggregate(None)["table"]["DSRL QF=32"]
    assert q32["base_same_noise"]["seeds"] == pytest.approx([0.27])
    assert q32["base_same_noise_mode"]["seeds"] == pytest.approx([0.5])
    md = (results / "vla_study.md").read_text()
    assert ("- **DSRL QF=32 against its unsteered base under the same noise**: sampled 0.40 against 0.27 (+0.13); "
            "mode 0.60 against 0.50 (+0.10).") in md
    partial = {**rec, "name": "DSRL-QF32_s1", "seed": 1, "partial": True}
    assert "| DSRL QF=32, seed 1 | 1,000 | " in "\n".join(vla_study.progress_lines([partial]))
    assert any(line.split(" | ")[3:6] == ["0.27", "0.60", "0.50"] for line in vla_study.progress_lines([partial]))


def test_base_info_keys_every_base_eval_file_by_its_name(tmp_path):
    base = tmp_path / "base57"
    base.mkdir()
    for stem, rate in (("base_eval", 0.2), ("base_eval_tanh-tiled", 0.07), ("base_eval_tanh-tiled_std0.5", 0.13)):
        (base / f"{stem}.json").write_text(json.dumps({"success_rate": rate, "success_rate_ci": [0, 1], "per_seed": {},
                                                       "length": 20, "episodes_per_seed": 10, "noise_name": "x"}))
    assert vla_study.base_info(str(base))["success_rate_by_noise"] == {"iid": 0.2, "tanh-tiled": 0.07,
                                                                        "tanh-tiled_std0.5": 0.13}


def test_the_final_record_reads_a_base_eval_written_while_the_run_trained(results, tmp_path, monkeypatch):
    """The partial records keep the base as it was at the start; the final one reads it again, so a
    ``tarc-vla base-eval`` run alongside the training reaches the run's table row."""
    import argparse

    import tarc_vla.training.trainer as trainer_mod

    base = tmp_path / "base57"
    base.mkdir()

    class Recorded(trainer_mod.Trainer):  # the real trainer's bookkeeping, without its 10 s of set-up
        def __init__(self, cfg, resume=False, progress=True):
            self.cfg, self.env_steps, self.decisions, self.episodes, self.cost, self.wall_time_s = cfg, 10, 1, 0, 0.0, 1.0

        def train(self, on_checkpoint=None):
            history = [{"env_steps": 10, "success_rate": 0.5}]
            on_checkpoint(history)
            (base / "base_eval_zero.json").write_text(json.dumps({"success_rate": 0.4}))
            return history

        def close(self):
            pass

    monkeypatch.setattr(trainer_mod, "Trainer", Recorded)
    args = argparse.Namespace(base=str(base), encoder="prefix", noise="tiled", init_std=0.5, task=57, steps=10,
                              eval_every=10, eval_episodes=1, utd=1, batch_size=4, warmup=1)
    run = next(r for r in vla_study.plan([0]) if r.name == "DSRL-QF20_s0")
    rec = vla_study.run_one(run, args, tmp_path / "work")
    assert rec["base"]["success_rate_by_noise"] == {"zero": 0.4} and rec["base"]["success_rate_zero_noise"] == 0.4
    assert "partial" not in json.loads((vla_study.RUNS / "DSRL-QF20_s0.json").read_text())
