"""The paper's VLA study (section 4, figure 5) on LIBERO task 57 with a pi0-class base trained here.

    python -m benchmarks.vla_study run --base BASE --workers 2     # resumable, built up run by run
    python -m benchmarks.vla_study status                           # done / under way (env steps, success) / not started
    python -m benchmarks.vla_study aggregate                        # table, tests, figure 5

``BASE`` is a lerobot pi0 folder: the public ``lerobot/pi0_libero_finetuned`` where the Hub is
reachable, here the small pi0 behaviour-cloned by ``tarc-vla pretrain`` (its success with i.i.d.
noise is read from ``BASE/base_eval.json``, written by ``tarc-vla base-eval``). Every run is one
``tarc_vla.training.trainer.Trainer`` (the code path of ``tarc-vla train``), the four methods differ only in
its mode:

* ``DSRL QF=20``: plain DSRL, fixed chunk length 20, reward -1 per query (the paper's baseline);
* ``DSRL QF=32``: the same at 32 (fewer queries by construction);
* ``TARC c=20``: adaptive L in [5, 50], semi-Markov reward with query cost c = 20 (eq. 3);
* ``TARC K=0.03``: adaptive L with a hard budget, lambda by dual ascent (eq. 4); K = 0.03 queries per
  env step is 1/32, QF=32's rate.

Each checkpoint is evaluated on the same 10 official init states (success, pi0 calls per episode,
chunk length mean/std/min/max overall and within episodes). ``run`` walks the plan (seed 0 of every
method first, then seed 1, ...), two runs at a time, one torch thread each; each finished run
writes ``benchmarks/results/vla_runs/<run>.json`` and runs with a JSON are skipped, so a killed
study resumes (an interrupted run continues from its newest checkpoint in ``--work``).
``benchmarks.vla_diagnostics`` reads the runs' training logs there (learning signal, critic, L).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.study import (compare, dispatch, equivalence_words, fmt, minutes_since, permutation_words, print_progress,
                              run_plan, seed_summary, write_json)

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "vla_runs"
DEFAULT_WORK = "~/.cache/tarc/vla_study"
DSRL_STEPS = 100_000  # DSRL's pi0/LIBERO training budget (env steps), the paper's setting
BASELINE = "DSRL QF=20"
METHODS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("DSRL QF=20", "DSRL-QF20", dict(dsrl=True, qf=20)),
    ("DSRL QF=32", "DSRL-QF32", dict(dsrl=True, qf=32)),
    ("TARC c=20", "TARC-c20", dict(cost=20.0)),
    ("TARC K=0.03", "TARC-K0.03", dict(budget=0.03)),
)
PROBES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("DSRL QF=20, critic mean", "DSRL-QF20-mean", dict(dsrl=True, qf=20, sac=dict(critic_reduction="mean"))),
    ("TARC c=20, own length network", "TARC-c20-ownlength", dict(cost=20.0, policy=dict(separate_length_net=True))),
)
"""Targeted seed-0 runs against the baseline's seed 0, reported apart from the tables: the critic's
pessimism. Every method's TD target takes the min of a random pair of its 10 critics (REDQ; the steering
SAC's default, chosen on these runs: the pair's first seed-0 run reached 0.40 sampled success at 40k env
steps where the mean's stayed at the base's 0.10; its rerun, the committed record, had 0.10 at 40k and 0.20
at 50k). ``mean`` is DSRL's average of the 10, whose Q ran far above the returns the policy got at 20
updates per decision and a sparse success (``benchmarks.vla_diagnostics``). There is no ``lcb`` (mean
minus one std) run: ``benchmarks.vla_diagnostics`` reads the trained members at the last replayed
decisions, and they agree far too closely (std about 0.005 in success units, against an overestimation
near 0.5) for any reduction of them to correct what they share. And the actor's shape: TARC with the
chunk-length head on its own network (``--separate-length-net``), which on the RC car lifted TARC-4 and
TARC-5 to their fixed rates' reward."""
PROBE_NOTE = ("Each against the baseline's seed 0 at the same checkpoints (same seed, same evaluation episodes); "
              "one seed each: a lead to follow with more seeds, not a result.")
PAPER = {"pi0_call_reduction_vs_qf20": 0.38, "success_qf20": "0.96-1.0 (appendix, three tasks)"}


@dataclass(frozen=True)
class Run:
    name: str     # file stem, e.g. "TARC-c20_s0"
    method: str   # table row, e.g. "TARC c=20"
    seed: int
    mode: dict[str, Any]
    probe: bool = False  # a targeted run (PROBES), not a row of the tables

    @property
    def group(self) -> str:
        return "probe" if self.probe else "main"


def plan(seeds: list[int]) -> list[Run]:
    """Seed 0 of every method, then seed 1, ...: a study cut short still compares every method; the
    probes (seed 0) last."""
    return ([Run(f"{stem}_s{s}", m, s, mode) for s in seeds for m, stem, mode in METHODS]
            + [Run(f"{stem}_s0", m, 0, mode, probe=True) for m, stem, mode in PROBES if 0 in seeds])


def _done(run: Run, steps: int) -> bool:
    """A run is done when its record exists, is not a partial one, and has at least ``steps`` env steps."""
    p = RUNS / f"{run.name}.json"
    if not p.exists():
        return False
    rec = json.loads(p.read_text())
    return not rec.get("partial") and rec["config"]["steps"] >= steps


# --- running ------------------------------------------------------------------------------------------

def train_config(run: Run, args, work: Path):
    """The run's nested TrainConfig: the study's settings, then the method's mode (``dsrl``, ``qf`` =
    the policy's fixed chunk length, ``cost`` / ``budget`` = the budget's c / K, ``sac`` / ``policy`` =
    SAC / policy settings over the study's)."""
    from tarc_core.settings import from_dict
    from tarc_vla.training.config import TrainConfig

    mode = dict(run.mode)
    policy = {"base": args.base, "encoder": args.encoder, "noise_shape": args.noise, "init_std": args.init_std,
              "device": "cpu"}
    if "qf" in mode:
        policy["fixed_length"] = mode.pop("qf")
    policy.update(mode.pop("policy", {}))
    budget = {key: mode.pop(name) for name, key in (("cost", "cost"), ("budget", "k")) if name in mode}
    sac = {"utd": args.utd, "batch_size": args.batch_size, "warmup": args.warmup, **mode.pop("sac", {})}
    return from_dict(TrainConfig, {
        "task": args.task, "steps": args.steps, "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
        "seed": run.seed, "out": str(work / run.name), **mode, "policy": policy, "budget": budget,
        "sac": sac})


def run_settings(config: dict[str, Any]) -> dict[str, Any]:
    """The settings the study's note reports, from a run record's ``config`` (the run's nested
    TrainConfig; the committed records written before the configs were nested hold them flat)."""
    policy = config.get("policy")
    if policy is None:
        return {k: config[k] for k in ("eval_every", "eval_episodes", "encoder", "noise", "l_min", "l_max", "sac")}
    return {"eval_every": config["eval_every"], "eval_episodes": config["eval_episodes"], "encoder": policy["encoder"],
            "noise": policy["noise_shape"], "l_min": policy["l_min"], "l_max": policy["l_max"], "sac": config["sac"]}


def _slim(ev: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's evaluation without machine paths and videos."""
    return {k: v for k, v in ev.items() if k not in ("checkpoint", "videos")}


def base_info(base: str) -> dict[str, Any]:
    """What identifies the base in a run record: its folder name, training step and measured success."""
    path = Path(base).expanduser()
    name = path.name if path.is_dir() else base
    if path.is_dir() and path.parent.name == "snapshots":  # a `tarc-vla pretrain --keep-snapshots` snapshot
        name = f"{path.parent.parent.name}/snapshots/{path.name}"
    info: dict[str, Any] = {"name": name}
    meta = next((m for m in (path / "pretrained_model" / "tarc_tiny.json", path / "tarc_tiny.json") if m.is_file()), None)
    if meta is not None:  # written by `tarc-vla pretrain`: size and optimiser step (not the dataset's local path)
        pre = json.loads(meta.read_text()).get("pretrained", {})
        info.update({k: pre[k] for k in ("size", "step") if k in pre})
    ev = path / "base_eval.json"
    if ev.is_file():
        e = json.loads(ev.read_text())
        info.update({"success_rate_iid_noise": e["success_rate"], "success_rate_ci": e["success_rate_ci"],
                     "per_seed": e["per_seed"], "length": e["length"], "episodes_per_seed": e["episodes_per_seed"]})
    zero = path / "base_eval_zero.json"  # `tarc-vla base-eval --noise zero`: where an untrained actor starts
    if zero.is_file():
        info["success_rate_zero_noise"] = json.loads(zero.read_text())["success_rate"]
    # every `tarc-vla base-eval --noise NAME` of the base: a checkpoint's sampled evaluation is compared with
    # the base under its `base_noise` (tanh-tiled / tanh-full), its deterministic one with the zero noise
    # (keyed like the files: ``tanh-tiled``, ``tanh-tiled_std0.5``, ...; see :func:`base_noise_key`)
    info["success_rate_by_noise"] = {
        f.stem.removeprefix("base_eval").removeprefix("_") or "iid": json.loads(f.read_text())["success_rate"]
        for f in sorted(path.glob("base_eval*.json"))} if path.is_dir() else {}
    return info


def run_one(run: Run, args, work: Path) -> dict[str, Any]:
    """Train (or resume) one run; write ``RUNS/<name>.json`` with every checkpoint's evaluation."""
    from tarc_core.settings import to_dict
    from tarc_vla.training.checkpoint import latest_checkpoint
    from tarc_vla.training.trainer import Trainer

    cfg = train_config(run, args, work)
    trainer = Trainer(cfg, resume=latest_checkpoint(Path(cfg.out)) is not None, progress=False)
    base = base_info(args.base)  # read once for the partial records, again for the final one

    def record(history: list[dict], partial: bool) -> dict[str, Any]:
        rec = {
            "name": run.name, "method": run.method, "seed": run.seed, "config": {**to_dict(trainer.cfg), "out": None},
            "base": base if partial else base_info(args.base),  # a base-eval written while the run trained counts
            "train": {"env_steps": trainer.env_steps, "decisions": trainer.decisions, "episodes": trainer.episodes,
                      "final_cost": trainer.cost, "wall_time_s": trainer.wall_time_s},  # summed over resumed sessions
            "checkpoints": [_slim(h) for h in history],
            ("updated_utc" if partial else "finished_utc"): time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **({"partial": True} if partial else {}),
        }
        rec["config"]["policy"]["base"] = rec["base"]["name"]
        write_json(RUNS / f"{run.name}.json", rec)
        return rec

    try:  # a partial record after every checkpoint: a run cut short still shows its evaluations
        history = trainer.train(on_checkpoint=lambda h: record(h, partial=True))
    finally:
        trainer.close()
    return record(history, partial=False)


def selected(args) -> list[Run]:
    """The plan's runs for ``--seeds``, those of the ``--only`` stems where given."""
    only = set(args.only.split(",")) if args.only else None
    return [r for r in plan(args.seeds) if not only or r.name.rsplit("_s", 1)[0] in only]


def under_way(run: Run, work: Path) -> dict[str, Any] | None:
    """``status`` of a run folder in ``work``: env steps of its newest checkpoint and that checkpoint's
    sampled / mode success, or, before its first checkpoint, how long ago it started (None: no folder)."""
    from lerobot.utils.constants import TRAINING_STATE_DIR

    from tarc_vla.training.checkpoint import TRAIN_CONFIG, TRAINER_STATE, latest_checkpoint

    folder = work / run.name
    ckpt = latest_checkpoint(folder)
    if ckpt is None:
        started = folder / TRAIN_CONFIG  # the trainer writes it as it starts
        return None if not started.is_file() else {
            "env_steps": 0, "minutes_since_checkpoint": None,
            "detail": f"started {minutes_since(started):.0f} min ago, no checkpoint yet"}
    state = json.loads((ckpt / TRAINING_STATE_DIR / TRAINER_STATE).read_text())
    ev = ckpt / "eval_info.json"
    if ev.is_file():
        e = json.loads(ev.read_text())
        detail = (f"success sampled {e['success_rate']:.2f} / mode {e['deterministic_eval']['success_rate']:.2f}, "
                  f"pi0 calls / episode {e['pi0_calls_per_episode']:.1f}")
    else:
        detail = "checkpoint not yet evaluated"
    return {"env_steps": int(state["env_steps"]), "detail": detail,
            "minutes_since_checkpoint": minutes_since(ckpt)}


def run_all(args) -> None:
    """Every run of the plan not yet done, ``--workers`` at a time on Ray (``--address``: a running cluster)."""
    work = Path(args.work).expanduser()
    runs = selected(args)

    def describe(rec: dict[str, Any]) -> str:
        last = rec["checkpoints"][-1]
        return (f"success {last['success_rate']:.2f}, pi0 calls/episode {last['pi0_calls_per_episode']:.1f}, "
                f"L {last['chunk_length']['mean']:.1f}")

    run_plan(runs, lambda r: run_one(r, args, work), lambda r: _done(r, args.steps), describe,
             workers=args.workers, address=args.address)


# --- aggregation --------------------------------------------------------------------------------------

def _load(partial: bool = False) -> list[dict[str, Any]]:
    """The finished runs' records (``partial=True``: the records of runs still in progress)."""
    recs = [json.loads(p.read_text()) for p in sorted(RUNS.glob("*.json"))]
    return [r for r in recs if bool(r.get("partial")) == partial]


def progress_lines(partials: list[dict[str, Any]]) -> list[str]:
    """The note's section on runs still in progress: every evaluated checkpoint, sampled and mode."""
    if not partials:
        return []
    out = ["## Runs in progress", "", "Their partial records, left out of every table and test until the run ends. "
           "The base's success under the same noise as each evaluation (`tarc-vla base-eval`, at a fixed-L run's L, else "
           "at L = 20) where measured; "
           "mean chunk length L of the sampled and the mode evaluation.", "",
           "| run | env steps | success, sampled | base, same noise | success, mode | base, zero noise | "
           "pi0 calls / episode (sampled) | L, sampled / mode |", "|---|---|---|---|---|---|---|---|"]
    for r in partials:
        def base(ev: dict[str, Any]) -> str:
            v = base_same_noise(r, ev)
            return "-" if v is None else f"{v:.2f}"

        out += [f"| {r['method']}, seed {r['seed']} | {c['env_steps']:,} | {c['success_rate']:.2f} | {base(c)} | "
                f"{fmt(c.get('deterministic_eval', {}).get('success_rate', math.nan))} | {base(c.get('deterministic_eval', {}))} | "
                f"{c['pi0_calls_per_episode']:.1f} | {c['chunk_length']['mean']:.1f} / "
                f"{fmt(c.get('deterministic_eval', {}).get('chunk_length', {}).get('mean', math.nan), 1)} |"
                for c in r["checkpoints"]]
    refs = base_references([r["base"] for r in partials])
    if refs:  # an adaptive L runs the base at other lengths than the baselines' 20: its success there
        out += ["", "The unsteered base at each chunk length it was measured at: " +
                "; ".join(f"{label.removeprefix('base, ')}: {value:.2f}" for label, value, _ in refs) + "."]
    return out + [""]


def probe_lines(probes: list[dict[str, Any]], baseline: dict[str, Any] | None) -> list[str]:
    """The note's section on the finished targeted runs (PROBES): every checkpoint, sampled and mode, with
    the sampled policy's pi0 calls per episode and mean chunk length, beside the baseline's seed-0 run
    (finished or in progress) at the same checkpoint."""
    if not probes:
        return []
    ref = {c["env_steps"] // 1000: c for c in (baseline or {}).get("checkpoints", [])}

    def cells(c: dict[str, Any] | None) -> str:  # success sampled | mode | pi0 calls per episode (sampled)
        if c is None:
            return "- | - | -"
        return (f"{c['success_rate']:.2f} | {fmt(c.get('deterministic_eval', {}).get('success_rate', math.nan))} | "
                f"{c['pi0_calls_per_episode']:.1f}")

    changed = {m: ", ".join(f"{k} = {v}" for part in ("sac", "policy") for k, v in mode.get(part, {}).items())
               for m, _, mode in PROBES}
    out = ["## Targeted runs (seed 0)", "", PROBE_NOTE, "",
           f"| run | setting | env steps | success, sampled | success, mode | pi0 calls / episode | mean L | "
           f"{BASELINE} seed 0: sampled | mode | pi0 calls / episode |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in probes:
        out += [f"| {r['method']} | {changed.get(r['method'], '')} | {c['env_steps']:,} | {cells(c)} | "
                f"{c['chunk_length']['mean']:.1f} | {cells(ref.get(c['env_steps'] // 1000))} |" for c in r["checkpoints"]]
    return out + [""]


def episode_metrics(ev: dict[str, Any]) -> dict[str, float]:
    """One checkpoint's numbers: success, pi0 calls per episode, queries per 100 env steps, chunk length
    over all decisions, its spread within episodes (mean of the per-episode std and range), and L at each
    episode's first decision against its later ones (where in the episode the long chunks go)."""
    import numpy as np

    eps = ev["per_episode"]
    within_std = [float(np.std(e["chunk_lengths"])) for e in eps if e["chunk_lengths"]]
    within_range = [float(np.ptp(e["chunk_lengths"])) for e in eps if e["chunk_lengths"]]
    first = [e["chunk_lengths"][0] for e in eps if e["chunk_lengths"]]
    later = [length for e in eps for length in e["chunk_lengths"][1:]]
    steps = sum(e["env_steps"] for e in eps)
    return {"success_rate": ev["success_rate"], "pi0_calls_per_episode": ev["pi0_calls_per_episode"],
            "queries_per_100_steps": 100.0 * sum(e["pi0_calls"] for e in eps) / max(steps, 1),
            "chunk_length_mean": ev["chunk_length"]["mean"], "chunk_length_std": ev["chunk_length"]["std"],
            "chunk_length_min": ev["chunk_length"]["min"], "chunk_length_max": ev["chunk_length"]["max"],
            "chunk_length_within_episode_std": float(np.mean(within_std)) if within_std else 0.0,
            "chunk_length_within_episode_range": float(np.mean(within_range)) if within_range else 0.0,
            "chunk_length_first_decision": float(np.mean(first)) if first else math.nan,
            "chunk_length_later_decisions": float(np.mean(later)) if later else math.nan,
            "episode_length": ev["episode_length"]["mean"]}


def _run_metrics(rec: dict[str, Any]) -> dict[str, float]:
    """A run's final-checkpoint numbers (the paper's read-out) plus its success averaged over all
    checkpoints (less noisy with 10 rollouts each, and it sees a rise or a decline during training)."""
    import numpy as np

    last = rec["checkpoints"][-1]
    out = {**episode_metrics(last),
           "success_rate_all_checkpoints": float(np.mean([c["success_rate"] for c in rec["checkpoints"]]))}
    if "deterministic_eval" in last:  # a run evaluated both ways: the mode, and the base under each one's noise
        out["success_rate_mode"] = last["deterministic_eval"]["success_rate"]
        for key, ev in (("base_same_noise", last), ("base_same_noise_mode", last["deterministic_eval"])):
            value = base_same_noise(rec, ev)
            if value is not None:
                out[key] = value
    return out


def base_noise_key(noise: str | None, init_std: float, length: int | None = None) -> str | None:
    """The ``base_eval_<key>.json`` that holds the base under an evaluation's noise, at the actor's
    ``init_std`` and a fixed-L run's own L: the name ``tarc-vla base-eval`` gives it (``eval_key``)."""
    from tarc_vla.base.base_eval import eval_key

    return None if noise is None else eval_key(noise, init_std, length)


def base_same_noise(rec: dict[str, Any], ev: dict[str, Any]) -> float | None:
    """The base's success under the noise of evaluation ``ev`` of run ``rec``, at the run's fixed L (its own
    chunk length, e.g. QF=32's 32) or, for an adaptive L, at base-eval's default; None where not measured."""
    policy = rec["config"].get("policy", {})
    key = base_noise_key(ev.get("base_noise"), policy.get("init_std", 1.0), policy.get("fixed_length"))
    return rec["base"].get("success_rate_by_noise", {}).get(key)


CURVES = ("success_rate", "pi0_calls_per_episode", "chunk_length_mean")  # the metrics followed over training


def over_training(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One method's checkpoints in order: env steps (mean over seeds) and, for success, pi0 calls per
    episode and mean L, the mean, bootstrap CI and per-seed values (checkpoints all seeds have); the
    mode's success (``success_rate_mode``) where every seed's checkpoint was also evaluated that way."""
    import numpy as np

    rows = []
    for i in range(min(len(r["checkpoints"]) for r in runs)):
        cks = [r["checkpoints"][i] for r in runs]
        per = [episode_metrics(c) for c in cks]
        row: dict[str, Any] = {"env_steps": float(np.mean([c["env_steps"] for c in cks]))}
        for k in CURVES:
            row[k] = seed_summary([x[k] for x in per])
        if all("deterministic_eval" in c for c in cks):
            row["success_rate_mode"] = seed_summary([c["deterministic_eval"]["success_rate"] for c in cks])
        rows.append(row)
    return rows


METRICS = ("success_rate", "success_rate_all_checkpoints", "pi0_calls_per_episode", "queries_per_100_steps", "chunk_length_mean",
           "chunk_length_std", "chunk_length_min", "chunk_length_max", "chunk_length_within_episode_std",
           "chunk_length_within_episode_range", "chunk_length_first_decision", "chunk_length_later_decisions",
           "episode_length")
OPTIONAL_METRICS = ("success_rate_mode", "base_same_noise", "base_same_noise_mode")
"""In the table of a method when all its runs have them: the deterministic (mode) evaluation's success and
the base's success under the noise of the sampled / the mode evaluation (``tarc-vla base-eval --noise``)."""


def aggregate(args) -> dict[str, Any]:
    import numpy as np

    recs, partials = _load(), _load(partial=True)
    targeted = {m for m, _, _ in PROBES}
    probes, recs = [r for r in recs if r["method"] in targeted], [r for r in recs if r["method"] not in targeted]
    baseline = next((r for r in recs + partials if r["name"] == f"{dict((m, st) for m, st, _ in METHODS)[BASELINE]}_s0"),
                    None)
    if not recs and (partials or probes):  # only runs in progress (or probes): nothing to compare yet
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "vla_study.md").write_text("\n".join([NOTE_TITLE, "", NOTE_SOURCE, ""] + probe_lines(probes, baseline)
                                                        + progress_lines(partials)))
        print((RESULTS / "vla_study.md").read_text())
        return {"runs": 0, "in_progress": [r["name"] for r in partials]}
    if not recs:
        raise SystemExit(f"vla_study: no run results in {RUNS}; run `python -m benchmarks.vla_study run --base BASE` first")
    methods = [m for m, _, _ in METHODS if any(r["method"] == m for r in recs)]
    final = {m: [_run_metrics(r) for r in recs if r["method"] == m] for m in methods}
    table = {m: {k: seed_summary([x[k] for x in final[m]]) for k in METRICS
                 + tuple(o for o in OPTIONAL_METRICS if all(o in x for x in final[m]))} for m in methods}
    def versus(m: str, base: str, keys: tuple[str, ...]) -> dict[str, Any]:
        return {k: compare(table[m][k]["seeds"], table[base][k]["seeds"]) for k in keys}

    comparisons: dict[str, Any] = {}
    if BASELINE in table:
        b = table[BASELINE]
        calls, rate = b["pi0_calls_per_episode"]["mean"], b["queries_per_100_steps"]["mean"]
        for m in (m for m in methods if m != BASELINE):
            t = table[m]
            comparisons[f"{m} vs {BASELINE}"] = {
                **versus(m, BASELINE, ("success_rate", "success_rate_all_checkpoints", "pi0_calls_per_episode")),
                "pi0_call_reduction": 1.0 - t["pi0_calls_per_episode"]["mean"] / calls if calls > 0 else math.nan,
                "query_rate_reduction": 1.0 - t["queries_per_100_steps"]["mean"] / rate if rate > 0 else math.nan,
            }
    if "DSRL QF=32" in table:
        for m in (m for m in methods if m.startswith("TARC")):
            comparisons[f"{m} vs DSRL QF=32"] = versus(m, "DSRL QF=32", ("success_rate", "pi0_calls_per_episode"))
    ot = {m: over_training([r for r in recs if r["method"] == m]) for m in methods}
    by_checkpoint = {}  # every checkpoint index, so the read-out does not pick one
    if BASELINE in ot:
        for m in (m for m in methods if m.startswith("TARC")):
            by_checkpoint[f"{m} vs {BASELINE}"] = [
                {"env_steps": row["env_steps"],
                 "success_rate": compare(row["success_rate"]["seeds"], base["success_rate"]["seeds"]),
                 "pi0_call_reduction": 1.0 - row["pi0_calls_per_episode"]["mean"] / base["pi0_calls_per_episode"]["mean"]}
                for row, base in zip(ot[m], ot[BASELINE])]
    steps = sorted({r["config"]["steps"] for r in recs})
    wall = [r["train"]["wall_time_s"] for r in recs]
    bases = sorted({json.dumps(r["base"], sort_keys=True) for r in recs})
    summary = {
        "methods": methods, "table": table, "comparisons": comparisons, "runs": len(recs),
        "over_training": ot, "comparisons_by_checkpoint": by_checkpoint,
        "seeds": {m: sorted(r["seed"] for r in recs if r["method"] == m) for m in methods},
        "steps_per_run": steps, "dsrl_steps": DSRL_STEPS,
        "budget_note": (f"{', '.join(f'{s:,}' for s in steps)} env steps per run = {steps[0] / DSRL_STEPS:.0%} of DSRL's "
                        f"~{DSRL_STEPS:,}; training wall-clock {np.min(wall) / 60:.0f}-{np.max(wall) / 60:.0f} min per run "
                        f"on one CPU thread (two runs in parallel on the shared 2-core machine)"),
        "base": [json.loads(b) for b in bases],
        "settings": run_settings(recs[0]["config"]),
        "paper": PAPER,
        "base_references": base_references([json.loads(b) for b in bases]),
        "budgets": {m: mode["budget"] for m, _, mode in METHODS if "budget" in mode and m in methods},
        "final_lambda": {m: [r["train"]["final_cost"] for r in recs if r["method"] == m] for m in methods},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_json(RESULTS / "vla_summary.json", summary)
    _plot_figure5(methods, summary)
    _plot_chunk_lengths(recs)
    _write_note(summary, probe_lines(probes, baseline))
    print((RESULTS / "vla_study.md").read_text())
    return summary


def base_references(bases: list[dict[str, Any]]) -> list[tuple[str, float, int]]:
    """The unsteered base's success rates to draw as reference lines, (label, success, chunk length L):
    every evaluation listed in ``vla_base.json`` (each noise, each L) when it describes this base, else the
    runs' own record."""
    from benchmarks.vla_base import evaluation_label, noise_name

    prov = RESULTS / "vla_base.json"
    names = {b["name"] for b in bases}
    if prov.is_file():
        chosen = json.loads(prov.read_text())["chosen"]
        if chosen.get("snapshot") in names:
            return [(f"base, {evaluation_label(e)}", e["success_rate"], e["length"])
                    for e in sorted(chosen.get("all_evaluations", []), key=lambda e: (noise_name(e), e["length"]))]
    return [(f"base, i.i.d. noise, L = {b['length']}", b["success_rate_iid_noise"], b["length"]) for b in bases[:1]
            if "success_rate_iid_noise" in b]


FIXED_LENGTHS = tuple(mode["qf"] for _, _, mode in METHODS if "qf" in mode)  # the DSRL baselines' L: 20, 32


def _plot_figure5(methods: list[str], s: dict[str, Any]) -> None:
    """Paper figure 5: (a) success over training, (b) success against pi0 calls per episode; and (c)
    pi0 calls per episode over training, where the adaptive chunk length shows how it moves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(18, 6.4))
    colors = dict(zip([m for m, _, _ in METHODS], ("tab:blue", "tab:cyan", "tab:red", "tab:orange")))
    for m in methods:
        rows = s["over_training"][m]
        steps = [row["env_steps"] for row in rows]
        for ax, key in ((a, "success_rate"), (c, "pi0_calls_per_episode")):
            seeds = len(rows[0][key]["seeds"])
            ax.plot(steps, [row[key]["mean"] for row in rows], "-o", color=colors[m], label=f"{m} ({seeds} seeds)", ms=4)
            if seeds >= 2:
                ax.fill_between(steps, [row[key]["ci"][0] for row in rows], [row[key]["ci"][1] for row in rows],
                                color=colors[m], alpha=0.15)
        mode = [(x, row["success_rate_mode"]["mean"]) for x, row in zip(steps, rows) if "success_rate_mode" in row]
        if mode:
            a.plot(*zip(*mode), "--", color=colors[m], lw=1, alpha=0.8, label=f"{m}, mode")
        t = s["table"][m]
        b.scatter(t["pi0_calls_per_episode"]["seeds"], t["success_rate"]["seeds"], color=colors[m], alpha=0.35, s=18)
        xe = np.abs(np.array(t["pi0_calls_per_episode"]["ci"]) - t["pi0_calls_per_episode"]["mean"])[:, None]
        ye = np.abs(np.array(t["success_rate"]["ci"]) - t["success_rate"]["mean"])[:, None]
        b.errorbar(t["pi0_calls_per_episode"]["mean"], t["success_rate"]["mean"],
                   xerr=None if np.isnan(xe).any() else xe, yerr=None if np.isnan(ye).any() else ye,
                   fmt="o", color=colors[m], ms=8, capsize=3, label=m)
    styles = ("--", ":", "-.", (0, (1, 3)))
    for ax in (a, b):
        drawn = [r for r in s["base_references"] if r[2] in FIXED_LENGTHS]  # every L is listed in the note
        for (label, value, _), ls in zip(drawn, styles):
            ax.axhline(value, color="gray", ls=ls, lw=1, label=label)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("success rate (10 rollouts)")
        ax.grid(alpha=0.3)
    a.set_xlabel("env steps")
    a.set_title("(a) success over training\n(sampled; dashed: mode; mean, 95% bootstrap CI over seeds)")
    b.set_xlabel("pi0 calls per episode (final checkpoint)")
    b.set_title("(b) success vs base-policy queries")
    c.set_xlabel("env steps")
    c.set_ylabel("pi0 calls per episode (10 rollouts)")
    c.set_title("(c) base-policy queries over training")
    c.grid(alpha=0.3)
    for ax in (a, b, c):  # below the axes: the curves stay readable with four methods and the base lines
        ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    fig.suptitle(f"LIBERO libero_90 task 57, small pi0 base; {s['budget_note'].split(';')[0]}", fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / "vla_fig5.png", dpi=110)
    plt.close(fig)


def _plot_chunk_lengths(recs: list[dict[str, Any]]) -> None:
    """How L adapts within an episode: chunk length against the episode step at which it was chosen
    (final checkpoints of the TARC runs), and the distribution of L per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tarc = [r for r in recs if r["method"].startswith("TARC")]
    if not tarc:
        return
    methods = sorted({r["method"] for r in tarc})
    fig, axes = plt.subplots(1, len(methods) + 1, figsize=(5 * (len(methods) + 1), 4))
    for ax, m in zip(axes, methods):
        for r in (r for r in tarc if r["method"] == m):
            for e in r["checkpoints"][-1]["per_episode"]:
                t = np.concatenate([[0], np.cumsum(e["chunk_lengths"])[:-1]])
                ax.plot(t, e["chunk_lengths"], "-", color="tab:green" if e["success"] else "tab:gray", alpha=0.35, lw=1)
        ax.set_xlabel("episode step at the decision")
        ax.set_ylabel("chunk length L")
        ax.set_title(f"{m}: L within episodes (green: success)")
        ax.grid(alpha=0.3)
    ax = axes[-1]
    for m in methods:
        ls = [L for r in tarc if r["method"] == m for e in r["checkpoints"][-1]["per_episode"] for L in e["chunk_lengths"]]
        ax.hist(ls, bins=np.arange(4.5, 51.5, 1.0), alpha=0.5, label=m)
    ax.set_xlabel("chunk length L")
    ax.set_ylabel("decisions")
    ax.set_title("distribution of L (final checkpoints)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "vla_chunk_length.png", dpi=110)
    plt.close(fig)


def _cell(t: dict[str, Any], k: str, d: int = 2) -> str:
    """``mean [CI]``; the mean alone where there is no CI (one seed)."""
    lo, hi = t[k]["ci"]
    ci = "" if any(v is None or math.isnan(v) for v in (lo, hi)) else f" [{fmt(lo, d)}, {fmt(hi, d)}]"
    return f"{fmt(t[k]['mean'], d)}{ci}"


def _fewer(reduction: float) -> str:
    return f"{100 * reduction:.0f}% fewer" if reduction >= 0 else f"{-100 * reduction:.0f}% more"


def _reading(s: dict[str, Any]) -> list[str]:
    """The study's questions answered from the measured numbers."""
    lines = []
    for name, c in s["comparisons"].items():
        su = c["success_rate"]
        if "delta" not in su:
            lines.append(f"- **{name}**: fewer than 2 seeds on one side, no test yet.")
            continue
        diff = permutation_words(su["permutation_p"], *su["n"])
        lo, hi = su["delta_ci"]
        side = "above 0: not below the baseline" if lo > 0 else "below 0: below the baseline" if hi < 0 else "includes 0"
        red = ""
        if "pi0_call_reduction" in c:
            red = (f"; pi0 calls per episode: {_fewer(c['pi0_call_reduction'])} (queries per env step: "
                   f"{_fewer(c['query_rate_reduction'])}; paper, TARC vs QF=20: 38% fewer calls)")
        allc = c.get("success_rate_all_checkpoints", {})
        over = (f"; averaged over all checkpoints delta {allc['delta']:+.2f} (CI {allc['delta_ci'][0]:+.2f} to "
                f"{allc['delta_ci'][1]:+.2f}, permutation p = {allc['permutation_p']:.3f})" if "delta" in allc else "")
        lines.append(f"- **{name}**, final-checkpoint success: delta {su['delta']:+.2f} (bootstrap CI {lo:+.2f} "
                     f"to {hi:+.2f}, {side}), permutation p = {su['permutation_p']:.3f} ({diff}), TOST p = "
                     f"{su['tost_p']:.3f} (margin {su['tost_margin']:.3f}): {equivalence_words(su)}{over}{red}.")
    for m in s["methods"]:  # does the steering lift its base? (the baseline's goal: +0.2 under the same noise)
        t = s["table"][m]
        pairs = [(label, t[run]["mean"], t[base]["mean"]) for label, run, base in
                 (("sampled", "success_rate", "base_same_noise"), ("mode", "success_rate_mode", "base_same_noise_mode"))
                 if run in t and base in t]
        if pairs:
            lines.append(f"- **{m} against its unsteered base under the same noise**: " + "; ".join(
                f"{label} {run:.2f} against {base:.2f} ({run - base:+.2f})" for label, run, base in pairs) + ".")
    for m, k in s.get("budgets", {}).items():
        realised = s["table"][m]["queries_per_100_steps"]["mean"] / 100
        lines.append(f"- **{m}, the budget**: realised {realised:.4f} queries per env step at the final evaluation "
                     f"against K = {k:g} ({abs(realised / k - 1):.1%} {'under' if realised <= k else 'over'}; goal: "
                     "within 5%); lambda ended at "
                     f"{', '.join(f'{x:.1f}' for x in s['final_lambda'][m])} (from c = 20) per seed "
                     "(the dual ascent of eq. 4 raises the price while the ratio is above K).")
    for m in s["methods"]:
        if m.startswith("TARC"):
            t = s["table"][m]
            lines.append(f"- **{m}, L within episodes**: mean {t['chunk_length_mean']['mean']:.1f}, std within an episode "
                         f"{t['chunk_length_within_episode_std']['mean']:.1f}, range within an episode "
                         f"{t['chunk_length_within_episode_range']['mean']:.1f} (min {t['chunk_length_min']['mean']:.0f}, "
                         f"max {t['chunk_length_max']['mean']:.0f}); L at an episode's first decision "
                         f"{t['chunk_length_first_decision']['mean']:.1f}, at its later ones "
                         f"{t['chunk_length_later_decisions']['mean']:.1f} (see vla_chunk_length.png).")
    return lines


NOTE_TITLE = "# VLA study: TARC vs fixed-frequency DSRL on LIBERO task 57 (CPU, small pi0 base)"
NOTE_SOURCE = "Generated by `python -m benchmarks.vla_study aggregate` from `benchmarks/results/vla_runs/*.json`."


def _write_note(s: dict[str, Any], targeted: list[str] = ()) -> None:
    out = [NOTE_TITLE, "", NOTE_SOURCE, "", f"**Budget.** {s['budget_note']}.", ""]
    for b in s["base"]:
        if "success_rate_iid_noise" in b:
            zero = (f"; {b['success_rate_zero_noise']:.2f} with all-zero noise (deterministic; where an untrained "
                    "steering actor starts)" if b.get("success_rate_zero_noise") is not None else "")
            out.append(f"**Base.** `{b['name']}`: success {b['success_rate_iid_noise']:.2f} (CI {fmt(b['success_rate_ci'][0])}-"
                       f"{fmt(b['success_rate_ci'][1])}) with i.i.d. noise and L = {b['length']} "
                       f"({b['episodes_per_seed']} episodes x {len(b['per_seed'])} seeds){zero}.")
    if s["base_references"]:
        out += ["", "**Unsteered base (reference lines in the plots).** " +
                "; ".join(f"{label}: {value:.2f}" for label, value, _ in s["base_references"]) + "."]
    st = s["settings"]
    out += ["", f"**Settings.** {st['eval_episodes']} evaluation rollouts per checkpoint every {st['eval_every']:,} env steps "
            f"(official init states 0-{st['eval_episodes'] - 1}); steering observation `{st['encoder']}`, noise `{st['noise']}`, "
            f"L in [{st['l_min']}, {st['l_max']}]; SAC UTD {st['sac']['utd']}, batch {st['sac']['batch_size']}, "
            f"warm-up {st['sac']['warmup']} decisions, gamma {st['sac']['gamma']}.", "",
            "## Final checkpoints", "",
            "Success with sampled actions (DSRL's evaluation) and with the actor's mode, each beside the unsteered base "
            "under the same noise (at a fixed-L method's own L, else at L = 20; n/a where not measured).", "",
            "| method | seeds | success, sampled | base, same noise | success, mode | base, zero noise | success, mean of all "
            "checkpoints | pi0 calls / episode | queries / 100 steps | L mean | L std within episode | L min-max | episode length |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in s["methods"]:
        t = s["table"][m]
        optional = " | ".join(_cell(t, k) if k in t else "n/a" for k in ("base_same_noise", "success_rate_mode", "base_same_noise_mode"))
        out.append(f"| {m} | {len(t['success_rate']['seeds'])} | {_cell(t, 'success_rate')} | {optional} | "
                   f"{_cell(t, 'success_rate_all_checkpoints')} | {_cell(t, 'pi0_calls_per_episode', 1)} | "
                   f"{_cell(t, 'queries_per_100_steps')} | {_cell(t, 'chunk_length_mean', 1)} | "
                   f"{_cell(t, 'chunk_length_within_episode_std', 1)} | {t['chunk_length_min']['mean']:.0f}-"
                   f"{t['chunk_length_max']['mean']:.0f} | {_cell(t, 'episode_length', 0)} |")
    out += ["", "Mean [95% bootstrap CI over seeds]; per-seed values in `vla_summary.json`.", "",
            "## Over training", "",
            "Success sampled (mode, where evaluated) / pi0 calls per episode / mean L at every checkpoint (mean over "
            "seeds).", "",
            "| env steps (mean) | " + " | ".join(s["methods"]) + " |", "|---|" + "---|" * len(s["methods"])]
    depth = max(len(rows) for rows in s["over_training"].values())
    for i in range(depth):
        cells = []
        for m in s["methods"]:
            rows = s["over_training"][m]
            row = rows[i] if i < len(rows) else None
            mode = f" ({row['success_rate_mode']['mean']:.2f})" if row and "success_rate_mode" in row else ""
            cells.append(f"{row['success_rate']['mean']:.2f}{mode} / {row['pi0_calls_per_episode']['mean']:.1f} / "
                         f"{row['chunk_length_mean']['mean']:.1f}" if row else "")
        steps = next(rows[i]["env_steps"] for rows in s["over_training"].values() if i < len(rows))
        out.append(f"| {steps:,.0f} | " + " | ".join(cells) + " |")
    for name, rows in s["comparisons_by_checkpoint"].items():
        out += ["", f"{name} at each checkpoint: success delta [bootstrap CI], permutation p; pi0 calls per episode.", "",
                "| env steps (mean) | success delta | permutation p | pi0 calls |", "|---|---|---|---|"]
        for row in rows:
            su = row["success_rate"]
            cells = (f"{su['delta']:+.2f} [{su['delta_ci'][0]:+.2f}, {su['delta_ci'][1]:+.2f}] | {su['permutation_p']:.3f}"
                     if "delta" in su else "n/a | n/a")
            out.append(f"| {row['env_steps']:,.0f} | {cells} | {_fewer(row['pi0_call_reduction'])} |")
    out += ["", "## Against the paper", ""] + _reading(s) + [
            "", "Plots: `vla_fig5.png` (figure 5: success over training; success against pi0 calls per episode; "
            "pi0 calls per episode over training), `vla_chunk_length.png` (L within episodes, distribution of L); "
            "training signals (successful training episodes, the critic against its fixed point and over L): "
            "`vla_diagnostics.json` / `.png` from `python -m benchmarks.vla_diagnostics`.", ""]
    out += list(targeted) + progress_lines(_load(partial=True))
    (RESULTS / "vla_study.md").write_text("\n".join(out))


def _seeds(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma list of seeds, e.g. 0,1,2") from None


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.vla_study", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    r.add_argument("--base", required=True, help="pi0 base folder (e.g. from `tarc-vla pretrain`) or Hub id")
    r.add_argument("--steps", type=int, default=50_000, help=f"env steps per run (DSRL: ~{DSRL_STEPS:,}; the 10k study: 10,000)")
    r.add_argument("--eval-every", type=int, default=5_000, help="env steps between evaluated checkpoints")
    r.add_argument("--eval-episodes", type=int, default=10, help="rollouts per checkpoint (paper: 10)")
    r.add_argument("--utd", type=int, default=20, help="SAC gradient steps per decision (DSRL: 20)")
    r.add_argument("--batch-size", type=int, default=256, help="SAC batch (DSRL: 256)")
    r.add_argument("--warmup", type=int, default=500, help="random decisions before updates (DSRL: 500; the 10k study: 40)")
    r.add_argument("--encoder", default="prefix", choices=["prefix", "cnn"],
                   help="steering observation: pi0's prefix features + MLP (the paper's lightweight MLP) or the 64x64 CNN")
    r.add_argument("--noise", default="tiled", choices=["tiled", "full"],
                   help="steering noise shape: one 32-D vector tiled over the chunk (DSRL's reference) or the full "
                        "50x32 (the paper's description; its 1,600-D action makes each SAC update ~10x dearer, too "
                        "slow for 50k steps on two CPUs)")
    r.add_argument("--init-std", type=float, default=0.5,
                   help="the actor's initial std before the tanh (DSRL: 1); 0.5 because the 96x96 base succeeds "
                        "4/30 with tanh-tiled noise at std 0.5 against 2/30 at std 1 (and 6/30 with tanh-full)")
    r.add_argument("--task", type=int, default=57)
    r.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3, 4], help="training seeds (comma list; the paper: 5)")
    r.add_argument("--only", default=None, help="comma list of run stems, e.g. TARC-c20,DSRL-QF20")
    r.add_argument("--work", default=DEFAULT_WORK, help="run folders with checkpoints (not committed)")
    r.add_argument("--workers", type=int, default=2, help="runs at a time (one CPU each)")
    r.add_argument("--address", default=None, help="a running Ray cluster (`ray start --head`); default: a local one")
    st = sub.add_parser("status", help="which runs are done, under way (env steps and success at their newest "
                        "checkpoint), recorded without a checkpoint, or not started")
    st.add_argument("--steps", type=int, default=50_000, help="env steps per run")
    st.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3, 4], help="training seeds (comma list)")
    st.add_argument("--only", default=None, help="comma list of run stems, e.g. TARC-c20,DSRL-QF20")
    st.add_argument("--work", default=DEFAULT_WORK, help="run folders with checkpoints (not committed)")
    sub.add_parser("aggregate")
    args = p.parse_args(argv)
    if args.cmd in ("run", "status"):
        for k in ("steps", "eval_every", "eval_episodes", "utd", "batch_size", "warmup", "workers"):
            if getattr(args, k, 1) < 1:
                p.error(f"--{k.replace('_', '-')} must be >= 1, got {getattr(args, k)}")
        if not args.seeds:
            p.error("--seeds needs at least one seed")
        stems = {stem for _, stem, _ in METHODS + PROBES}
        bad = [x for x in (args.only.split(",") if args.only else []) if x not in stems]
        if bad:
            p.error(f"--only {','.join(bad)} is unknown; allowed: {', '.join(sorted(stems))}")
    if args.cmd == "status":
        print_progress(selected(args), lambda r: RUNS / f"{r.name}.json", lambda r: args.steps,
                       Path(args.work).expanduser(), under_way)
        return
    if args.cmd == "run" and not Path(args.base).expanduser().is_dir() and args.base.startswith((".", "/", "~")):
        p.error(f"--base folder {args.base} does not exist")
    dispatch(args, run_all, aggregate)


if __name__ == "__main__":
    main()
