"""``benchmarks.rccar_ppo_diagnostics``: PPO's signals per method, from records or TensorBoard logs written here."""

import json

import pytest
from torch.utils.tensorboard import SummaryWriter

import benchmarks.rccar_ppo_diagnostics as diag
import benchmarks.rccar_study as rccar_study


def _curve(n, clip, hold, ret0=10.0):
    return [{"env_steps": 1000 * (i + 1), "clip_fraction": clip(i), "approx_kl": clip(i) / 5, "entropy": 1.0 - 0.1 * i,
             "action_std": 0.5, "mean_hold": hold(i), "episode_return": ret0 + i} for i in range(n)]


def _log(folder, curve, name):
    w = SummaryWriter(str(folder), filename_suffix=name)
    for c in curve:
        for k in diag.SIGNALS:
            w.add_scalar(f"train/{k}", c[k], c["env_steps"])
    w.close()


def test_phase_means_split_each_run_by_its_own_steps():
    curve = _curve(8, lambda i: 0.3 if i < 2 else 0.05, lambda i: 2.5 + 0.5 * min(i, 3))
    ph = diag.phase_means(curve)
    assert ph["first quarter"]["clip_fraction"] == pytest.approx(0.3)  # steps 1000-2000 of 8000 (< 2000 is i = 0)
    assert ph["second quarter"]["mean_hold"] == pytest.approx((3.0 + 3.5) / 2)  # steps 2000, 3000
    assert ph["second half"]["episode_return"] == pytest.approx(sum(10.0 + i for i in range(3, 8)) / 5)


def test_history_reads_the_record_first_then_the_log_where_a_resume_rewrote_steps(tmp_path):
    curve = _curve(4, lambda i: 0.1, lambda i: 4.0)
    rec = {"name": "TARC-4_s9", "train": {"env_steps": 3000, "curve": curve}}
    assert diag.history(rec, tmp_path) == (curve, "record")
    old = {"name": "TARC-4_s9", "train": {"env_steps": 3000, "curve": [{"env_steps": c["env_steps"]} for c in curve]}}
    folder = tmp_path / diag.STUDY.work_subdir / "TARC-4_s9"
    assert diag.history(old, tmp_path) == (None, "log")
    _log(folder, _curve(4, lambda i: 0.2, lambda i: 2.0), ".a")  # the first leg, to 4000 steps
    _log(folder, _curve(4, lambda i: 0.9, lambda i: 3.0)[2:], ".b")  # resumed at 3000: its later values win
    got, source = diag.history(old, tmp_path)
    assert source == "log" and [c["env_steps"] for c in got] == [1000, 2000, 3000]  # not past the record's steps
    assert [c["clip_fraction"] for c in got] == pytest.approx([0.2, 0.2, 0.9])


def test_cli_writes_the_table_per_method_and_refuses_an_unknown_method(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(rccar_study, "RESULTS", tmp_path)
    runs = tmp_path / "rccar_paper_runs"
    runs.mkdir()
    for m, clip, hold, seeds in (("TARC-4", lambda i: 0.3 if i < 2 else 0.05, lambda i: 2.5 + 0.5 * min(i, 3), (0, 1)),
                                 ("TARC-4 pinned", lambda i: 0.1, lambda i: 4.0, (0,)),
                                 ("PPO-7.5Hz", lambda i: 0.1, lambda i: 4.0, (0,))):
        for s in seeds:
            rec = {"name": f"{m}_s{s}", "method": m, "group": "ablation" if "pinned" in m else "main", "seed": s,
                   "train": {"env_steps": 8000, "curve": _curve(8, clip, hold)}}
            (runs / f"{rec['name']}.json").write_text(json.dumps(rec))
    diag.main(["--work", str(tmp_path / "work")])
    md = (tmp_path / "rccar_paper_ppo_diagnostics.md").read_text()
    assert "| TARC-4 | 0 (record), 1 (record) | first quarter | 0.3 | 0.06 |" in md
    assert "**First quarter.** Clip fraction PPO-7.5Hz 0.100, TARC-4 0.300, TARC-4 pinned 0.100;" in md
    d = json.loads((tmp_path / "rccar_paper_ppo_diagnostics.json").read_text())
    assert d["methods"]["TARC-4"]["seeds"] == [0, 1] and len(d["curves"]["TARC-4"]) == 2
    assert (tmp_path / "rccar_paper_ppo_diagnostics.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        diag.main(["--methods", "TARC-4,TARC-7"])
    assert "--methods: unknown 'TARC-7'; the study has PPO-7.5Hz, TARC-4, TARC-4 pinned" in capsys.readouterr().err
