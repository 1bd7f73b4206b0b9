"""How the VLA study's base policy was made: demonstrations -> behaviour cloning -> chosen snapshot.

    python -m benchmarks.vla_base --demos DEMOS --pretrain BASE_RUN --chosen BASE_RUN/snapshots/004000

Reads what the commands wrote (``DEMOS/demos_summary.json`` from ``tarc-vla demos``,
``BASE_RUN/pretrain_log.json`` from ``tarc-vla pretrain --keep-snapshots``, every
``base_eval.json`` from ``tarc-vla base-eval``) and writes ``benchmarks/results/vla_base.json``
(no local paths) and ``vla_base.png``: the flow-matching loss over training, the success of each
evaluated snapshot with i.i.d. noise, the chosen one under each noise it was evaluated with, and its
success against the chunk length L (``tarc-vla base-eval --length L`` writes ``BASE/base_eval_<noise>[_std<S>]_L<L>.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path
from typing import Any

from benchmarks.study import write_json

RESULTS = Path(__file__).resolve().parent / "results"


def _eval_summary(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    e = json.loads(path.read_text())
    return {k: e[k] for k in ("success_rate", "success_rate_ci", "per_seed", "episodes_per_seed", "length", "noise")}


def collect(demos: Path, pretrain: Path, chosen: Path) -> dict[str, Any]:
    d = json.loads((demos / "demos_summary.json").read_text())
    log = json.loads((pretrain / "pretrain_log.json").read_text())
    snaps = []
    for s in sorted((pretrain / "snapshots").glob("*")) if (pretrain / "snapshots").is_dir() else []:
        ev = _eval_summary(s / "base_eval.json")
        if ev is not None:
            snaps.append({"step": int(s.name), **ev})
    hist = log["history"]
    return {
        "demos": {"episodes": d["episodes"], "frames": d["frames"], "seconds": d["seconds"],
                  "tasks": [{k: t.get(k) for k in ("suite", "task_id", "task", "attempted", "succeeded", "by_source",
                                                   "length_success", "recorded")} for t in d["tasks"]],
                  "official_init_states": d["config"].get("episodes"), "random_starts": d["config"].get("random_starts")},
        "pretrain": {"steps": log["steps"], "frames": log["frames"], "episodes": log["episodes"],
                     "parameters": log["parameters"], "size": log["size"], "dims": log["dims"],
                     "batch_size": log["config"]["batch_size"], "lr": log["config"]["lr"],
                     "loss_first": hist[0]["loss"] if hist else None, "loss_last": hist[-1]["loss"] if hist else None,
                     "steps_per_s_last": hist[-1]["steps_per_s"] if hist else None,
                     "loss_curve": [[h["step"], h["loss"]] for h in hist]},
        "snapshots": snaps,
        "chosen": {"snapshot": f"{chosen.parent.parent.name}/{chosen.parent.name}/{chosen.name}"
                   if chosen.parent.name == "snapshots" else chosen.name, "step": _step(chosen),
                   **(_eval_summary(chosen / "base_eval.json") or {}),
                   "zero_noise": _eval_summary(chosen / "base_eval_zero.json"),
                   "all_evaluations": [{"file": f.name, **_eval_summary(f)} for f in sorted(chosen.glob("base_eval*.json"))]},
    }


def _step(folder: Path) -> int | None:
    """The optimiser step a saved base was written at (``tarc-vla pretrain`` records it)."""
    meta = folder / "pretrained_model" / "tarc_tiny.json"
    return json.loads(meta.read_text()).get("pretrained", {}).get("step") if meta.is_file() else None


def noise_name(e: dict[str, Any]) -> str:
    """The noise one listed evaluation was run with: the ``--noise`` (and ``--noise-std``) in its file name as
    ``tarc-vla base-eval`` writes it (``base_eval.json`` is i.i.d., ``base_eval_<noise>[_std<S>].json``; a
    trailing ``_L<length>`` names its chunk length), else read from its description."""
    if "file" in e:
        stem = re.sub(r"_L\d+$", "", e["file"].removesuffix(".json").removeprefix("base_eval").lstrip("_"))
        name = stem.replace("_std", ", std ") or "iid"
    else:
        name = "zero" if e["noise"].startswith("all-zero") else "iid"
    return "i.i.d." if name == "iid" else name


def evaluation_label(e: dict[str, Any]) -> str:
    """E.g. ``zero noise, L = 27 (1 seed)``: what an evaluation of the base measured."""
    n = len(e["per_seed"])
    return f"{noise_name(e)} noise, L = {e['length']} ({n} seed{'s' if n > 1 else ''})"


def chosen_points(chosen: dict[str, Any]) -> list[tuple[str, float]]:
    """The chosen base's success under every noise and chunk length it was evaluated with (one
    ``base_eval*.json`` each), as (legend label, success) pairs for the plot."""
    return [(f"chosen, {evaluation_label(e)}: {e['success_rate']:.2f}", e["success_rate"])
            for e in chosen.get("all_evaluations", [])]


def by_length(chosen: dict[str, Any]) -> dict[str, list[tuple[int, float]]]:
    """The chosen base's success against the chunk length L it ran open loop, per noise (sorted by L)."""
    out: dict[str, list[tuple[int, float]]] = {}
    for e in chosen.get("all_evaluations", []):
        out.setdefault(noise_name(e), []).append((e["length"], e["success_rate"]))
    return {k: sorted(v) for k, v in out.items()}


def plot(rec: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tarc_vla.base.base_eval import BaseEvalConfig

    qf = BaseEvalConfig().length  # base-eval's default L (DSRL's QF): the snapshots' and the middle panel's

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 4))
    curve = rec["pretrain"]["loss_curve"]
    a.plot([c[0] for c in curve], [c[1] for c in curve], lw=1)
    a.set_yscale("log")
    a.set_xlabel("optimiser step")
    a.set_ylabel("flow-matching loss (train batch)")
    a.set_title(f"behaviour cloning: {rec['pretrain']['parameters'] / 1e6:.2f}M-param lerobot PI0, "
                f"{rec['pretrain']['episodes']} demos")
    a.grid(alpha=0.3)
    s = rec["snapshots"]
    if s:
        def half(x: dict, side: int) -> float:  # CI half-width (0 for a single seed, which has no CI)
            b = x["success_rate_ci"][side]
            return 0.0 if b is None or math.isnan(b) else abs(b - x["success_rate"])

        b.errorbar([x["step"] for x in s], [x["success_rate"] for x in s], fmt="o-", capsize=3,
                   yerr=[[half(x, 0) for x in s], [half(x, 1) for x in s]], label="snapshot (i.i.d. noise, L = 20)")
    ch, marks = rec["chosen"], iter("*xsD^v")
    at_qf = {"all_evaluations": [e for e in ch.get("all_evaluations", []) if e["length"] == qf]}
    for label, y in chosen_points(at_qf) if ch["step"] is not None else []:
        b.plot([ch["step"]], [y], next(marks, "o"), ms=10, label=label)
    for noise, pts in by_length(ch).items():
        c.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{noise} noise")
    c.set_ylim(-0.05, 1.05)
    c.set_xlabel("chunk length L (actions run open loop per pi0 call)")
    c.set_ylabel("success rate, task 57")
    c.set_title("chosen base by chunk length")
    c.grid(alpha=0.3)
    c.legend(fontsize=8)
    b.set_ylim(-0.05, 1.05)
    b.set_xlabel("optimiser step")
    b.set_ylabel("success rate, task 57")
    b.set_title(f"base success by snapshot and noise (L = {qf})")
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.vla_base", description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", required=True, help="dataset folder written by `tarc-vla demos`")
    p.add_argument("--pretrain", required=True, help="run folder written by `tarc-vla pretrain --keep-snapshots`")
    p.add_argument("--chosen", required=True, help="the base the study uses (a snapshot folder or the run folder)")
    args = p.parse_args(argv)
    demos, pre, chosen = (Path(x).expanduser() for x in (args.demos, args.pretrain, args.chosen))
    for flag, path, need in (("--demos", demos, "demos_summary.json"), ("--pretrain", pre, "pretrain_log.json")):
        if not (path / need).is_file():
            p.error(f"{flag} {path} has no {need}")
    if not chosen.is_dir():
        p.error(f"--chosen {chosen} is not a folder")
    rec = collect(demos, pre, chosen)
    write_json(RESULTS / "vla_base.json", rec)
    plot(rec, RESULTS / "vla_base.png")
    print(json.dumps({"demos": rec["demos"]["episodes"], "pretrain_steps": rec["pretrain"]["steps"],
                      "snapshots": [(s["step"], s["success_rate"]) for s in rec["snapshots"]], "chosen": rec["chosen"]}))


if __name__ == "__main__":
    main()
