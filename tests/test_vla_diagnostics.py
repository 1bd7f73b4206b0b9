"""VLA study diagnostics: the never-succeeding value and the per-run read-out of a TensorBoard log
written here with the trainer's tags."""

from __future__ import annotations

import json

import pytest

from benchmarks import vla_diagnostics, vla_study


@pytest.mark.parametrize("reward, cost, length", [("step", 20.0, 20), ("step", 5.0, 7), ("query", 0.0, 20), ("query", 2.0, 32)])
def test_failure_value_is_the_infinite_sum_of_decision_rewards(reward, cost, length):
    gamma, total, disc = 0.999, 0.0, 1.0
    for _ in range(20_000):  # decisions; gamma^(20000 L) is negligible
        r = -sum(gamma**j for j in range(length)) - cost if reward == "step" else -1.0 - cost
        total += disc * r
        disc *= gamma**length
    assert vla_diagnostics.failure_value(gamma, length, cost, reward) == pytest.approx(total, rel=1e-6)


@pytest.mark.parametrize("length", [5, 20, 49])
def test_longer_holds_pay_only_below_the_break_even_value(length):
    gamma, cost = 0.999, 20.0
    assert vla_diagnostics.hold_gain(gamma, length, cost, -999.0) < 0 < vla_diagnostics.hold_gain(gamma, length, cost, -1001.0)
    assert vla_diagnostics.hold_gain(gamma, length, cost, -1000.0) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("reward, cost, length", [("step", 20.0, 20), ("step", 0.0, 7), ("query", 0.0, 20)])
def test_a_timed_out_episode_is_worth_the_never_succeeding_value_from_every_decision(reward, cost, length):
    fixed = vla_diagnostics.failure_value(0.999, length, cost, reward)
    assert vla_diagnostics.monte_carlo_value([(False, 20 * length, length)] * 3, 0.999, cost, reward) == pytest.approx(fixed)


def test_the_return_after_each_decision_of_a_success():
    g = 0.999
    # DSRL: three queries, the third succeeds (reward 0): G = -1 - g^20, -1, 0
    assert vla_diagnostics.monte_carlo_value([(True, 60, 20)], g, 0.0, "query") == pytest.approx((-2 - g**20) / 3)
    # eq. 3 without cost, success at step 50 with holds of 20: G_t = -(1 - g^(50 - t)) / (1 - g) at t = 0, 20, 40
    want = sum(-(1 - g ** (50 - t)) / (1 - g) for t in (0, 20, 40)) / 3
    assert vla_diagnostics.monte_carlo_value([(True, 50, 20)], g, 0.0, "step") == pytest.approx(want)
    # a success is worth more than a timeout, decision by decision, and the mean weights decisions
    fail = vla_diagnostics.monte_carlo_value([(False, 400, 20)], g, 0.0, "query")
    both = vla_diagnostics.monte_carlo_value([(True, 60, 20), (False, 400, 20)], g, 0.0, "query")
    assert both == pytest.approx((3 * (-2 - g**20) / 3 + 20 * fail) / 23) and fail < both


def test_ensemble_shifts_are_each_reductions_distance_below_the_mean():
    import torch

    qs = torch.tensor([[0.0, 1.0], [1.0, 1.0], [2.0, 4.0]])  # 3 members, 2 states
    sh = vla_diagnostics.ensemble_shifts(qs, lcb_k=2.0)
    # state 0: mean 1, pairs' mins 0, 0, 1; state 1: mean 2, pairs' mins 1, 1, 1
    assert sh["members"] == 3 and sh["pair"] == pytest.approx(((1 / 3 - 1) + (1 - 2)) / 2)
    assert sh["min"] == pytest.approx(((0 - 1) + (1 - 2)) / 2)
    std = (1.0 + float(torch.tensor([1.0, 1.0, 4.0]).std())) / 2
    assert sh["std"] == pytest.approx(std) and sh["lcb"] == pytest.approx(-2 * std)
    assert sh["min"] <= sh["pair"] <= 0 and vla_diagnostics.ensemble_shifts(torch.ones(10, 4))["min"] == 0


def _write_log(run_dir, episodes, q, alpha=None, entropy=None):
    """A trainer's TensorBoard log: one (success, mean chunk length) per training episode (100 steps if it
    succeeded, else the 400-step cap) and the SAC scalars every 25 env steps."""
    from torch.utils.tensorboard import SummaryWriter

    w = SummaryWriter(str(run_dir / "tensorboard"))
    for i, (succ, L) in enumerate(episodes):
        w.add_scalar("train/success", succ, 100 * (i + 1))
        w.add_scalar("train/chunk_length_mean", L, 100 * (i + 1))
        w.add_scalar("train/episode_length", 100 if succ else 400, 100 * (i + 1))
    for step, v in enumerate(q, start=1):
        w.add_scalar("sac/q", v, 25 * step)
        if alpha is not None:
            w.add_scalar("sac/alpha", alpha, 25 * step)
            w.add_scalar("sac/entropy", entropy, 25 * step)
    w.close()


def test_diagnostics_read_the_trainers_log(tmp_path, monkeypatch):
    monkeypatch.setattr(vla_diagnostics, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(vla_diagnostics, "RUNS", tmp_path / "runs")
    work = tmp_path / "work"
    rec = {"name": "TARC-c20_s0", "method": "TARC c=20", "seed": 0,
           "config": {"dsrl": False, "policy": {"fixed_length": None}, "sac": {"gamma": 0.999}}, "train": {"final_cost": 20.0}}
    vla_study.write_json(tmp_path / "runs" / "TARC-c20_s0.json", rec)
    vla_study.write_json(tmp_path / "runs" / "DSRL-QF20_s0.json", {**rec, "name": "DSRL-QF20_s0"})  # no log: skipped
    _write_log(work / "TARC-c20_s0", [(0, 30), (1, 28), (0, 20), (0, 10), (1, 10), (0, 10), (0, 10)],
               [-10.0 * step for step in range(1, 31)], alpha=0.5, entropy=-3.0)
    out = vla_diagnostics.diagnose(work)
    r, = out["runs"]
    assert r["train_episodes"] == 7 and r["train_successes"] == 2
    assert r["train_chunk_length_first_episodes"] == pytest.approx(19.6)
    assert r["train_chunk_length_last_episodes"] == pytest.approx(12.0)  # the last 5 episodes
    assert r["q_final"] == pytest.approx(-10.0 * (11 + 30) / 2)  # mean of the last 20 logged points
    fixed = vla_diagnostics.failure_value(0.999, 12.0, 20.0, "step")
    assert r["failure_value"] == pytest.approx(fixed) and r["q_fraction"] == pytest.approx(r["q_final"] / fixed)
    episodes = [(bool(succ), 100 if succ else 400, L) for succ, L in [(0, 30), (1, 28), (0, 20), (0, 10), (1, 10), (0, 10), (0, 10)]]
    assert r["q_monte_carlo"] == pytest.approx(vla_diagnostics.monte_carlo_value(episodes, 0.999, 20.0, "step"))
    assert r["alpha_final"] == 0.5 and r["entropy_final"] == -3.0
    assert r["q_break_even"] == pytest.approx(-1000.0)  # TARC's per-step reward at gamma = 0.999
    assert r["hold_gain_final"] == pytest.approx(vla_diagnostics.hold_gain(0.999, 12, 20.0, r["q_final"]))
    assert r["hold_gain_final"] < 0  # Q = -205 is above the break-even: the critic favours shorter holds
    assert list(out["methods"]) == ["TARC c=20"] and out["methods"]["TARC c=20"]["train_successes"]["seeds"] == [2]
    saved = json.loads((tmp_path / "results" / "vla_diagnostics.json").read_text())
    assert saved["runs"][0]["train_successes"] == 2 and "curves" not in saved["runs"][0]
    assert (tmp_path / "results" / "vla_diagnostics.png").stat().st_size > 0
    md = (tmp_path / "results" / "vla_diagnostics.md").read_text()
    assert f"| TARC-c20_s0 | 0 | 7 | 2 | {r['q_final']:.3g} | {r['q_monte_carlo']:.3g} |" in md
    gap = (r["q_final"] - r["q_monte_carlo"]) / abs(fixed)
    assert ("overestimation" in md) == (gap > 0.25) and "temperature fell" not in md  # no initial temperature logged
    assert r["critic_spread"] is None and "critics agree" not in md  # no checkpoint: the members were not read


def test_the_break_even_and_the_hold_gain_are_in_the_critics_units(tmp_path, monkeypatch):
    """In success units (s = 1 - gamma for TARC's per-step reward) the break-even is -1, failing forever, and
    the hold gain is the env-unit formula at Q / s, scaled back by s."""
    monkeypatch.setattr(vla_diagnostics, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(vla_diagnostics, "RUNS", tmp_path / "runs")
    rec = {"name": "TARC-c20_s0", "method": "TARC c=20", "seed": 0, "train": {"final_cost": 20.0},
           "config": {"dsrl": False, "reward_units": "success", "policy": {"fixed_length": None}, "sac": {"gamma": 0.999}}}
    vla_study.write_json(tmp_path / "runs" / "TARC-c20_s0.json", rec)
    _write_log(tmp_path / "work" / "TARC-c20_s0", [(0, 30)] * 5, [-0.6] * 30)
    r, = vla_diagnostics.diagnose(tmp_path / "work")["runs"]
    s = 1 - 0.999
    assert r["q_break_even"] == pytest.approx(-1.0)
    assert r["hold_gain_final"] == pytest.approx(s * vla_diagnostics.hold_gain(0.999, 30, 20.0, -0.6 / s))
    assert r["hold_gain_final"] == pytest.approx(s * 0.999**30 * (-1 + 0.6))  # above -1: one more held step costs


def test_the_note_says_when_the_critics_members_share_the_overestimation(tmp_path, monkeypatch):
    monkeypatch.setattr(vla_diagnostics, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(vla_diagnostics, "RUNS", tmp_path / "runs")
    rec = {"name": "DSRL-QF20_s0", "method": "DSRL QF=20", "seed": 0, "train": {"final_cost": 0.0},
           "config": {"dsrl": True, "reward_units": "success", "policy": {"fixed_length": 20}, "sac": {"gamma": 0.999}}}
    vla_study.write_json(tmp_path / "runs" / "DSRL-QF20_s0.json", rec)
    _write_log(tmp_path / "work" / "DSRL-QF20_s0", [(0, 20)] * 4, [-0.3] * 30)  # Q 0.7 above never succeeding (-1)
    spread = {"states": 8, "members": 10, "std": 0.2, "pair": -0.1, "lcb": -0.2, "min": -0.3}
    monkeypatch.setattr(vla_diagnostics, "critic_spread", lambda final: spread)
    md_of = lambda: (vla_diagnostics.diagnose(tmp_path / "work"), (tmp_path / "results" / "vla_diagnostics.md").read_text())[1]
    assert "overestimation" in md_of() and "critics agree" not in md_of()  # a min 0.3 below: pessimism could act
    spread.update(std=0.004, pair=-0.002, lcb=-0.004, min=-0.01)
    md = md_of()
    assert "Its 10 critics agree" in md and "their min is 0.01 below their mean" in md


def test_without_logs_it_says_where_to_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(vla_diagnostics, "RUNS", tmp_path / "runs")
    with pytest.raises(SystemExit) as exc:
        vla_diagnostics.main(["--work", str(tmp_path / "nowhere")])
    assert exc.value.code == 2 and "--work folder" in capsys.readouterr().err
    (tmp_path / "work").mkdir()
    with pytest.raises(SystemExit, match="has a TensorBoard log under"):
        vla_diagnostics.main(["--work", str(tmp_path / "work")])


def test_a_targeted_probe_run_is_diagnosed_and_drawn(tmp_path, monkeypatch):
    monkeypatch.setattr(vla_diagnostics, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(vla_diagnostics, "RUNS", tmp_path / "runs")
    method, name = vla_study.PROBES[0][0], vla_study.PROBES[0][1] + "_s0"
    rec = {"name": name, "method": method, "seed": 0,
           "config": {"dsrl": True, "policy": {"fixed_length": 20}, "sac": {"gamma": 0.999}}, "train": {"final_cost": 0.0}}
    vla_study.write_json(tmp_path / "runs" / f"{name}.json", rec)
    _write_log(tmp_path / "work" / name, [(0, 20), (1, 20), (0, 20)], [-1.0 * step for step in range(1, 6)])
    out = vla_diagnostics.diagnose(tmp_path / "work")
    assert list(out["methods"]) == [method] and out["runs"][0]["train_successes"] == 1
    assert (tmp_path / "results" / "vla_diagnostics.png").stat().st_size > 0


def test_a_run_whose_log_is_gone_keeps_its_last_diagnosed_row(tmp_path, monkeypatch):
    import shutil

    monkeypatch.setattr(vla_diagnostics, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(vla_diagnostics, "RUNS", tmp_path / "runs")
    work = tmp_path / "work"
    for name, successes in (("DSRL-QF20_s0", [0, 1, 1]), ("DSRL-QF20_s1", [0, 0, 1])):
        rec = {"name": name, "method": "DSRL QF=20", "seed": int(name[-1]), "train": {"final_cost": 0.0},
               "config": {"dsrl": True, "policy": {"fixed_length": 20}, "sac": {"gamma": 0.999}}}
        vla_study.write_json(tmp_path / "runs" / f"{name}.json", rec)
        _write_log(work / name, [(succ, 20) for succ in successes], [-1.0 * step for step in range(1, 6)],
                   alpha=0.5, entropy=-3.0)
    first = vla_diagnostics.diagnose(work)
    shutil.rmtree(work / "DSRL-QF20_s0")  # its work folder is gone (another machine, a cleaned cache)
    out = vla_diagnostics.diagnose(work)
    kept, fresh = out["runs"]
    assert kept == {**first["runs"][0], "log_here": False} and kept["train_successes"] == 2
    assert "log_here" not in fresh and fresh["train_successes"] == 1
    assert out["methods"]["DSRL QF=20"]["train_successes"]["seeds"] == [2, 1]
    md = (tmp_path / "results" / "vla_diagnostics.md").read_text()
    assert "| DSRL-QF20_s0 (as last diagnosed: its log is not here) | 0 | 3 | 2 |" in md
    assert "| DSRL-QF20_s1 | 0 | 3 | 1 |" in md
    # and it stays kept on the next run (the row written with its mark is read back)
    assert vla_diagnostics.diagnose(work)["runs"][0] == kept
