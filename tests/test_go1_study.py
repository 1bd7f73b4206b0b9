"""The Go1 study's plan and aggregation (on run records made up here; the real runs are committed JSON)."""

import argparse
import json
from pathlib import Path

import pytest

import benchmarks.go1_study as study
from benchmarks.study import select_runs


def test_plan_starts_with_seed_zero_of_every_part():
    runs = study.plan()
    names = [r.name for r in runs]
    assert len(names) == len(set(names)) == 3 * 3 + 4 + 8 + 7 + 2 * 4 + 3 + 1 + 3 + 2 * (1 + 3)
    assert [r.name for r in runs[:7]] == ["PPO-50Hz_s0", "PPO-20Hz_s0", "TARC-4_s0", "TARC-4_K0.3_s0",
                                          "TARC-4_K0.4_s0", "TARC-4_K0.6_s0", "TARC-4_K0.7_s0"]
    extra, runs, names = runs[-8:], runs[:-8], names[:-8]  # seeds 3 and 4 of the headline comparison: at the end
    cfg = {r.name: r.cfg for r in runs}
    assert cfg["TARC-4_s1"] == dict(variant="tarc", max_hold=4, cost=0.005, seed=1)
    assert cfg["PPO-20Hz_s2"] == dict(variant="fixed", rate=20.0, seed=2)
    assert runs[7].name == "TARC-4_c0_s0" and runs[7].group == "probe" and cfg["TARC-4_c0_s0"]["cost"] == 0.0
    # the sweep uses the default dual ascent (lambda from 0, the Go1's step); the probes the RC car's step from c
    assert cfg["TARC-4_K0.3_s0"] == dict(variant="tarc", max_hold=4, budget=0.3, seed=0)
    assert cfg["TARC-4_K0.3_l0.005_s0"] == dict(variant="tarc", max_hold=4, budget=0.3, lambda0=0.005, dual_lr=0.05,
                                                seed=0)
    # the longer runs come last but the repeated warm-up chains, continue the same seed of their main run, and have their own budget
    long = [r for r in runs if r.group == "long"]
    pairs = [("PPO-50Hz", 1), ("TARC-4", 1), ("PPO-20Hz", 1), ("PPO-20Hz", 0), ("PPO-20Hz", 2), ("PPO-50Hz", 0),
             ("PPO-50Hz", 2)]
    assert runs[-len(pairs) - 15:-15] == long and [r.name for r in long] == [f"{m}_s{s}_10M" for m, s in pairs]
    assert [(r.continues, r.steps) for r in long] == [(f"{m}_s{s}", 10_000_000) for m, s in pairs]
    assert cfg["TARC-4_s1_10M"] == cfg["TARC-4_s1"]
    # besides them the warm-up chains have their own budget, each run continuing the one before of its seed;
    # seed 0's is a probe before seeds 1-2 of the main runs, seeds 1 and 2 repeat it after the longer runs; the two
    # tight budgets trained on to 10M (their study-budget run's settings, from its checkpoint) come last, with the
    # free TARC-4 (c = 0) to 10M between them
    by_name = {r.name: r for r in runs}
    chains = {s: [f"TARC-4_c0.005_w5M_{n}M_s{s}" for n in (10, 20, 30, 40)] for s in (0, 1, 2)}
    tight = [by_name[n] for n in ("TARC-4_K0.3_s0_10M", "TARC-4_c0_s0_10M", "TARC-4_K0.4_s0_10M")]
    assert runs[-7:-4] == tight and [(r.group, r.steps, r.continues) for r in tight] == [
        ("budget", 10_000_000, "TARC-4_K0.3_s0"), ("probe", 10_000_000, "TARC-4_c0_s0"),
        ("budget", 10_000_000, "TARC-4_K0.4_s0")]
    assert [r.cfg for r in tight] == [cfg["TARC-4_K0.3_s0"], cfg["TARC-4_c0_s0"], cfg["TARC-4_K0.4_s0"]]
    assert {r.name for r in runs if r.steps} == ({r.name for r in long} | {w for c in chains.values() for w in c}
                                                 | {r.name for r in tight} | {"TARC-4-ownhold_s1_10M"}
                                                 | {f"TARC-4-ownhold_c0.005_w5M_{n}M_s1" for n in (10, 20, 30)})
    for s, warm in chains.items():
        assert [(by_name[w].steps, by_name[w].continues) for w in warm] == [(10_000_000, None), (20_000_000, warm[0]),
                                                                            (30_000_000, warm[1]), (40_000_000, warm[2])]
        assert all(cfg[w] == dict(variant="tarc", max_hold=4, cost=0.005, cost_warmup=5_000_000, seed=s) for w in warm)
        assert names.index(warm[0]) < names.index(warm[1]) < names.index(warm[2]) < names.index(warm[3])
    assert names.index(chains[0][-1]) < names.index("PPO-50Hz_s1") and names[-15:-7] == chains[1] + chains[2]
    # then TARC-4 at the paper's c with its own hold network, from scratch, on the seed of TARC-4_s1_10M
    own = runs[-4]
    assert (own.name, own.group, own.steps, own.continues) == ("TARC-4-ownhold_s1_10M", "probe", 10_000_000, None)
    assert own.cfg == {**cfg["TARC-4_s1_10M"], "separate_hold_net": True}
    # last, the warm-up chain of that seed with the own hold network, to 30M: seed 1's chain with one setting changed
    chain = runs[-3:]
    assert [(r.name, r.steps, r.continues) for r in chain] == [
        ("TARC-4-ownhold_c0.005_w5M_10M_s1", 10_000_000, None),
        ("TARC-4-ownhold_c0.005_w5M_20M_s1", 20_000_000, "TARC-4-ownhold_c0.005_w5M_10M_s1"),
        ("TARC-4-ownhold_c0.005_w5M_30M_s1", 30_000_000, "TARC-4-ownhold_c0.005_w5M_20M_s1")]
    assert all(r.cfg == {**cfg[chains[1][0]], "separate_hold_net": True} and r.group == "probe" for r in chain)
    assert chain[1].method == "TARC-4 own hold network c=0.005 warm-up 5M, 20M steps"
    # then seeds 3 and 4, one after the other, of PPO-50Hz at 10M (from scratch: no main run of those seeds) and of
    # the warm-up chain to 30M
    for s, seed_runs in ((3, extra[:4]), (4, extra[4:])):
        assert [(r.name, r.group, r.steps, r.continues) for r in seed_runs] == [
            (f"PPO-50Hz_s{s}_10M", "long", 10_000_000, None), (f"TARC-4_c0.005_w5M_10M_s{s}", "probe", 10_000_000, None),
            (f"TARC-4_c0.005_w5M_20M_s{s}", "probe", 20_000_000, f"TARC-4_c0.005_w5M_10M_s{s}"),
            (f"TARC-4_c0.005_w5M_30M_s{s}", "probe", 30_000_000, f"TARC-4_c0.005_w5M_20M_s{s}")]
        assert (seed_runs[0].cfg == {**cfg["PPO-50Hz_s2_10M"], "seed": s}
                and seed_runs[-1].cfg == {**cfg[chains[1][-1]], "seed": s})


def test_a_longer_run_starts_from_a_copy_of_its_main_run(tmp_path):
    run = next(r for r in study.plan() if r.name == "TARC-4_s1_10M")
    assert study.run_folder(run, tmp_path) == tmp_path / run.name and not (tmp_path / run.name).exists()
    (tmp_path / "TARC-4_s1").mkdir()
    (tmp_path / "TARC-4_s1" / "checkpoint.pt").write_bytes(b"2M")
    out = study.run_folder(run, tmp_path)
    assert (out / "checkpoint.pt").read_bytes() == b"2M"
    (out / "checkpoint.pt").write_bytes(b"10M")  # the copy trains on; the main run keeps its checkpoint
    assert study.run_folder(run, tmp_path) == out and (out / "checkpoint.pt").read_bytes() == b"10M"
    assert (tmp_path / "TARC-4_s1" / "checkpoint.pt").read_bytes() == b"2M"


def _record(name, method, group, seed, reward, queries, budget=None, ratio=0.5):
    scen = {s: {"unpenalized_reward": reward + i, "penalized_reward": reward + i - 0.005 * queries,
                "queries_per_1000_steps": queries, "control_frequency_hz": queries / 20,
                "discounted_query_ratio": ratio, "linear_velocity_rms_error": 0.3, "yaw_rate_rms_error": 0.2,
                "fall_fraction": 0.0} for i, s in enumerate(("gentle_curve", "velocity_changes", "run_then_turn"))}
    curve = [{"env_steps": 1000 * (i + 1), "episode_return": float(i), "queries_per_1000_steps": queries,
              "query_ratio": ratio, "cost": 0.01} for i in range(6)]
    rec = {"name": name, "method": method, "group": group, "seed": seed,
           "config": {"steps": 6000, "num_envs": 64, "budget": budget},
           "train": {"env_steps": 6000, "wall_time_s": 60.0, "curve": curve}, "eval": {"scenarios": scen}}
    rec["summary"] = {k: study.scenario_mean(rec["eval"], k) for k in study.METRICS}
    return rec


def test_aggregate_compares_tarc_with_both_baselines_and_tracks_k(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "RESULTS", tmp_path)
    monkeypatch.setattr(study, "RUNS", tmp_path / "go1_runs")
    (tmp_path / "go1_runs").mkdir()
    recs = [_record(f"{m}_s{s}", m, "main", s, r + 0.1 * s, q) for s in (0, 1, 2)
            for m, r, q in (("PPO-50Hz", 30.0, 1000), ("PPO-20Hz", 25.0, 400), ("TARC-4", 30.05, 360))]
    recs.append(_record("TARC-4_K0.3_s0", "TARC-4 K=0.3", "budget", 0, 27.0, 300, budget=0.3, ratio=0.29))
    probe = _record("TARC-4_c0_s0", "TARC-4 c=0", "probe", 0, 12.0, 700)
    probe["config"]["cost"] = 0.0
    recs.append(probe)
    for name, warmup, falls in (("TARC-4_c0.005_w1M_s0", 1000, 1.0), ("TARC-4_c0.005_w5M_10M_s0", 3000, 0.25),
                                ("TARC-4-ownhold_c0.005_w5M_10M_s0", 3000, 0.75)):
        label = f"{study.OWN_HOLD_METHOD if 'ownhold' in name else 'TARC-4'} c=0.005 warm-up {warmup // 1000}k"
        warm = _record(name, label, "probe", 0, 0.5 if falls > 0.5 else 20.0, 300)
        warm["config"]["cost"], warm["config"]["cost_warmup"] = 0.005, warmup
        if "ownhold" in name:
            warm["config"]["separate_hold_net"] = True
        for sc in warm["eval"]["scenarios"].values():
            sc["fall_fraction"] = falls
        warm["summary"] = {k: study.scenario_mean(warm["eval"], k) for k in study.METRICS}
        recs.append(warm)
    longer = _record("TARC-4_s1_10M", "TARC-4", "long", 1, 29.0, 350)
    longer["config"]["variant"] = "tarc"
    hold = [1] * 300 + [4] * 700  # 50 Hz from the kick at step 250 to step 300, 12.5 Hz after
    longer["push_test"] = {"frequency_hz_windows": {"before": 12.5, "during": 50.0, "after": 12.5}, "fell": False,
                           "episode_length": 1000, "queries": 475, "push_step": 250, "push_velocity": 1.0,
                           "push_duration": 0.2, "trace": {"control_frequency_hz": [50.0 / h for h in hold],
                                                           "push_force": [[0.0, 0.0, 0.0]] * 1000, "hold": hold}}
    recs.append(longer)
    own = _record("TARC-4-ownhold_s1_10M", study.OWN_HOLD_METHOD, "probe", 1, 25.0, 280)
    own["config"].update(cost=0.005, variant="tarc", separate_hold_net=True)
    recs.append(own)
    for r in recs:
        (tmp_path / "go1_runs" / f"{r['name']}.json").write_text(json.dumps(r))
    s = study.aggregate(argparse.Namespace())
    tost = s["comparisons"]["TARC-4 vs PPO-50Hz"]["unpenalized_reward"]
    assert abs(tost["delta"] - 0.05) < 1e-9 and tost["equivalent"]
    assert s["table"]["TARC-4"]["queries_per_1000_steps"]["mean"] == 360
    (row,) = s["budget_study"]
    assert row["K"] == 0.3 and abs(row["train_rel_error"] - 1 / 30) < 1e-9 and row["within_5pct"]
    md = (tmp_path / "go1_study.md").read_text()
    assert "TARC-4 makes 360 queries per 1000 env steps (64% fewer" in md and "within 5%" in md
    assert "cannot make fewer than 333 queries per 1000 steps" in md and "at 360 per 1000 it stays in their range" in md
    p = next(p for p in s["probes"] if p["c"] == 0)
    assert len(s["probes"]) == 5 and p["method"] == "TARC-4 c=0" and p["queries_per_1000_steps"] == 700 and p["final_train_return"] == 5.0
    assert "| TARC-4 c=0 | 0 | 0 | 6,000 | 5.000 | 13.00 | 700 | 0% |" in md
    # the short warm-up is read against c = 0; the longer one says whether TARC-4 kept walking once c is paid
    assert "Ramping c in from 0 over the first 1,000 env steps (TARC-4 c=0.005 warm-up 1k) does not avoid it" in md
    assert ("Ramped in over the first 3,000 of 6,000 env steps (TARC-4 c=0.005 warm-up 3k, seed 0): with c paid in full from "
            "there, the training episode return goes from 2.000 to 5.000; on the scenarios 21.00 unpenalised, 25% falls, "
            "300 queries / 1000 steps (TARC-4 with the constant c at 6,000 steps: 31.15, 0% falls).") in md
    # in the warm-up chain, the own hold network is read against the shared trunk's chain of the same seed and budget
    assert ("(TARC-4 own hold network c=0.005 warm-up 3k, seed 0): with c paid in full from there, the training episode "
            "return goes from 2.000 to 5.000; on the scenarios 1.50 unpenalised, 75% falls, 300 queries / 1000 steps (TARC-4 "
            "with the constant c at 6,000 steps: 31.15, 0% falls). The shared trunk's chain, same seed and budget: 21.00 "
            "unpenalised, 25% falls, 300 queries / 1000 steps: the shared trunk walks where the own hold network still "
            "falls.") in md
    warms = [p for p in s["probes"] if p["cost_warmup"]]
    walking = {**next(p for p in warms if p["separate_hold_net"]), "fall_fraction": 0.1, "unpenalized_reward": 23.0}
    assert study._own_chain_reading(walking, warms).endswith("both walk, the own hold network +2.00 unpenalised (one "
                                                             "seed: a lead, not a result).")
    assert study._own_chain_reading({**walking, "seed": 5}, warms).endswith("is not recorded yet.")
    # the own hold network is read against TARC-4 of the same seed with the shared trunk
    assert ("With its own hold network (TARC-4 own hold network, seed 1, c = 0.005 from the start, no warm-up), after "
            "6,000 env steps: 26.00 unpenalised, 0% falls, 280 queries / 1000 steps; TARC-4 with the shared trunk, the "
            "same seed, after 6,000: 30.00, 0% falls. The shared trunk does not fall more") in md
    fell = {"fall_fraction": 1.0, "final_train_return": 0.3}
    assert study._own_hold_reading({"fall_fraction": 0.2}, fell).startswith("It walks where the shared trunk falls")
    assert study._own_hold_reading({**fell, "final_train_return": 0.7}, fell).startswith(
        "Both still fall: the own hold network learns faster (training episode return 0.700 against 0.300)")
    assert (tmp_path / "go1_learning_curves.png").stat().st_size > 0 and (tmp_path / "go1_budget.png").stat().st_size > 0
    # the longer run is reported apart, next to its main run at the main budget, and kept out of the table
    assert len(s["table"]["TARC-4"]["unpenalized_reward"]["seeds"]) == 3
    (lr,) = [r for r in s["long"] if r["method"] == "TARC-4"]
    assert lr["unpenalized_reward"] == 30.0 and abs(lr["from"]["unpenalized_reward"] - 31.15) < 1e-9
    assert "| TARC-4 | 1 | 6,000 | 0.00M | 5.000 | - | 30.00 | " in md and "| 31.15, 0% (6,000 steps) |" in md
    assert lr["decisions"] == 6000 * 350 / 1000 and lr["ppo50_return_at_decisions"] is None
    assert (tmp_path / "go1_long_curves.png").stat().st_size > 0
    # the push test of the longest TARC run that stays up is the study's figure 1
    assert s["push_figure"] == "TARC-4_s1_10M" and (tmp_path / "go1_push_recovery.png").stat().st_size > 0
    assert "| TARC-4 (TARC-4_s1_10M) | 6,000 | 12.5 | 50.0 | 12.5 | 475 | no |" in md


def test_a_budget_trained_on_is_its_own_row_and_the_traces_are_plotted(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "RESULTS", tmp_path)
    monkeypatch.setattr(study, "RUNS", tmp_path / "go1_runs")
    (tmp_path / "go1_runs").mkdir()
    recs = [_record("PPO-50Hz_s0", "PPO-50Hz", "main", 0, 20.0, 1000),
            _record("TARC-4_K0.3_s0", "TARC-4 K=0.3", "budget", 0, 1.0, 280, budget=0.3, ratio=0.28),
            _record("TARC-4_K0.4_s0", "TARC-4 K=0.4", "budget", 0, 2.0, 340, budget=0.4, ratio=0.34),
            _record("TARC-4_K0.3_s0_10M", "TARC-4 K=0.3", "budget", 0, 15.0, 300, budget=0.3, ratio=0.305)]
    recs[-1]["config"]["steps"] = 10_000_000
    recs[-1]["train"]["curve"][-1]["cost"] = 0.002
    for sc in recs[-1]["eval"]["scenarios"].values():
        sc["fall_fraction"] = 0.25
    recs[-1]["summary"] = {k: study.scenario_mean(recs[-1]["eval"], k) for k in study.METRICS}
    for name, n, ratio in (("TARC-4_c0_s0", 6000, 0.34), ("TARC-4_c0_s0_10M", 10_000_000, 0.29)):
        free = _record(name, "TARC-4 c=0", "probe", 0, 10.0, 300, ratio=ratio)
        free["config"].update(cost=0.0, steps=n)
        recs.append(free)
    for r in recs:
        (tmp_path / "go1_runs" / f"{r['name']}.json").write_text(json.dumps(r))
    s = study.aggregate(argparse.Namespace())
    # the same K at two lengths is two rows, not two seeds of one; the study's table keeps the shortest
    assert [(r["K"], r["steps"], r["seeds"]) for r in s["budget_study"]] == [(0.3, 6000, 1), (0.4, 6000, 1)]
    (row,) = s["budget_long"]
    assert (row["K"], row["steps"], row["seeds"], row["within_5pct"]) == (0.3, 10_000_000, 1, True)
    assert abs(row["train_ratio"] - 0.305) < 1e-12 and abs(row["fall_fraction"] - 0.25) < 1e-12
    md = (tmp_path / "go1_study.md").read_text()
    assert "| 0.3 | 1 | 0.280 | 6.7% (outside 5%) |" in md
    # K = 0.3 is within reach of TARC-4 (floor 0.262 at the Go1's gamma) but not of a hold of at most 3 (0.344)
    assert "= 0.262 at gamma = 0.97. The authors' TARC-4 holds at most 3 steps, so its floor is 0.344: K = 0.3 lies" in md
    assert "| 0.3 | 10,000,000 | 1 | 0.305 | 1.7% (within 5%) | 0.305 | 0.0020 | 16.00 | 300 | 25% |" in md
    assert (tmp_path / "go1_budget_traces.png").stat().st_size > 0
    # each length's budgets are read against the free ratio at that length: 0.3 binds at 6,000 steps, not at 10M
    assert "below the ratio TARC-4 chooses at c = 0 (0.340) are tracked within 5% (realised 0.280," in md
    assert ("K = 0.3 lies above it: there the constraint cannot bind, lambda stays near 0 (final 0.0020) and the "
            "realised ratio is the free policy's (0.305)") in md
    assert "below the ratio TARC-4 at 10,000,000 env steps chooses at c = 0" not in md


def test_longer_runs_are_compared_over_seeds_at_each_budget(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "RESULTS", tmp_path)
    monkeypatch.setattr(study, "RUNS", tmp_path / "go1_runs")
    (tmp_path / "go1_runs").mkdir()
    recs = [_record(f"PPO-50Hz_s{s}", "PPO-50Hz", "main", s, 5.0, 1000) for s in (0, 1)]
    for m, q, r, seeds in (("PPO-50Hz", 1000, 20.0, (0, 1, 2)), ("PPO-20Hz", 400, 19.0, (1,))):
        recs += [_record(f"{m}_s{s}_10M", m, "long", s, r + 0.1 * s, q) for s in seeds]
    recs += [_record(f"TARC-4_c0.005_w5M_30M_s{s}", "TARC-4 c=0.005 warm-up 5M, 30M steps", "probe", s, 20.05 + 0.1 * s,
                     270) for s in (0, 1)]
    for r in recs:
        r["config"].update(variant="fixed" if r["method"].startswith("PPO") else "tarc", cost=0.005)
        if r["group"] != "main":
            r["config"]["steps"] = 30_000_000 if r["method"].startswith("TARC") else 10_000_000
        (tmp_path / "go1_runs" / f"{r['name']}.json").write_text(json.dumps(r))
    s = study.aggregate(argparse.Namespace())
    groups = {(g["method"], g["env_steps"]): g for g in s["long_by_budget"]}
    assert list(groups) == [("PPO-20Hz", 10_000_000), ("PPO-50Hz", 10_000_000),
                            ("TARC-4 c=0.005 warm-up 5M, 30M steps", 30_000_000)]
    ppo = groups[("PPO-50Hz", 10_000_000)]
    assert ppo["seeds"] == [0, 1, 2] and abs(ppo["unpenalized_reward"]["mean"] - 21.1) < 1e-9
    c = s["long_comparisons"]["TARC-4 c=0.005 warm-up 5M, 30M steps vs PPO-50Hz (10M)"]["unpenalized_reward"]
    assert c["n"] == [2, 3] and abs(c["delta"] - (21.1 - 21.1)) < 1e-9 and c["equivalent"]
    assert s["long_comparisons"]["TARC-4 c=0.005 warm-up 5M, 30M steps vs PPO-20Hz (10M)"]["unpenalized_reward"] == {
        "n": [2, 1]}
    md = (tmp_path / "go1_study.md").read_text()
    assert "| PPO-50Hz | 10,000,000 | 0, 1, 2 | 21.10 [" in md and "(21.00, 21.10, 21.20) |" in md
    assert "| PPO-20Hz | 10,000,000 | 1 | 20.10 (20.10) |" in md
    assert "- **TARC-4 c=0.005 warm-up 5M, 30M steps vs PPO-50Hz (10M)**, unpenalised reward: delta +0.00" in md
    assert "Waiting for >= 2 seeds of each (seeds so far): TARC-4 c=0.005 warm-up 5M, 30M steps vs PPO-20Hz (10M) (2/1)." in md
    assert "Per-seed spread" not in md  # PPO-20Hz has one seed at 10M
    # with a second seed of PPO-20Hz the longer runs' spreads stand side by side, as the paper's appendix gives them
    extra = _record("PPO-20Hz_s0_10M", "PPO-20Hz", "long", 0, 19.0, 400)
    extra["config"].update(variant="fixed", cost=0.005, steps=10_000_000)
    (tmp_path / "go1_runs" / "PPO-20Hz_s0_10M.json").write_text(json.dumps(extra))
    study.aggregate(argparse.Namespace())
    assert ("- **Per-seed spread.** TARC-4 c=0.005 warm-up 5M, 30M steps 21.05-21.15, PPO-20Hz (10M) 20.00-20.10 (paper: "
            "29.7-30.6 and 21.5-31.7, at the paper's budget).") in (tmp_path / "go1_study.md").read_text()
    assert s["headline"] is None and "## Headline" not in md  # TARC-4 has 2 seeds at 30M: nothing decided to lead with
    # a third seed at 30M (and one at 40M, too few to lead): the longest budgets with 3 seeds a side head the note
    for name, n, seed in (("TARC-4_c0.005_w5M_30M_s2", 30, 2), ("TARC-4_c0.005_w5M_40M_s0", 40, 0)):
        extra = _record(name, f"TARC-4 c=0.005 warm-up 5M{', 30M steps' if n == 30 else ', 40M steps'}", "probe", seed,
                        20.05 + 0.1 * seed, 270)
        extra["config"].update(variant="tarc", cost=0.005, steps=n * 1_000_000)
        (tmp_path / "go1_runs" / f"{name}.json").write_text(json.dumps(extra))
    h = study.aggregate(argparse.Namespace())["headline"]
    assert (h["tarc"]["method"], h["tarc"]["seeds"]) == ("TARC-4 c=0.005 warm-up 5M, 30M steps", [0, 1, 2])
    assert [b["method"] for b in h["against"]] == ["PPO-50Hz"]  # PPO-20Hz has 2 seeds
    assert h["tarc"]["decisions"] == 6000 * 270 / 1000 and h["against"][0]["decisions"] == 6000
    c = h["against"][0]["unpenalized_reward_vs"]
    assert c["n"] == [3, 3] and abs(c["delta"] - (21.15 - 21.1)) < 1e-9
    md = (tmp_path / "go1_study.md").read_text()
    assert md.index("## Headline") < md.index("## Scenario means")
    assert "| TARC-4 c=0.005 warm-up 5M, 30M steps | 30,000,000 | 0, 1, 2 | 0.00M | 1 min | 21.15 [" in md
    assert ("- **TARC-4 c=0.005 warm-up 5M, 30M steps vs PPO-50Hz** (10M), unpenalised: delta +0.05 [" in md
            and "with 73% fewer queries (paper: equivalent, delta -0.45" in md and "made 27% of PPO-50Hz's decisions" in md)


def test_decisions_count_the_ppo_samples_along_a_history():
    curve = [{"env_steps": 1000, "queries_per_1000_steps": 1000, "episode_return": 1.0},
             {"env_steps": 3000, "queries_per_1000_steps": 250, "episode_return": 2.0},
             {"env_steps": 7000, "queries_per_1000_steps": 250, "episode_return": 3.0}]
    assert study.decisions(curve) == [1000.0, 1500.0, 2500.0]
    # the return after as many decisions: the mean over the iterations within +-10%, none beyond the history
    assert study.return_at_decisions(curve, 1400) == 2.0 and study.return_at_decisions(curve, 10_000) is None
    assert study.return_at_decisions(curve, 1250, width=0.25) == 1.5


def test_only_selects_groups_and_named_runs_in_the_order_given():
    runs = study.plan()
    picked = select_runs(runs, "PPO-50Hz_s1_10M,main", "go1_study")
    assert picked[0].name == "PPO-50Hz_s1_10M" and [r.group for r in picked[1:]] == ["main"] * 9
    assert [r.name for r in select_runs(runs, "TARC-4_K0.7_s0,PPO-50Hz_s2", "go1_study")] == ["TARC-4_K0.7_s0", "PPO-50Hz_s2"]
    assert select_runs(runs, None, "go1_study") == runs
    with pytest.raises(SystemExit, match="go1_study: --only 'mian' is neither a group"):
        select_runs(runs, "mian", "go1_study")


def test_the_push_test_joins_the_record_of_its_checkpoint(tmp_path, monkeypatch):
    """``push-test`` scores the checkpoint a record was made from and keeps the trace in the record."""
    import torch

    from robots.common.run import train
    from robots.go1 import SPEC, assets
    from robots.go1.config import Go1TrainConfig

    assets.ensure_model(verbose=False)
    torch.set_num_threads(1)
    monkeypatch.setattr(study, "RUNS", tmp_path / "go1_runs")
    work = tmp_path / "work"
    summary = train(SPEC, Go1TrainConfig(num_envs=4, steps=1, nthread=1), work / "TARC-4_s0", progress=False,
                    ppo_overrides=dict(policy_hidden=(16,), critic_hidden=(16,)))
    rec = {"name": "TARC-4_s0", "train": {"env_steps": summary["env_steps"]}}
    study.write_json(study.RUNS / "TARC-4_s0.json", rec)
    study.add_push_tests(["TARC-4_s0"], work)
    pt = json.loads((study.RUNS / "TARC-4_s0.json").read_text())["push_test"]
    assert "checkpoint" not in pt and pt["label"] == "TARC-4" and 0 < pt["episode_length"] <= 1000
    assert len(pt["trace"]["control_frequency_hz"]) == len(pt["trace"]["hold"]) == pt["episode_length"]
    assert set(pt["trace"]["control_frequency_hz"]) <= {50.0, 25.0, 16.6667, 12.5}
    study.write_json(study.RUNS / "TARC-4_s0.json", {**rec, "train": {"env_steps": 1}})
    with pytest.raises(SystemExit, match="is not the one"):
        study.add_push_tests(["TARC-4_s0"], work)
    with pytest.raises(SystemExit, match="'PPO-50Hz_s0' needs its record"):
        study.add_push_tests(["PPO-50Hz_s0"], work)


def test_status_counts_a_short_record_without_its_checkpoint_as_recorded(tmp_path, monkeypatch, capsys):
    # its own records (a main run trained to 2M, a longer run to its 10M), so the committed study growing run by
    # run does not change the answer
    runs = tmp_path / "go1_runs"
    runs.mkdir()
    for name, steps in (("PPO-50Hz_s0", 2_000_000), ("PPO-50Hz_s1_10M", 10_000_000)):
        (runs / f"{name}.json").write_text(json.dumps({"name": name, "config": {"steps": steps}}))
    monkeypatch.setattr(study, "RUNS", runs)
    study.main(["status", "--work", str(tmp_path / "work"), "--only", "PPO-50Hz_s0,PPO-50Hz_s1_10M", "--steps", "5000000"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["PPO-50Hz_s0", "main", "recorded", "at", "2,000,000", "of", "5,000,000", "env", "steps,",
                              "no", "checkpoint"]
    assert out[1].split()[:3] == ["PPO-50Hz_s1_10M", "long", "done"] and out[-1] == "1 done, 1 recorded"


def test_status_into_a_reader_that_stops_early_ends_quietly(tmp_path):
    # `status | head`: the pipe is closed before the child writes; no traceback, exit 0
    import subprocess
    import sys

    root = Path(study.__file__).resolve().parents[1]  # where `benchmarks` imports from
    child = subprocess.Popen([sys.executable, "-m", "benchmarks.go1_study", "status", "--work", str(tmp_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=root)
    child.stdout.close()
    err = child.stderr.read().decode()
    assert child.wait(timeout=120) == 0 and "Traceback" not in err and "BrokenPipe" not in err, err
