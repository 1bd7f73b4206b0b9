"""The RC-car study's plan and aggregation: the paper study's order and parts, and the small study's
committed tables rebuilt unchanged from its committed run records."""

import argparse
import shutil
from pathlib import Path

import pytest

import benchmarks.rccar_study as study_mod
from benchmarks.rccar_study import STUDIES, plan
from benchmarks.study import select_runs

COMMITTED = Path(study_mod.__file__).resolve().parent / "results"


def test_paper_plan_runs_seed_zero_of_every_part_first():
    runs = plan(STUDIES["paper"])
    names = [r.name for r in runs]
    # 8 methods x 5 seeds, K x 5 seeds, c sweep, probes, the seven ablations x 5 seeds, a probe's seeds 1-4
    assert len(names) == len(set(names)) == 8 * 5 + 4 * 5 + 4 + 11 + 7 * 5 + 4
    first = runs[:19]
    assert {r.seed for r in first} == {0} and {r.group for r in first} == {"main", "budget", "cost", "probe"}
    probes = {r.name: r.cfg for r in runs if r.group == "probe"}
    assert probes["TARC-5_c0_s0"]["cost"] == 0.0 and probes["TARC-10_K0.15_s0"]["budget"] == 0.15
    for lr, name in ((0.2, "lr0.2"), (0.5, "lr0.5"), (1.0, "lr1")):  # K = 0.15 at 4x, 10x and 20x the dual step
        assert probes[f"TARC-10_K0.15_{name}_s0"] == dict(variant="tarc", max_hold=10, budget=0.15, dual_lr=lr, seed=0)
    assert probes["TARC-10_K0.25_s0"] == dict(variant="tarc", max_hold=10, budget=0.25, seed=0)  # one it can meet
    # ... and which, as the TARC-5 sweep, runs over the main seeds: its seeds 1-4 last in the plan
    assert [r.name for r in runs[-4:]] == [f"TARC-10_K0.25_s{s}" for s in (1, 2, 3, 4)]
    assert all(r.group == "probe" and r.cfg == {**probes["TARC-10_K0.25_s0"], "seed": r.seed} for r in runs[-4:])
    # the sweep starts lambda at the default 0; the probes repeat it from lambda = 0.1 (the earlier default)
    assert {r.cfg["budget"] for r in runs if r.group == "budget"} == {0.3, 0.4, 0.6, 0.7}
    assert not any("lambda0" in r.cfg or "cost" in r.cfg for r in runs if r.group == "budget")
    assert probes["TARC-5_K0.3_l0.1_s0"] == dict(variant="tarc", max_hold=5, budget=0.3, lambda0=0.1, seed=0)
    # the authors' TARC-4 / TARC-10 hold at most 3 / 9 steps: our TARC-3 / TARC-9 are in the plan
    assert {"TARC-3_s0", "TARC-9_s0"} <= set(names)
    assert {r.cfg["max_hold"] for r in runs if r.method in ("TARC-3", "TARC-9")} == {3, 9}
    assert STUDIES["paper"].steps == 75_000_000 and STUDIES["paper"].envs == 2048
    ablation = [r for r in runs if r.group == "ablation"]
    assert runs[-39:-4] == ablation and [r.seed for r in ablation] == [s for s in range(5) for _ in range(7)]
    assert ablation[0].cfg == dict(variant="tarc", max_hold=4, pin_hold=True, seed=0)
    assert ablation[1].name == "TARC-4-init4_s0" and ablation[1].cfg == dict(variant="tarc", max_hold=4, init_hold=4,
                                                                               seed=0)
    assert ablation[2].name == "TARC-4-ownhold_s0" and ablation[2].cfg == dict(variant="tarc", max_hold=4,
                                                                                 separate_hold_net=True, seed=0)
    # TARC-5 and TARC-10 with their own hold networks: the same option at the other ranges; TARC-3, TARC-9: the authors'
    assert [(r.name, r.cfg["max_hold"]) for r in ablation[3:7]] == [
        ("TARC-5-ownhold_s0", 5), ("TARC-10-ownhold_s0", 10), ("TARC-3-ownhold_s0", 3), ("TARC-9-ownhold_s0", 9)]
    assert all(r.cfg["separate_hold_net"] for r in ablation[2:7])
    matched = {a.method: a.fixed for a in study_mod.ABLATIONS}
    assert matched["TARC-3, own hold network"] == "PPO-10Hz" and matched["TARC-9, own hold network"] == "PPO-7.5Hz"
    cpu = [r.name for r in plan(STUDIES["cpu"])]
    assert "TARC-3_s0" not in cpu and len(cpu) == 6 * 5 + 4 + 4


def test_small_study_aggregate_reproduces_the_committed_table(tmp_path, monkeypatch):
    shutil.copytree(COMMITTED / "rccar_runs", tmp_path / "rccar_runs")
    monkeypatch.setattr(study_mod, "RESULTS", tmp_path)
    summary = study_mod.aggregate(argparse.Namespace(study="cpu", work=str(tmp_path / "work"), eval_episodes=100))
    assert (tmp_path / "rccar_study.md").read_text() == (COMMITTED / "rccar_study.md").read_text()
    assert summary["runs"] == len(list((COMMITTED / "rccar_runs").glob("*.json")))
    for name in ("rccar_learning_curves.png", "rccar_budget.png", "rccar_budget_traces.png", "rccar_summary.json"):
        assert (tmp_path / name).stat().st_size > 0


def test_paper_study_aggregate_reproduces_the_committed_note(tmp_path, monkeypatch):
    shutil.copytree(COMMITTED / "rccar_paper_runs", tmp_path / "rccar_paper_runs")
    monkeypatch.setattr(study_mod, "RESULTS", tmp_path)
    study_mod.aggregate(argparse.Namespace(study="paper", work=str(tmp_path / "work"), eval_episodes=100))
    md = (tmp_path / "rccar_paper_study.md").read_text()
    assert md == (COMMITTED / "rccar_paper_study.md").read_text()
    # the sweep from lambda = 0 tracks K = 0.3 within 5%; the probes from lambda = 0.1 are read against their K
    assert "| 0.3 | 5 | 0.312 | 4.1% (within 5%) |" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("- **Started from lambda = 0.1**"))
    assert "K = 0.3: 0.252 (15.9% from K)" in line


def test_only_takes_run_names_in_the_order_given_and_rejects_unknown_ones():
    runs = plan(STUDIES["paper"])
    picked = select_runs(runs, "PPO-30Hz_s1,TARC-4_s1", "rccar_study")
    assert [r.name for r in picked] == ["PPO-30Hz_s1", "TARC-4_s1"]
    assert {r.group for r in select_runs(runs, "budget", "rccar_study")} == {"budget"}
    with pytest.raises(SystemExit, match="rccar_study: --only 'TARC-4_s9' is neither a group"):
        select_runs(runs, "TARC-4_s9", "rccar_study")


def test_status_lists_the_chosen_runs_against_the_records(tmp_path, monkeypatch, capsys):
    # its own records folder, so the committed study growing run by run does not change the answer
    (tmp_path / "rccar_paper_runs").mkdir()
    shutil.copy(COMMITTED / "rccar_paper_runs" / "TARC-4_s0.json", tmp_path / "rccar_paper_runs")
    monkeypatch.setattr(study_mod, "RESULTS", tmp_path)
    study_mod.main(["status", "--study", "paper", "--work", str(tmp_path / "work"), "--only", "TARC-4_s0,PPO-30Hz_s4"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["TARC-4_s0", "main", "done"] and out[1].split() == ["PPO-30Hz_s4", "main", "not", "started"]
    assert out[-1] == "1 done, 1 not started"


def _record(method: str, group: str, seed: int, train_starts: float, eval_starts: float, hz: float) -> dict:
    ev = lambda u: {"unpenalized_reward": u, "control_frequency_hz": hz, "throttle_travel": 9.0}  # noqa: E731
    # training query rate per iteration: the free TARC-4 of seed s samples shorter holds until iteration 3 + s
    q = [400.0 if method == "TARC-4" and i < 2 + seed else 250.0 for i in range(10)]
    curve = [{"env_steps": 1_000_000 * (i + 1), "queries_per_1000_steps": v} for i, v in enumerate(q)]
    return {"name": f"{method}_s{seed}", "method": method, "group": group, "seed": seed,
            "eval": ev(eval_starts), "eval_train_starts": ev(train_starts), "train": {"curve": curve}}


@pytest.mark.parametrize("pinned, reading", [
    ((139.5, 140.2, 141.1, 138.8), "scores like PPO-7.5Hz and differs from TARC-4: choosing the hold"),
    ((121.5, 122.6, 120.3, 123.1), "scores like TARC-4 and differs from PPO-7.5Hz: the rest of the formulation"),
    ((130.5, 131.0, 130.1, 131.4), "lies between TARC-4 and PPO-7.5Hz: it recovers part of the difference"),
    ((145.5, 146.0, 145.1, 146.4), "scores above both PPO-7.5Hz and TARC-4: choosing the hold (its exploration and "
                                   "entropy) is what costs the reward, and with the change the TARC-i does better than PPO-7.5Hz"),
    ((110.5, 111.0, 110.1, 111.4), "scores below both PPO-7.5Hz and TARC-4: the change itself costs reward"),
])
def test_pinned_hold_ablation_is_read_against_the_free_tarc_and_the_fixed_rate(pinned, reading):
    recs = ([_record("TARC-4", "main", s, v, 85.0, 7.5) for s, v in enumerate((120.0, 121.0, 122.0, 123.0))]
            + [_record("PPO-7.5Hz", "main", s, v, 85.0, 7.5) for s, v in enumerate((139.0, 140.0, 141.0, 142.0))]
            + [_record("TARC-4 pinned", "ablation", s, v, 85.0, 7.5) for s, v in enumerate(pinned)]
            + [_record("PPO-30Hz", "main", 0, 150.0, 100.0, 30.0)])
    (a,) = study_mod._ablations(recs, STUDIES["paper"])  # the started-at-4 ablation has no records: left out
    st = a["sets"]["eval_train_starts"]
    assert st["table"]["TARC-4 pinned"]["unpenalized_reward"]["seeds"] == list(pinned)
    assert set(st["comparisons"]) == {"TARC-4 pinned vs PPO-7.5Hz", "TARC-4 pinned vs TARC-4"}
    assert reading in study_mod._ablation_reading(a, "eval_train_starts")
    assert [x["iteration"] for x in a["free_settles"]] == [3, 4, 5, 6]
    assert "from PPO iteration 3-6 of 10 (3.0M-6.0M env steps, 4 seeds) on" in study_mod._settle_line(a)[0]
    # on the evaluation starts every run scores the same: no difference from either
    assert "undecided" in study_mod._ablation_reading(a, "eval")
    # no ablation records: no section (the committed notes stay as they are)
    assert study_mod._ablations(recs[:8], STUDIES["paper"]) == []


def test_pinned_hold_ablation_gets_its_section_in_the_paper_note(tmp_path, monkeypatch):
    import json

    shutil.copytree(COMMITTED / "rccar_paper_runs", tmp_path / "rccar_paper_runs")
    for rec in (tmp_path / "rccar_paper_runs").glob("TARC-4-pinned_s*.json"):  # the measured ones, replaced below
        rec.unlink()
    for src in sorted((tmp_path / "rccar_paper_runs").glob("PPO-7.5Hz_s*.json"))[:2]:  # records generated from them
        rec = json.loads(src.read_text())
        rec.update(name=f"TARC-4-pinned_s{rec['seed']}", method="TARC-4 pinned", group="ablation")
        rec["config"].update(variant="tarc", max_hold=4, pin_hold=True)
        (tmp_path / "rccar_paper_runs" / f"{rec['name']}.json").write_text(json.dumps(rec))
    monkeypatch.setattr(study_mod, "RESULTS", tmp_path)
    summary = study_mod.aggregate(argparse.Namespace(study="paper", work=str(tmp_path / "work"), eval_episodes=100))
    md = (tmp_path / "rccar_paper_study.md").read_text()
    assert "## Ablation: TARC-4 pinned, against TARC-4 and PPO-7.5Hz" in md
    a = next(x for x in summary["ablations"] if x["method"] == "TARC-4 pinned")
    pinned = a["sets"]["eval_train_starts"]["table"]["TARC-4 pinned"]["unpenalized_reward"]["seeds"]
    assert len(pinned) == 2 and f"| training starts | TARC-4 pinned | 2 | {sum(pinned) / 2:.2f} [" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("- **training starts**"))
    assert "TARC-4 pinned vs PPO-7.5Hz +" in line and "TARC-4 pinned vs TARC-4 +" in line and "Reading: it " in line


def test_the_started_at_hold_4_ablation_reads_its_own_transient():
    recs = ([_record("TARC-4", "main", s, v, 85.0, 7.5) for s, v in enumerate((120.0, 121.0, 122.0, 123.0))]
            + [_record("PPO-7.5Hz", "main", s, v, 85.0, 7.5) for s, v in enumerate((139.0, 140.0, 141.0, 142.0))]
            + [_record("TARC-4 from hold 4", "ablation", s, v, 85.0, 7.5)
               for s, v in enumerate((139.5, 140.2, 141.1, 138.8))])
    (a,) = study_mod._ablations(recs, STUDIES["paper"])
    assert a["method"] == "TARC-4 from hold 4" and a["config"]["init_hold"] == 4
    assert "the early transient of the hold" in study_mod._ablation_reading(a, "eval_train_starts")
    # its own holds are at 4 from the first iteration (the generated curve), the free TARC-4's from 3-6
    line = study_mod._settle_line(a)[0]
    assert "from PPO iteration 3-6 of 10" in line and "; TARC-4 from hold 4's from PPO iteration 1-1 of 10" in line
    one = {**a, "settles": a["settles"][:1]}  # one seed: its iteration, no range
    assert "; TARC-4 from hold 4's from PPO iteration 1 of 10 (1.0M env steps, 1 seed) on." in study_mod._settle_line(one)[0]


def test_own_hold_network_ablations_are_tested_for_the_papers_parity_claims():
    recs = ([_record("TARC-5", "main", s, v, 85.0, 6.0) for s, v in enumerate((120.0, 121.0, 122.0, 123.0))]
            + [_record("PPO-7.5Hz", "main", s, v, 85.0, 7.5) for s, v in enumerate((139.0, 140.0, 141.0, 142.0))]
            + [_record("PPO-30Hz", "main", s, v, 100.0, 30.0) for s, v in enumerate((144.0, 145.0, 146.0, 145.5))]
            + [_record("TARC-5, own hold network", "ablation", s, v, 85.0, 6.0)
               for s, v in enumerate((144.5, 145.2, 145.9, 145.1))])
    (a,) = study_mod._ablations(recs, STUDIES["paper"])
    assert a["also"] == ["PPO-30Hz"] and a["free"] == "TARC-5" and a["fixed"] == "PPO-7.5Hz"
    st = a["sets"]["eval_train_starts"]
    assert set(st["comparisons"]) == {f"TARC-5, own hold network vs {b}" for b in ("PPO-7.5Hz", "TARC-5", "PPO-30Hz")}
    assert st["table"]["PPO-30Hz"]["unpenalized_reward"]["seeds"] == [144.0, 145.0, 146.0, 145.5]
    parity = study_mod._parity(a, st)
    tost = st["comparisons"]["TARC-5, own hold network vs PPO-30Hz"]["tost_p"]
    fixed = st["comparisons"]["TARC-5, own hold network vs PPO-7.5Hz"]["tost_p"]
    assert tost < 0.05 and fixed < 0.05 and parity == (
        f" Parity: against PPO-7.5Hz, equivalent within 5% (TOST p = {fixed:.3f}); against PPO-30Hz, equivalent "
        f"within 5% (TOST p = {tost:.3f}); throttle travel 1.00 of PPO-30Hz's (paper, hardware: 0.79).")
    # 4 against 4 seeds can reach p < 0.05 (1 / 70); 2 against 4 and 2 against 3 cannot, so the reading waits
    assert "too few seeds" not in study_mod._ablation_reading(a, "eval_train_starts")
    few = study_mod._ablations([r for r in recs if not (r["group"] == "ablation" and r["seed"] >= 2)
                                and not (r["method"] == "TARC-5" and r["seed"] == 3)], STUDIES["paper"])[0]
    assert study_mod._ablation_reading(few, "eval_train_starts") == (
        "too few seeds for a test at 5% against PPO-7.5Hz (2 against 4 seeds: p >= 0.07) and TARC-5 (2 against 3 "
        "seeds: p >= 0.10): undecided")
    # the ablations without further baselines say nothing about parity
    assert study_mod._parity({**a, "also": []}, st) == ""


@pytest.mark.parametrize("free, fixed, pinned, reading", [
    # a wide free TARC-4: the change is above the fixed rate and not shown apart from the free one
    ((100.0, 150.0, 110.0, 160.0), (139.0, 140.0, 141.0, 142.0), (149.0, 150.0, 151.0, 152.0),
     "it scores above PPO-7.5Hz and, at these seeds, not differently from TARC-4"),
    # a wide fixed rate: the change is below the free TARC-4 and not shown apart from the fixed rate
    ((150.0, 151.0, 152.0, 153.0), (100.0, 160.0, 110.0, 170.0), (140.0, 141.0, 142.0, 143.0),
     "it scores below TARC-4 and, at these seeds, not differently from PPO-7.5Hz"),
])
def test_ablation_reading_follows_the_sign_where_one_test_finds_no_difference(free, fixed, pinned, reading):
    recs = ([_record("TARC-4", "main", s, v, 85.0, 7.5) for s, v in enumerate(free)]
            + [_record("PPO-7.5Hz", "main", s, v, 85.0, 7.5) for s, v in enumerate(fixed)]
            + [_record("TARC-4 pinned", "ablation", s, v, 85.0, 7.5) for s, v in enumerate(pinned)]
            + [_record("PPO-30Hz", "main", 0, 150.0, 100.0, 30.0)])
    (a,) = study_mod._ablations(recs, STUDIES["paper"])
    assert study_mod._ablation_reading(a, "eval_train_starts") == reading


def test_a_budget_run_records_its_sampled_evaluation_and_an_older_record_gets_it_from_its_checkpoint(tmp_path,
                                                                                                       monkeypatch):
    """``eval_sampled`` (holds and actions drawn as in training: the ratio dual ascent holds at K) is written
    for runs with a budget only, and added to a record made before it existed from the run's checkpoint."""
    import json

    monkeypatch.setattr(study_mod, "RESULTS", tmp_path)
    study = STUDIES["paper"]
    runs = [study_mod.Run(f"{name}_s0", name, "probe", 0, dict(variant="tarc", max_hold=4, compile=False, seed=0, **kw))
            for name, kw in (("K", dict(budget=0.3)), ("c", dict(cost=0.1)))]
    recs = [study_mod.run_one(r, steps=1, envs=4, work=tmp_path / "work", eval_episodes=4, plot=False, study=study)
            for r in runs]
    sampled, free = recs
    assert "eval_sampled" not in free and sampled["eval"]["deterministic"] and not sampled["eval_sampled"]["deterministic"]
    assert sampled["eval_sampled"]["starts"] == "train" and 0 < sampled["eval_sampled"]["discounted_query_ratio"] <= 1
    stored = json.loads((study.runs / "K_s0.json").read_text())
    del stored["eval_sampled"]
    study_mod._fill_extra_evals([stored], tmp_path / "work", 4, study)  # reproducible: seeded like the first
    assert json.loads((study.runs / "K_s0.json").read_text())["eval_sampled"] == sampled["eval_sampled"]


def test_a_repeated_probe_is_tested_against_its_matched_rate_ppo30_and_its_tarc_at_the_default_cost():
    recs = [_record(m, "main", s, v + s, 0.0, 7.5) for m, v in (("PPO-7.5Hz", 137.0), ("PPO-30Hz", 143.0),
                                                                ("TARC-10", 103.0), ("TARC-5", 126.0)) for s in range(5)]
    probe = [{**_record("TARC-10 K=0.25", "probe", s, 134.0 + s, 0.0, 7.0), "name": f"TARC-10_K0.25_s{s}",
              "config": {"max_hold": 10, "budget": 0.25}} for s in range(5)]
    other = {**_record("TARC-10 K=0.15", "probe", 0, 90.0, 0.0, 4.0), "name": "TARC-10_K0.15_s0"}  # not repeated
    c = study_mod._probe_comparisons(recs + probe + [other])
    assert list(c) == ["TARC-10 K=0.25 vs PPO-7.5Hz", "TARC-10 K=0.25 vs PPO-30Hz", "TARC-10 K=0.25 vs TARC-10 (c = 0.1)"]
    assert [round(v["delta"], 6) for v in c.values()] == [-3.0, -9.0, 31.0]
    assert all(v["n"] == [5, 5] and v["mean"] == 136.0 and v["control_frequency_hz"] == 7.0 for v in c.values())
    assert c["TARC-10 K=0.25 vs PPO-30Hz"]["permutation_p"] == pytest.approx(2 / 252)  # every seed below: exact p
