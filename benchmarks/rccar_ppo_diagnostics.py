"""Why a TARC-i trails the fixed rate it settles at: PPO's own signals along training, per method.

    python -m benchmarks.rccar_ppo_diagnostics [--work ~/.cache/tarc/rccar_study] [--methods A,B,...]  # default: all

The RC car's TARC-4 ends holding every action 4 steps, as PPO-7.5Hz and TARC-4 with its hold pinned do,
yet scores below both (the paper study's ablation). The three differ only while the hold is still being
chosen: PPO's clipped ratio is the joint one of action and hold, so a hold distribution that moves fast
(the query cost pays for every decision before the task reward does) uses up clip range the action then
lacks. This reads, for each run of the paper-budget study, the per-iteration clip fraction, approximate
KL, entropy, action std, mean hold and training return, from the run's record where its curve keeps them
(runs trained since ``metrics.json`` does) or else from the TensorBoard log in the study's work folder,
and reports per method the mean over its seeds in the first quarter of training, the second, and the
second half.

Writes ``results/rccar_paper_ppo_diagnostics.json``, ``.md`` and ``.png`` (clip fraction, mean hold and
training return against env steps). The work folder is not committed, so runs without the signals in
their record count only where their logs are still on disk; the table says which seeds it has.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.rccar_study import STUDIES, load_records
from benchmarks.study import pyplot, save_figure, write_json

SIGNALS = ("clip_fraction", "approx_kl", "entropy", "action_std", "mean_hold", "episode_return")
PHASES = (("first quarter", 0.0, 0.25), ("second quarter", 0.25, 0.5), ("second half", 0.5, 1.0001))
PLOTTED = ("TARC-4", "TARC-4 pinned", "TARC-4 from hold 4", "PPO-7.5Hz")
"""TARC-4, its two ablations and its fixed rate, drawn per seed in the plot (the table has every method asked for)."""
STUDY = STUDIES["paper"]


def from_events(folder: Path, last_step: int) -> list[dict[str, float]] | None:
    """The per-iteration :data:`SIGNALS` of a run from its TensorBoard events (a resumed run's later file
    wins where steps repeat), to ``last_step`` env steps; None without events or without the signals."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    by_step: dict[int, dict[str, float]] = {}
    for f in sorted(folder.glob("events.out.tfevents.*")):
        ea = EventAccumulator(str(f), size_guidance={"scalars": 0})
        ea.Reload()
        tags = set(ea.Tags()["scalars"])
        if not all(f"train/{k}" in tags for k in SIGNALS):
            continue
        for k in SIGNALS:
            for e in ea.Scalars(f"train/{k}"):
                if e.step <= last_step:
                    by_step.setdefault(e.step, {"env_steps": e.step})[k] = e.value
    rows = [by_step[s] for s in sorted(by_step) if len(by_step[s]) == len(SIGNALS) + 1]
    return rows or None


def history(rec: dict[str, Any], work: Path) -> tuple[list[dict[str, float]] | None, str]:
    """A run's per-iteration signals and where they came from (``record`` / ``log``)."""
    curve = rec["train"]["curve"]
    if all(k in curve[0] for k in SIGNALS):
        return curve, "record"
    return from_events(work / STUDY.work_subdir / rec["name"], rec["train"]["env_steps"]), "log"


def phase_means(curve: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Each signal's mean over the iterations of each of :data:`PHASES` (fractions of the run's steps)."""
    end = curve[-1]["env_steps"]
    out = {}
    for name, lo, hi in PHASES:
        rows = [c for c in curve if lo * end <= c["env_steps"] < hi * end]
        out[name] = {k: float(np.mean([c[k] for c in rows])) if rows else float("nan") for k in SIGNALS}
    return out


def diagnose(recs: list[dict[str, Any]], methods: tuple[str, ...], work: Path) -> dict[str, Any]:
    """Per method of ``methods``: its seeds with the signals, their sources, phase means and curves."""
    out: dict[str, Any] = {"methods": {}, "curves": {}}
    for m in methods:
        found = []
        for r in sorted((r for r in recs if r["method"] == m and r["group"] in ("main", "ablation")),
                        key=lambda r: r["seed"]):
            curve, source = history(r, work)
            if curve:
                found.append((r["seed"], source, curve))
        if not found:
            continue
        phases = [phase_means(c) for _, _, c in found]
        out["methods"][m] = {"seeds": [s for s, _, _ in found], "sources": [src for _, src, _ in found],
                             "phases": {p: {k: float(np.mean([ph[p][k] for ph in phases])) for k in SIGNALS}
                                        for p, _, _ in PHASES}}
        out["curves"][m] = [{"seed": s, "env_steps": [c["env_steps"] for c in curve],
                             **{k: [round(c[k], 5) for c in curve] for k in ("clip_fraction", "mean_hold",
                                                                           "episode_return")}}
                            for s, _, curve in found]
    return out


def write_note(d: dict[str, Any], path: Path) -> None:
    cols = ("clip fraction", "approx. KL", "entropy", "action std", "mean hold", "training return")
    lines = ["# RC car (paper budget): PPO's own signals along training", "",
             "Generated by `python -m benchmarks.rccar_ppo_diagnostics` from the paper study's records and, for runs "
             "whose record predates the signals, their TensorBoard logs in the study's work folder. Mean over the "
             "seeds listed, per phase of training (fractions of each run's env steps).", "",
             "| method | seeds (source) | phase | " + " | ".join(cols) + " |", "|---|---|---|" + "---|" * len(cols)]
    for m, v in d["methods"].items():
        seeds = ", ".join(f"{s} ({src})" for s, src in zip(v["seeds"], v["sources"]))
        for i, (p, _, _) in enumerate(PHASES):
            ph = v["phases"][p]
            lines.append(f"| {m if i == 0 else ''} | {seeds if i == 0 else ''} | {p} | "
                         + " | ".join(f"{ph[k]:.3g}" for k in SIGNALS) + " |")
    ms = list(d["methods"])
    if len(ms) >= 2:
        first = {m: d["methods"][m]["phases"][PHASES[0][0]] for m in ms}
        lines += ["", f"**First quarter.** Clip fraction {', '.join(f'{m} {first[m]['clip_fraction']:.3f}' for m in ms)}; "
                  f"approximate KL {', '.join(f'{m} {first[m]['approx_kl']:.4f}' for m in ms)}; training return "
                  f"{', '.join(f'{m} {first[m]['episode_return']:.1f}' for m in ms)}; mean hold "
                  f"{', '.join(f'{m} {first[m]['mean_hold']:.2f}' for m in ms)}. PPO clips the joint ratio of action "
                  "and hold, so a run whose hold distribution is still moving has a larger share of its samples "
                  "clipped at the same step size."]
    lines += ["", "Plot: `rccar_paper_ppo_diagnostics.png`.", ""]
    path.write_text("\n".join(lines))


def plot(d: dict[str, Any], path: Path) -> None:
    plt = pyplot()
    keys = (("clip_fraction", "PPO clip fraction"), ("mean_hold", "mean hold (steps)"),
            ("episode_return", "training episode return"))
    fig, axes = plt.subplots(1, len(keys), figsize=(15, 4))
    for i, (m, runs) in enumerate((m, r) for m, r in d["curves"].items() if m in PLOTTED):
        for j, r in enumerate(runs):
            for ax, (k, _) in zip(axes, keys):
                ax.plot(r["env_steps"], r[k], color=f"C{i}", lw=1, alpha=0.8, label=m if j == 0 else None)
    save_figure(fig, "RC car, paper budget: PPO's signals per seed", path,
                *((ax, "env steps", label) for ax, (_, label) in zip(axes, keys)))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rccar_ppo_diagnostics", description=__doc__.split("\n\n")[0])
    p.add_argument("--work", default="~/.cache/tarc/rccar_study", help="the RC study's work folder (its --work)")
    p.add_argument("--methods", default=None, help="comma list of the study's method names (default: the main "
                   "comparison's and the ablation's)")
    args = p.parse_args(argv)
    methods = (tuple(m for m in args.methods.split(",") if m) if args.methods else
               tuple(m for m, _ in STUDY.methods) + tuple(a.method for a in STUDY.ablations))
    recs = load_records(STUDY)
    known = {r["method"] for r in recs}
    bad = [m for m in methods if m not in known] if args.methods else []
    if bad:
        p.error(f"--methods: unknown {', '.join(map(repr, bad))}; the study has {', '.join(sorted(known))}")
    d = diagnose(recs, methods, Path(args.work).expanduser())
    if not d["methods"]:
        raise SystemExit(f"rccar_ppo_diagnostics: no run of {', '.join(methods)} has the signals in its record or a "
                         f"log under {Path(args.work).expanduser() / STUDY.work_subdir}")
    out = STUDY.runs.parent
    write_json(out / "rccar_paper_ppo_diagnostics.json", d)
    write_note(d, out / "rccar_paper_ppo_diagnostics.md")
    plot(d, out / "rccar_paper_ppo_diagnostics.png")
    print((out / "rccar_paper_ppo_diagnostics.md").read_text())


if __name__ == "__main__":
    main()
