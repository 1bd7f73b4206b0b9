"""The paper's Go1 study (sections 4-5, figures 2-3, appendix A) at a budget that fits a 2-core CPU.

    python -m benchmarks.go1_study run --workers 2      # resumable, built up run by run
    python -m benchmarks.go1_study aggregate            # table + plots from the committed run JSONs
    python -m benchmarks.go1_study run --steps 20000000 # extend every finished run (from its checkpoint)
    python -m benchmarks.go1_study run --only long      # PPO-50Hz, PPO-20Hz (seeds 0-2) and TARC-4 (seed 1) at 10M steps
    python -m benchmarks.go1_study run --only TARC-4_c0.005_w5M_10M_s1,TARC-4_c0.005_w5M_20M_s1  # a warm-up chain
    python -m benchmarks.go1_study run --only TARC-4_K0.3_s0_10M  # a hard budget at 10M env steps
    python -m benchmarks.go1_study push-test --only NAME  # add the push-recovery test to a finished run's record
    python -m benchmarks.go1_study status               # which runs are done, under way (env steps, return) or not started

The plan, started in this order (so a study cut short still has every part):

1. seed 0 of the main comparison: PPO-50Hz, PPO-20Hz (the fixed rate matched to TARC's average in the
   paper), TARC-4 with c = 0.005 (the paper's soft constraint);
2. the hard budget: TARC-4 with K in {0.3, 0.4, 0.6, 0.7}, dual ascent on lambda (eq. 4), seed 0;
3. seeds 1 and 2 of the main comparison;
4. the longer runs (group ``long``, :data:`LONG_STEPS` env steps each): seed 1 of PPO-50Hz (the slowest,
   so first), TARC-4 and PPO-20Hz, then seeds 0 and 2 of PPO-20Hz and PPO-50Hz (the references of the
   long TARC-4 probes, with a spread over seeds), each continued from its main run's checkpoint where that is still on
   disk (a copy: the main run's folder is left as it is; otherwise from scratch, the same seed), to see
   whether TARC-4 leaves the collapse and how far each gets when the budget grows; reported apart;
5. seeds 1 and 2 of the warm-up chain (:func:`warm_chain`: TARC-4 with c ramped in over 5M env steps, trained
   to 10M, 20M, 30M and 40M, seed 0 being a probe), so the longer runs compare over seeds at each budget;
6. the tight budgets K = 0.3 and 0.4 trained on to :data:`LONG_STEPS` (:data:`BUDGETS_LONG`), with TARC-4 at
   c = 0 to the same length between them (the ratio the task alone chooses there, which says which K can bind);
7. TARC-4 with its own hold network at the paper's c, no warm-up, to :data:`LONG_STEPS` (:data:`OWN_HOLD_SEED`),
   then in the warm-up chain of that seed to 10M, 20M and 30M (:data:`OWN_HOLD_CHAIN`);
8. further seeds (:data:`EXTRA_SEEDS`, one after the other) of the paper's headline comparison at equal learner
   data: PPO-50Hz to :data:`LONG_STEPS` and the warm-up chain to 30M (:data:`EXTRA_CHAIN`), so the TOST has 4,
   then 5 seeds a side.

Each run trains with ``tarc go1 train``'s code (Playground's Go1 PPO settings, domain randomisation and
pushes on), then is scored on the three fixed 20-s scenarios of ``robots.go1.scenarios`` (the same
episodes for every method, deterministic policy, c = 0.005 for every method) and writes one JSON into
``benchmarks/results/go1_runs/``. ``aggregate`` builds ``go1_study.md``, ``go1_summary.json``, the
learning curves and the budget plot: per method the scenario-mean unpenalised reward with a bootstrap CI
over seeds, TARC-4 against PPO-50Hz (difference, exact permutation p, TOST at 5 %) and against
PPO-20Hz (difference and per-seed spread), queries per 1000 env steps, velocity-tracking errors, and the
realised discounted query ratio against each K. Each record also holds the push-recovery test of its final
policy (``robots.go1.eval.push_test``: one kick while walking straight, the control frequency per step); the
longest TARC run's that stays up (else the longest's) is the study's figure 1 (``go1_push_recovery.png``).

The budget is stated against the paper's (600M env steps with 8192 envs on a GPU, 5 seeds): the default
here is :data:`STEPS` env steps with :data:`ENVS` envs and one CPU thread per run.

Our TARC-i may hold 1..i steps. The authors' code floors a duration mapped to [1, i] x dt, so their
TARC-i holds at most i - 1 steps (measured on their RC-car code, which the Go1 code shares): the
paper's TARC-4 at f_max = 50 Hz has an effective slowest rate of 50 / 3 = 16.7 Hz, ours 12.5 Hz.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.study import (binding_line, budget_table, compare, dispatch, equivalence_words, fmt, plot_budget,
                              plot_budget_traces, plot_learning_curves, print_progress, recorded_steps, run_plan,
                              seed_summary, select_runs, write_json)

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "go1_runs"
DEFAULT_WORK = "~/.cache/tarc/go1_study"
STEPS = 2_000_000
"""Env steps of the main comparison, the budget sweep and the probes (the committed runs' budget); the longer
runs have their own (:data:`LONG_STEPS`, the warm-up chain's :data:`WARM_BUDGETS`)."""
ENVS = 1024
PAPER_STEPS, PAPER_ENVS = 600_000_000, 8192
SEEDS = (0, 1, 2)
COST = 0.005
MAIN = (("PPO-50Hz", dict(variant="fixed", rate=50.0)), ("PPO-20Hz", dict(variant="fixed", rate=20.0)),
        ("TARC-4", dict(variant="tarc", max_hold=4, cost=COST)))
BUDGETS = (0.3, 0.4, 0.6, 0.7)
BUDGET_HOLD = 4
LONG_STEPS = 10_000_000
BUDGETS_LONG = (0.3, 0.4)
"""Budgets also trained to :data:`LONG_STEPS` (seed 0, from their study-budget run's checkpoint where it is
on disk, else from the start): at the study's budget the free TARC-4 drifts to ~0.34 while it still falls,
so only these two can bind, and whether dual ascent tracks them once the robot walks needs the longer run."""
LONG = (("PPO-50Hz", 1), ("TARC-4", 1), ("PPO-20Hz", 1), ("PPO-20Hz", 0), ("PPO-20Hz", 2), ("PPO-50Hz", 0),
        ("PPO-50Hz", 2))
PROBES = (("TARC-4_c0", "TARC-4 c=0", dict(variant="tarc", max_hold=4, cost=0.0)),
          *((f"TARC-4_K{k:g}_l{COST:g}", f"TARC-4 K={k:g} lambda0={COST:g} dual lr 0.05",
             dict(variant="tarc", max_hold=4, budget=k, lambda0=COST, dual_lr=0.05)) for k in (0.3, 0.4)),
          ("TARC-4_c0.005_w1M", "TARC-4 c=0.005 warm-up 1M", dict(variant="tarc", max_hold=4, cost=COST,
                                                                   cost_warmup=1_000_000)))
"""Targeted seed-0 runs on the TARC-4 collapse, ``(name, label, settings)``: without the query cost, does
TARC-4 learn to stand and walk as PPO-50Hz does at the same budget (then the cost, not the hold, makes it
fall)? With the paper's c ramped up from 0 over the first 1M env steps, does it keep walking once c is paid?
Two budgets with the RC car's dual step (0.05) from lambda = c = 0.005, where the defaults are 0.0025 from 0.
The warm-up chain (:func:`warm_chain`) follows them."""
WARM_UP = 5_000_000
WARM_BUDGETS = (10, 20, 30, 40)
WARM_SEEDS = (1, 2)
"""The warm-up chain: TARC-4 with c ramped in over the first :data:`WARM_UP` env steps (long enough to learn
to walk first), trained to each of :data:`WARM_BUDGETS` (millions of env steps), each budget from a copy of
the previous one's checkpoint, so each keeps its own record. 40M gives TARC-4 as many decisions as
PPO-50Hz at 10M. Seed 0 is a probe of the plan; :data:`WARM_SEEDS` repeat it at the plan's end."""
OWN_HOLD_SEED = 1
OWN_HOLD_METHOD = "TARC-4 own hold network"
"""TARC-4 at the paper's c from the start whose hold head has its own network (``--separate-hold-net``), to
:data:`LONG_STEPS` from scratch: on the RC car the hold's gradients in the trunk it shares with the action head
are what cost TARC-4 its reward; here, does a separate hold network keep the actions learning to walk while the
cost pushes the hold to its longest (seed 1: against ``TARC-4_s1_10M``, the same seed with the shared trunk)?"""
OWN_HOLD_CHAIN = (10, 20, 30)
"""The warm-up chain with the own hold network (seed :data:`OWN_HOLD_SEED`, to these millions of env steps),
read against the shared trunk's chain of the same seed at each budget: with c ramped in, does the own hold
network walk sooner or score higher?"""
EXTRA_SEEDS = (3, 4)
EXTRA_CHAIN = (10, 20, 30)
"""Seeds 3 and 4 of PPO-50Hz at :data:`LONG_STEPS` and of the warm-up chain to 30M: TARC-4 at 30M learns from
about as many decisions as PPO-50Hz at 10M (8.3M against 10M) in about the same wall-clock, and at 3 seeds a side
the TOST of the two cannot show equivalence within 5% even with a difference of +0.40 (at 4 a side: +0.36,
TOST p = 0.093)."""
HEADLINE_SEEDS = 3
"""Seeds a budget needs on each side before the note leads with it (:func:`headline`)."""
EVAL_EPISODES = 32
PAPER = {"tarc_queries_per_1000": 365, "tarc_vs_ppo50_delta": -0.45, "tarc_vs_ppo20_delta": 1.93,
         "tarc_seed_rewards": (29.7, 30.6), "ppo20_seed_rewards": (21.5, 31.7)}
"""The paper's Go1 figures (appendix A): TARC equivalent to PPO-50Hz in unpenalised reward (delta -0.45,
TOST p < 0.001) at 365 +- 2 queries per 1000 env steps; against PPO-20Hz +1.93 [-0.8, +5.4]."""
METRICS = ("unpenalized_reward", "penalized_reward", "queries_per_1000_steps", "control_frequency_hz",
           "discounted_query_ratio", "linear_velocity_rms_error", "yaw_rate_rms_error", "fall_fraction")


@dataclass(frozen=True)
class Run:
    name: str      # file stem, e.g. "TARC-4_s0", "TARC-4_K0.6_s0"
    method: str    # table row
    group: str     # "main" | "budget" | "probe"
    seed: int
    cfg: dict[str, Any]
    steps: int | None = None      # a fixed budget for this run (None: the study's --steps)
    continues: str | None = None  # the run whose checkpoint folder this one copies to start from


def plan() -> list[Run]:
    """Every run, in the order they are started (module docstring)."""
    main = [Run(f"{m}_s{s}", m, "main", s, {**kw, "seed": s}) for s in SEEDS for m, kw in MAIN]
    budget = [Run(f"TARC-{BUDGET_HOLD}_K{k:g}_s0", f"TARC-{BUDGET_HOLD} K={k:g}", "budget", 0,
                  dict(variant="tarc", max_hold=BUDGET_HOLD, budget=k, seed=0)) for k in BUDGETS]
    probe = [Run(f"{name}_s0", method, "probe", 0, {**kw, "seed": 0}) for name, method, kw in PROBES] + warm_chain(0)
    kw = dict(MAIN)
    long = [Run(f"{m}_s{s}_{LONG_STEPS // 1_000_000}M", m, "long", s, {**kw[m], "seed": s}, LONG_STEPS, f"{m}_s{s}")
            for m, s in LONG]

    def on(r: Run) -> Run:  # trained on to LONG_STEPS from r's checkpoint
        return Run(f"{r.name}_{LONG_STEPS // 1_000_000}M", r.method, r.group, 0, r.cfg, LONG_STEPS, r.name)

    # the tight budgets trained on, with the free TARC-4 (c = 0) to the same length between them
    tight = [on(b) for b in budget if b.cfg["budget"] in BUDGETS_LONG]
    free = on(next(r for r in probe if r.cfg.get("cost") == 0.0))
    own = Run(f"TARC-4-ownhold_s{OWN_HOLD_SEED}_{LONG_STEPS // 1_000_000}M", OWN_HOLD_METHOD, "probe",
              OWN_HOLD_SEED, {**kw["TARC-4"], "separate_hold_net": True, "seed": OWN_HOLD_SEED}, LONG_STEPS)
    return (main[:len(MAIN)] + budget + probe + main[len(MAIN):] + long + [r for s in WARM_SEEDS for r in warm_chain(s)]
            + [tight[0], free, *tight[1:], own, *warm_chain(OWN_HOLD_SEED, own_hold=True, budgets=OWN_HOLD_CHAIN)]
            + [r for s in EXTRA_SEEDS for r in (
                Run(f"PPO-50Hz_s{s}_{LONG_STEPS // 1_000_000}M", "PPO-50Hz", "long", s, {**kw["PPO-50Hz"], "seed": s},
                    LONG_STEPS), *warm_chain(s, budgets=EXTRA_CHAIN))])


def warm_chain(seed: int, own_hold: bool = False, budgets: tuple[int, ...] = WARM_BUDGETS) -> list[Run]:
    """The warm-up chain of one seed (``budgets``, millions of env steps), each run continuing the one before;
    ``own_hold``: with the hold head on its own network (``--separate-hold-net``)."""
    own = dict(separate_hold_net=True) if own_hold else {}
    stem = f"TARC-4{'-ownhold' if own_hold else ''}_c{COST:g}_w{WARM_UP // 1_000_000}M"
    label = f"{OWN_HOLD_METHOD if own_hold else 'TARC-4'} c={COST:g} warm-up {WARM_UP // 1_000_000}M"
    cfg = dict(variant="tarc", max_hold=4, cost=COST, cost_warmup=WARM_UP, **own, seed=seed)
    return [Run(f"{stem}_{n}M_s{seed}", label + (f", {n}M steps" if i else ""), "probe", seed,
                cfg, n * 1_000_000, f"{stem}_{budgets[i - 1]}M_s{seed}" if i else None)
            for i, n in enumerate(budgets)]


def _done(run: Run, steps: int) -> bool:
    done = recorded_steps(RUNS / f"{run.name}.json")
    return done is not None and done >= (run.steps or steps)


def scenario_mean(ev: dict[str, Any], key: str) -> float:
    """A metric averaged over the scenarios of one evaluation."""
    vals = [s[key] for s in ev["scenarios"].values()]
    return float(sum(vals) / len(vals))


def decisions(curve: list[dict[str, Any]]) -> list[float]:
    """Cumulative policy decisions (PPO samples) along a training history: env steps times the queries
    per env step of each iteration. A method holding k steps on average makes 1/k as many decisions,
    and so gets 1/k as many PPO iterations, per env step."""
    out, total, prev = [], 0.0, 0
    for c in curve:
        total += (c["env_steps"] - prev) * c["queries_per_1000_steps"] / 1000
        prev = c["env_steps"]
        out.append(total)
    return out


def budget_groups(recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Records grouped by method and step budget, smallest budget first: the seeds and each metric's
    :func:`seed_summary` (whose ``seeds`` are the per-seed values)."""
    out = []
    for m, n in sorted({(r["method"], r["config"]["steps"]) for r in recs}, key=lambda k: (k[1], k[0])):
        rs = sorted((r for r in recs if r["method"] == m and r["config"]["steps"] == n), key=lambda r: r["seed"])
        out.append({"method": m, "env_steps": n, "seeds": [r["seed"] for r in rs],
                    "decisions": float(np.mean([decisions(r["train"]["curve"])[-1] for r in rs])),
                    "wall_time_s": float(np.mean([r["train"]["wall_time_s"] for r in rs])),
                    **{k: seed_summary([r["summary"][k] for r in rs]) for k in METRICS}})
    return out


def comparison_name(g: dict[str, Any], b: dict[str, Any]) -> str:
    """The key of group ``g`` against reference group ``b`` in the longer runs' comparisons."""
    return f"{g['method']} vs {b['method']} ({b['env_steps'] / 1e6:g}M)"


def headline(groups: list[dict[str, Any]], comparisons: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The study's most decided reading of the paper's Go1 claim: the longest TARC budget with at least
    :data:`HEADLINE_SEEDS` seeds against the longest PPO-50Hz and PPO-20Hz budgets with as many, over seeds
    (their entries in ``comparisons``, keyed by :func:`comparison_name`), with the PPO decisions and wall-clock
    of each. Their env-step budgets may differ: PPO learns per decision, and a TARC-4 holding ~4 steps makes
    ~1/4 of PPO-50Hz's per env step."""
    enough = [g for g in groups if len(g["seeds"]) >= HEADLINE_SEEDS]

    def longest(match) -> dict[str, Any] | None:
        return max((g for g in enough if match(g["method"])), key=lambda g: (g["env_steps"], len(g["seeds"])),
                   default=None)

    tarc = longest(lambda m: m.startswith("TARC"))
    refs = [g for g in (longest(lambda m, b=b: m == b) for b in ("PPO-50Hz", "PPO-20Hz")) if g]
    if tarc is None or not refs or refs[0]["method"] != "PPO-50Hz":
        return None
    keep = ("method", "env_steps", "seeds", "decisions", "wall_time_s", *METRICS)
    return {"tarc": {k: tarc[k] for k in keep},
            "against": [{**{k: b[k] for k in keep},
                         "unpenalized_reward_vs": comparisons[comparison_name(tarc, b)]["unpenalized_reward"]}
                        for b in refs]}


def return_at_decisions(curve: list[dict[str, Any]], n: float, width: float = 0.1) -> float | None:
    """The training episode return of a history after ``n`` decisions: the mean over its iterations within
    ``n`` +- ``width`` (relative; per-iteration returns are noisy); None when the history has no iteration
    there."""
    near = [c["episode_return"] for c, d in zip(curve, decisions(curve)) if abs(d - n) <= width * n]
    return sum(near) / len(near) if near else None


def run_folder(run: Run, work: Path) -> Path:
    """The run's checkpoint folder; a run that ``continues`` another starts from a copy of that run's
    folder (its checkpoint and history) the first time, so the other run's own folder stays as it is."""
    out = work / run.name
    start = work / str(run.continues)
    if run.continues and not out.exists() and (start / "checkpoint.pt").is_file():
        shutil.copytree(start, out)
    return out


def push_record(folder: Path) -> dict[str, Any]:
    """The push-recovery test of the policy in a run folder, as a record keeps it (the trace rounded)."""
    from robots.go1.eval import push_test

    res = push_test(folder)
    res.pop("checkpoint")
    res["trace"] = {k: np.round(np.asarray(v), 4).tolist() for k, v in res["trace"].items()}
    return res


def add_push_tests(names: list[str], work: Path) -> None:
    """Add the push test to the committed records of finished runs, from their checkpoint folders."""
    for name in names:
        path, folder = RUNS / f"{name}.json", work / name
        if not path.is_file() or not (folder / "checkpoint.pt").is_file():
            raise SystemExit(f"go1_study push-test: {name!r} needs its record {path} and its checkpoint in {folder}")
        rec = json.loads(path.read_text())
        if rec["train"]["env_steps"] != json.loads((folder / "metrics.json").read_text())["env_steps"]:
            raise SystemExit(f"go1_study push-test: the checkpoint in {folder} is not the one {path} was scored on")
        rec["push_test"] = push_record(folder)
        write_json(path, rec)
        print(f"{name}: {rec['push_test']['frequency_hz_windows']}, fell: {rec['push_test']['fell']}")


def run_one(run: Run, steps: int, envs: int, work: Path, episodes: int) -> dict[str, Any]:
    """Train (or resume) one run, score it on the scenarios and write ``go1_runs/<name>.json``."""
    from robots.common.run import train
    from robots.go1 import SPEC
    from robots.go1.config import Go1TrainConfig
    from robots.go1.eval import evaluate

    cfg = Go1TrainConfig(steps=run.steps or steps, num_envs=envs, nthread=1, **run.cfg)
    out = run_folder(run, work)
    t0 = time.time()
    summary = train(SPEC, cfg, out, resume=(out / "checkpoint.pt").is_file(), progress=False)
    ev = evaluate(out, episodes=episodes, cost=COST)
    for s in ev["scenarios"].values():
        s.pop("trace", None)
        s.pop("per_episode", None)
    ev.pop("checkpoint", None)
    record = {"name": run.name, "method": run.method, "group": run.group, "seed": run.seed, "label": cfg.label,
              "config": cfg.to_dict(), "train": {"env_steps": summary["env_steps"], "wall_time_s":
                                                 summary["curve"][-1].get("wall_time", time.time() - t0),
                                                 "curve": summary["curve"]},
              "eval": ev, "summary": {k: scenario_mean(ev, k) for k in METRICS}, "push_test": push_record(out),
              "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    write_json(RUNS / f"{run.name}.json", record)
    return record


def run_all(args) -> None:
    work = Path(args.work).expanduser()
    runs = select_runs(plan(), args.only, "go1_study")

    def describe(rec: dict[str, Any]) -> str:
        s = rec["summary"]
        return (f"unpenalised {s['unpenalized_reward']:.2f} (scenario mean), {s['queries_per_1000_steps']:.0f} "
                f"queries / 1000 steps, falls {100 * s['fall_fraction']:.0f}%")

    run_plan(runs, lambda r: run_one(r, args.steps, args.envs, work, args.eval_episodes), lambda r: _done(r, args.steps),
             describe, workers=args.workers, address=args.address)


# --- aggregation --------------------------------------------------------------------------------------

def aggregate(args) -> dict[str, Any]:
    from robots.go1.config import Go1TrainConfig, make_ppo_config
    from tarc_core.smdp import lowest_query_ratio

    recs = [json.loads(p.read_text()) for p in sorted(RUNS.glob("*.json"))]
    if not recs:
        raise SystemExit(f"go1_study: no run results in {RUNS}; run `python -m benchmarks.go1_study run` first")
    main = [r for r in recs if r["group"] == "main"]
    methods = [m for m, _ in MAIN if any(r["method"] == m for r in main)]
    per = {m: {k: [r["summary"][k] for r in main if r["method"] == m] for k in METRICS} for m in methods}
    table = {m: {k: seed_summary(v) for k, v in per[m].items()} for m in methods}
    scenarios = sorted({s for r in main for s in r["eval"]["scenarios"]})
    by_scenario = {m: {sc: seed_summary([r["eval"]["scenarios"][sc]["unpenalized_reward"] for r in main
                                         if r["method"] == m]) for sc in scenarios} for m in methods}
    comparisons = {f"TARC-4 vs {b}": {k: compare(per["TARC-4"][k], per[b][k]) for k in ("unpenalized_reward",
                                                                                       "penalized_reward")}
                   for b in ("PPO-50Hz", "PPO-20Hz") if "TARC-4" in per and b in per}
    budgeted = [r for r in recs if r["group"] == "budget"]
    rows = budget_table([{"K": r["config"]["budget"], "steps": r["config"]["steps"],
                          "train_ratio": float(np.mean([c["query_ratio"] for c in r["train"]["curve"][-5:]])),
                          "eval_ratio": r["summary"]["discounted_query_ratio"],
                          "final_lambda": r["train"]["curve"][-1]["cost"],
                          "unpenalized_reward": r["summary"]["unpenalized_reward"],
                          "queries_per_1000_steps": r["summary"]["queries_per_1000_steps"],
                          "fall_fraction": r["summary"]["fall_fraction"]} for r in budgeted])
    shortest = min((r["steps"] for r in rows), default=None)
    gamma = make_ppo_config(Go1TrainConfig()).gamma
    floor = {"gamma": gamma, "ours": lowest_query_ratio(BUDGET_HOLD, gamma),
             "authors": lowest_query_ratio(BUDGET_HOLD - 1, gamma)}
    budget = [r for r in rows if r["steps"] == shortest]
    budget_long = [r for r in rows if r["steps"] != shortest]
    steps = sorted({r["config"]["steps"] for r in recs})
    envs = sorted({r["config"]["num_envs"] for r in recs})
    wall = [r["train"]["wall_time_s"] for r in recs]
    note = (f"{', '.join(f'{s:,}' for s in steps)} env steps per run with {', '.join(map(str, envs))} parallel envs = "
            f"{steps[0] / PAPER_STEPS:.2%} of the paper's {PAPER_STEPS:,} steps with {PAPER_ENVS} envs (training "
            f"wall-clock per run {min(wall) / 60:.0f}-{max(wall) / 60:.0f} min on 1 CPU thread, shared machine)")
    def probe_row(r: dict[str, Any]) -> dict[str, Any]:
        curve, warmup = r["train"]["curve"], r["config"].get("cost_warmup", 0)
        return {"method": r["method"], "seed": r["seed"], "c": r["config"]["cost"], "cost_warmup": warmup,
                "separate_hold_net": bool(r["config"].get("separate_hold_net", False)),
                "return_at_warmup_end": next((c["episode_return"] for c in curve if c["env_steps"] >= warmup), None),
                "env_steps": r["train"]["env_steps"], "steps": r["config"]["steps"],
                "train_ratio": float(np.mean([c["query_ratio"] for c in curve[-5:]])),
                "final_train_return": curve[-1]["episode_return"], **{k: r["summary"][k] for k in METRICS}}

    def long_row(r: dict[str, Any]) -> dict[str, Any]:
        n = decisions(r["train"]["curve"])[-1]
        return {"method": r["method"], "seed": r["seed"], "env_steps": r["train"]["env_steps"], "decisions": n,
                "ppo50_return_at_decisions": return_at_decisions(ppo50, n) if ppo50 else None,
                "final_train_return": r["train"]["curve"][-1]["episode_return"], **{k: r["summary"][k] for k in METRICS},
                "from": next(({"env_steps": m["train"]["env_steps"], **{k: m["summary"][k] for k in METRICS}}
                              for m in main if m["method"] == r["method"] and m["seed"] == r["seed"]), None)}

    probes = [probe_row(r) for r in recs if r["group"] == "probe"]
    longer = [r for r in recs if r["group"] == "long" or (r["group"] == "probe" and r["config"]["steps"] >= LONG_STEPS)]
    ppo50 = next((r["train"]["curve"] for r in longer if r["method"] == "PPO-50Hz"), None)
    long = [long_row(r) for r in longer]
    at_budget = budget_groups(longer)
    refs = [g for g in at_budget if g["method"] in ("PPO-50Hz", "PPO-20Hz")]
    long_comparisons = {comparison_name(g, b): {k: compare(g[k]["seeds"], b[k]["seeds"])
                                                for k in ("unpenalized_reward", "penalized_reward")}
                        for g in at_budget if g["method"].startswith("TARC") for b in refs}
    lead = headline(at_budget, long_comparisons)
    reference = {m: {"env_steps": int(np.mean([r["train"]["env_steps"] for r in main if r["method"] == m])),
                     "final_train_return": float(np.mean([r["train"]["curve"][-1]["episode_return"] for r in main
                                                          if r["method"] == m]))} for m in methods}
    pushed = [{"name": r["name"], "method": r["method"], "env_steps": r["train"]["env_steps"],
               **{k: r["push_test"][k] for k in ("frequency_hz_windows", "fell", "episode_length", "queries")}}
              for r in recs if r.get("push_test")]
    tarc_pushed = [r for r in recs if r.get("push_test") and r["config"]["variant"] == "tarc"]
    figure1 = max(tarc_pushed, key=lambda r: (not r["push_test"]["fell"], r["train"]["env_steps"]), default=None)
    summary = {"methods": methods, "table": table, "by_scenario": by_scenario, "comparisons": comparisons,
               "probes": probes, "probe_reference": reference, "long": long, "long_by_budget": at_budget,
               "long_comparisons": long_comparisons, "headline": lead, "push_tests": pushed,
               "push_figure": figure1["name"] if figure1 else None, "budget_study": budget, "budget_long": budget_long,
               "budget_floor": floor,
               "budget_note": note, "runs": len(recs), "steps_per_run": steps, "envs": envs,
               "paper": {"steps": PAPER_STEPS, "envs": PAPER_ENVS, **PAPER}}
    write_json(RESULTS / "go1_summary.json", summary)
    curves = {m: [r["train"]["curve"] for r in main if r["method"] == m] for m in methods}
    plot_learning_curves(curves, (("episode_return", "training episode return (unpenalised, pushes and DR on)"),
                                  ("queries_per_1000_steps", "queries per 1000 env steps")),
                         "Go1 joystick: learning curves (mean, band = min-max over seeds)", RESULTS / "go1_learning_curves.png")
    if long:  # a run continued by a recorded longer one is the start of that one's curve: drawn once per seed
        names = {r["name"] for r in longer}
        continued = {run.continues for run in plan() if run.continues and run.name in names}
        families: dict[str, list] = {}
        for r in longer:
            if r["name"] not in continued:
                families.setdefault(r["method"].split(", ")[0], []).append(r["train"]["curve"])
        plot_learning_curves(families, (("episode_return", "training episode return (unpenalised, pushes and DR on)"),
                                        ("queries_per_1000_steps", "queries per 1000 env steps")),
                             f"Go1 joystick: longer runs ({LONG_STEPS / 1e6:g}M env steps and more; mean, band = "
                             "min-max over seeds, to the shortest seed's steps)", RESULTS / "go1_long_curves.png")
    ref = table.get("PPO-50Hz", {}).get("unpenalized_reward")
    plot_budget(budget, (("unpenalized_reward", f"TARC-{BUDGET_HOLD}, scenario mean"),),
                ("PPO-50Hz (mean, CI)", ref) if ref else None, "Go1: hard query budget by dual ascent (eq. 4)",
                RESULTS / "go1_budget.png")
    plot_budget_traces({f"K={r['config']['budget']:g}, {r['config']['steps'] / 1e6:g}M":
                        (r["config"]["budget"], [r["train"]["curve"]])
                        for r in sorted(budgeted, key=lambda r: (r["config"]["steps"], r["config"]["budget"]))},
                       "Go1 TARC-4: realised query ratio and lambda during training (eq. 4)",
                       RESULTS / "go1_budget_traces.png")
    if figure1:
        from robots.go1.eval import plot_push_test

        plot_push_test({**figure1["push_test"], "label": figure1["name"]}, RESULTS / "go1_push_recovery.png")
    _write_note(summary)
    print((RESULTS / "go1_study.md").read_text())
    return summary


def claim_lines(comparisons: dict[str, dict[str, Any]], pending_together: bool = False) -> list[str]:
    """One line per comparison of the unpenalised reward over seeds (difference, CI, permutation, TOST); one
    per comparison still short of 2 seeds a side, or (``pending_together``) one line listing them all."""
    out, pending = [], []
    for name, c in comparisons.items():
        u = c["unpenalized_reward"]
        if "delta" not in u:
            pending.append(f"{name} ({u['n'][0]}/{u['n'][1]})")
            if not pending_together:
                out.append(f"- **{name}**: needs >= 2 seeds of each ({u['n'][0]} and {u['n'][1]} so far).")
            continue
        out.append(f"- **{name}**, unpenalised reward: delta {u['delta']:+.2f} (bootstrap CI {u['delta_ci'][0]:+.2f} to "
                   f"{u['delta_ci'][1]:+.2f}), permutation p = {u['permutation_p']:.3f}, TOST p = {u['tost_p']:.3f} "
                   f"({equivalence_words(u)}).")
    if pending_together and pending:
        out.append(f"- Waiting for >= 2 seeds of each (seeds so far): {'; '.join(pending)}.")
    return out


def _free_probe(s: dict[str, Any], steps: int | None = None) -> dict[str, Any] | None:
    """The TARC-4 c = 0 probe trained to ``steps`` (default: its shortest): the query ratio the task reward
    alone chooses, against which a budget binds or not."""
    free = sorted((r for r in s.get("probes", []) if r["method"] == f"TARC-{BUDGET_HOLD} c=0"), key=lambda r: r["steps"])
    return next((r for r in free if steps is None or r["steps"] == steps), None)


def _own_hold_reading(own: dict[str, Any], shared: dict[str, Any] | None) -> str:
    """What the own-hold-network probe says against TARC-4 of the same seed with the shared trunk (falls >= 50%:
    it does not walk)."""
    if shared is None:
        return "TARC-4 with the shared trunk at this seed and budget is not recorded yet."
    if own["fall_fraction"] < 0.5 <= shared["fall_fraction"]:
        return ("It walks where the shared trunk falls: the cost's pull on the hold, through the features it shares "
                "with the actions, is what stops them learning to walk.")
    if own["fall_fraction"] >= 0.5 and shared["fall_fraction"] >= 0.5:
        return (f"Both still fall: the own hold network learns faster (training episode return "
                f"{own['final_train_return']:.3f} against {shared['final_train_return']:.3f}) but does not avoid the "
                "collapse at this budget, where the query cost outweighs the still clipped task reward whatever network "
                "holds; ramping c in does (the warm-up chain).")
    return "The shared trunk does not fall more than the own hold network here: the trunk is not what makes TARC-4 fall."


def _spread_line(tarcs: list[tuple[str, list[float]]], ppo20: tuple[str, list[float]]) -> str:
    """Each TARC row's range of per-seed unpenalised rewards beside PPO-20Hz's, as the paper's appendix A gives them."""
    span = lambda v: f"{min(v):.2f}-{max(v):.2f}"  # noqa: E731
    return (f"- **Per-seed spread.** {', '.join(f'{m} {span(v)}' for m, v in tarcs)}, {ppo20[0]} {span(ppo20[1])} "
            f"(paper: {PAPER['tarc_seed_rewards'][0]}-{PAPER['tarc_seed_rewards'][1]} and "
            f"{PAPER['ppo20_seed_rewards'][0]}-{PAPER['ppo20_seed_rewards'][1]}, at the paper's budget).")


def _own_chain_reading(own: dict[str, Any], warms: list[dict[str, Any]]) -> str:
    """An own-hold-network run of the warm-up chain against the shared trunk's run of the same seed, warm-up and
    budget (falls >= 50%: it does not walk)."""
    shared = next((w for w in warms if not w["separate_hold_net"] and w["seed"] == own["seed"]
                   and w["cost_warmup"] == own["cost_warmup"] and w["steps"] == own["steps"]), None)
    if shared is None:
        return " The shared trunk's chain at this seed and budget is not recorded yet."
    walks = lambda r: r["fall_fraction"] < 0.5  # noqa: E731
    head = (f" The shared trunk's chain, same seed and budget: {shared['unpenalized_reward']:.2f} unpenalised, "
            f"{100 * shared['fall_fraction']:.0f}% falls, {shared['queries_per_1000_steps']:.0f} queries / 1000 steps: ")
    if walks(own) and not walks(shared):
        return head + "the own hold network walks where the shared trunk still falls."
    if walks(shared) and not walks(own):
        return head + "the shared trunk walks where the own hold network still falls."
    diff = own["unpenalized_reward"] - shared["unpenalized_reward"]
    state = "both walk" if walks(own) else "both still fall"
    return head + f"{state}, the own hold network {diff:+.2f} unpenalised (one seed: a lead, not a result)."


def _headline_lines(h: dict[str, Any]) -> list[str]:
    """The headline section of the note (:func:`headline`)."""
    p, t = PAPER, h["tarc"]
    row = lambda g: (f"| {g['method']} | {g['env_steps']:,} | {', '.join(map(str, g['seeds']))} | "  # noqa: E731
                     f"{g['decisions'] / 1e6:.2f}M | {g['wall_time_s'] / 60:.0f} min | "
                     f"{g['unpenalized_reward']['mean']:.2f} [{g['unpenalized_reward']['ci'][0]:.2f}, "
                     f"{g['unpenalized_reward']['ci'][1]:.2f}] | {g['queries_per_1000_steps']['mean']:.0f} | "
                     f"{100 * g['fall_fraction']['mean']:.0f}% |")
    out = [f"## Headline: the longest runs with at least {HEADLINE_SEEDS} seeds", "",
           "| run | env steps | seeds | PPO decisions per run | training wall-clock per run | unpenalised (scenarios), "
           "mean [95% CI] | queries / 1000 steps | falls |", "|---|---|---|---|---|---|---|---|", row(t)]
    out += [row(b) for b in h["against"]] + [""]
    paper = {"PPO-50Hz": f"paper: equivalent, delta {p['tarc_vs_ppo50_delta']:+.2f}, at {p['tarc_queries_per_1000']} "
                         "queries per 1000 steps (-64%)",
             "PPO-20Hz": f"paper: {p['tarc_vs_ppo20_delta']:+.2f} [-0.8, +5.4]"}
    for b in h["against"]:
        c, q = b["unpenalized_reward_vs"], t["queries_per_1000_steps"]["mean"] / b["queries_per_1000_steps"]["mean"]
        verdict = (f"delta {c['delta']:+.2f} [{c['delta_ci'][0]:+.2f}, {c['delta_ci'][1]:+.2f}], permutation p = "
                   f"{c['permutation_p']:.3f}, TOST p = {c['tost_p']:.3f} ({equivalence_words(c)})"
                   if "delta" in c else f"needs >= 2 seeds of each ({c['n'][0]} and {c['n'][1]})")
        out.append(f"- **{t['method']} vs {b['method']}** ({b['env_steps'] / 1e6:g}M), unpenalised: {verdict}, with "
                   f"{1 - q:.0%} fewer queries ({paper[b['method']]}).")
    out += [f"- The budgets are in env steps; PPO learns per decision, and {t['method']} made "
            f"{t['decisions'] / h['against'][0]['decisions']:.0%} of {h['against'][0]['method']}'s decisions. The paper "
            f"compares at equal env steps ({PAPER_STEPS:,} each)."]
    return out


def _write_note(s: dict[str, Any]) -> None:
    t = s["table"]
    cell = lambda m, k, d=2: (f"{fmt(t[m][k]['mean'], d)} [{fmt(t[m][k]['ci'][0], d)}, "  # noqa: E731
                              f"{fmt(t[m][k]['ci'][1], d)}]")
    out = ["# Go1 joystick study (simulation), on the CPU", "",
           "Generated by `python -m benchmarks.go1_study aggregate` from `benchmarks/results/go1_runs/*.json`.", "",
           f"**Budget.** {s['budget_note']}.", "",
           *(_headline_lines(s["headline"]) + [""] if s.get("headline") else []),
           "## Scenario means (Gentle Curve, Velocity Changes, Run Then Turn; deterministic policy, DR on, no pushes)", "",
           "| method | seeds | unpenalised | penalised (c = 0.005) | queries / 1000 steps | control freq (Hz) | "
           "lin. vel. RMS (m/s) | yaw RMS (rad/s) | falls |", "|---|---|---|---|---|---|---|---|---|"]
    for m in s["methods"]:
        out.append(f"| {m} | {len(t[m]['unpenalized_reward']['seeds'])} | {cell(m, 'unpenalized_reward')} | "
                   f"{cell(m, 'penalized_reward')} | {cell(m, 'queries_per_1000_steps', 0)} | "
                   f"{cell(m, 'control_frequency_hz')} | {cell(m, 'linear_velocity_rms_error')} | "
                   f"{cell(m, 'yaw_rate_rms_error')} | {100 * t[m]['fall_fraction']['mean']:.0f}% |")
    out += ["", "Mean [95% bootstrap CI over seeds]. Per scenario, unpenalised:", "",
            "| method | " + " | ".join(next(iter(s["by_scenario"].values())).keys()) + " |",
            "|---|" + "---|" * len(next(iter(s["by_scenario"].values())))]
    for m, row in s["by_scenario"].items():
        out.append(f"| {m} | " + " | ".join(f"{fmt(v['mean'])} ({', '.join(fmt(x) for x in v['seeds'])})"
                                           for v in row.values()) + " |")
    out += ["", "## The paper's claims", ""] + claim_lines(s["comparisons"])
    p = s["paper"]
    if "TARC-4" in t and t["TARC-4"]["fall_fraction"]["mean"] >= 0.5:
        out.append(f"- **TARC-4 falls** in {100 * t['TARC-4']['fall_fraction']['mean']:.0f}% of the scenario episodes, so its "
                   "rate below is not comparable. While the reward (clipped at 0 per step, the termination penalty "
                   "inside the clip) is still about 0, every decision costs c and a fall costs nothing, so ending the "
                   "episode at once is optimal for the penalised objective; the fixed-rate PPO pays no c.")
    if "TARC-4" in t:
        q = t["TARC-4"]["queries_per_1000_steps"]
        out.append(f"- **Queries.** TARC-4 makes {q['mean']:.0f} queries per 1000 env steps ({1 - q['mean'] / 1000:.0%} "
                   f"fewer than PPO-50Hz); paper: {p['tarc_queries_per_1000']} (-64%).")
        floor = 1000 / (BUDGET_HOLD - 1)
        out.append(f"- **Which holds.** The authors' TARC-{BUDGET_HOLD} holds 1-{BUDGET_HOLD - 1} steps (their duration, "
                   f"mapped to [1, {BUDGET_HOLD}] x dt, is floored), so it cannot make fewer than {floor:.0f} queries per "
                   f"1000 steps: the paper's {p['tarc_queries_per_1000']} ({1000 / p['tarc_queries_per_1000']:.2f} steps "
                   f"per decision, {50 * p['tarc_queries_per_1000'] / 1000:.1f} Hz) lies in that range and corresponds "
                   f"to a slowest rate of {50 / (BUDGET_HOLD - 1):.1f} Hz. Ours holds 1-{BUDGET_HOLD} (slowest "
                   f"{50 / BUDGET_HOLD:g} Hz); at {q['mean']:.0f} per 1000 it "
                   f"{'uses the hold of ' + str(BUDGET_HOLD) + ' that theirs cannot' if q['mean'] < floor else 'stays in their range'}.")
    if "TARC-4" in t and "PPO-20Hz" in t:
        out.append(_spread_line([("TARC-4", t["TARC-4"]["unpenalized_reward"]["seeds"])],
                                ("PPO-20Hz", t["PPO-20Hz"]["unpenalized_reward"]["seeds"])))
    if s["budget_study"]:
        out += ["", f"## Hard budget (TARC-{BUDGET_HOLD}, dual ascent, eq. 4)", "",
                "| K | seeds | realised ratio (training, last 5 iterations) | error (mean over seeds) | realised ratio "
                "(scenarios) | final lambda | unpenalised | queries / 1000 steps |", "|---|---|---|---|---|---|---|---|"]
        out += [f"| {r['K']:g} | {r['seeds']} | {r['train_ratio']:.3f} | {100 * r['train_rel_error']:.1f}% "
                f"({'within' if r['within_5pct'] else 'outside'} 5%) | {r['eval_ratio']:.3f} | {r['final_lambda']:.4f} | "
                f"{r['unpenalized_reward']:.2f} | {r['queries_per_1000_steps']:.0f} |" for r in s["budget_study"]]
        out += ["", "Paper (figure 3): realised ratio within 5% of K for every K; reward below PPO-50Hz at K = 0.3-0.4, "
                "within its CI at K >= 0.6. Plot: `go1_budget.png`."]
        free = _free_probe(s, s["budget_study"][0]["steps"])
        if free:
            out += ["", binding_line(s["budget_study"], free["train_ratio"], f"TARC-{BUDGET_HOLD}")]
        f, low = s["budget_floor"], min(BUDGETS)
        out += [f"- **Which budgets TARC-{BUDGET_HOLD} can meet.** Every decision held {BUDGET_HOLD} steps gives the "
                f"lowest discounted ratio, (1 - gamma) / (1 - gamma^{BUDGET_HOLD}) = {f['ours']:.3f} at gamma = "
                f"{f['gamma']:g}. The authors' TARC-{BUDGET_HOLD} holds at most {BUDGET_HOLD - 1} steps, so its floor is "
                f"{f['authors']:.3f}: " + (f"K = {low:g} lies below it, so the paper's sweep cannot have met that budget "
                f"with their TARC-{BUDGET_HOLD} (the paper does not say which TARC-i its sweep trains)."
                if low < f["authors"] else f"every K of the sweep lies above it.")]
    if s.get("budget_long"):
        out += ["", "### Trained on", "",
                "| K | env steps | seeds | realised ratio (training, last 5 iterations) | error (mean over seeds) | "
                "realised ratio (scenarios) | final lambda | unpenalised | queries / 1000 steps | falls |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        out += [f"| {r['K']:g} | {r['steps']:,} | {r['seeds']} | {r['train_ratio']:.3f} | {100 * r['train_rel_error']:.1f}% "
                f"({'within' if r['within_5pct'] else 'outside'} 5%) | {r['eval_ratio']:.3f} | {r['final_lambda']:.4f} | "
                f"{r['unpenalized_reward']:.2f} | {r['queries_per_1000_steps']:.0f} | {100 * r['fall_fraction']:.0f}% |"
                for r in s["budget_long"]]
        out += ["", "A final lambda above 0 means the budget bound at the end (the policy would query more if free); "
                "at lambda = 0 the realised ratio is the free policy's. Ratio and lambda along training: "
                "`go1_budget_traces.png`."]
        for n in sorted({r["steps"] for r in s["budget_long"]}):
            free = _free_probe(s, n)
            if free:
                out += ["", binding_line([r for r in s["budget_long"] if r["steps"] == n], free["train_ratio"],
                                         f"TARC-{BUDGET_HOLD} at {n:,} env steps")]
    if s.get("probes"):
        out += ["", "## Targeted runs", "",
                "| run | seed | c | env steps | final training return | unpenalised (scenarios) | queries / 1000 steps | falls |",
                "|---|---|---|---|---|---|---|---|"]
        out += [f"| {r['method']} | {r['seed']} | {r['c']:g} | {r['env_steps']:,} | {r['final_train_return']:.3f} | "
                f"{r['unpenalized_reward']:.2f} | {r['queries_per_1000_steps']:.0f} | {100 * r['fall_fraction']:.0f}% |"
                for r in s["probes"]]
        out += [f"| {m} (main, mean of seeds) | - | - | {v['env_steps']:,} | {v['final_train_return']:.3f} | "
                f"{t[m]['unpenalized_reward']['mean']:.2f} | {t[m]['queries_per_1000_steps']['mean']:.0f} | "
                f"{100 * t[m]['fall_fraction']['mean']:.0f}% |" for m, v in s["probe_reference"].items()]
        out += ["", "With c = 0 the hold is free: a TARC-4 that learns like PPO-50Hz here while TARC-4 at c = 0.005 falls "
                "shows that the cost, paid per decision while the clipped task reward is still ~0, drives the collapse."]
        warms = sorted((r for r in s["probes"] if r.get("cost_warmup")),
                       key=lambda r: (r["cost_warmup"], r["seed"], r["env_steps"]))
        warm = warms[0] if warms else None
        free = _free_probe(s)
        if warm and free and warm["fall_fraction"] >= 0.5:
            out += ["", f"Ramping c in from 0 over the first {warm['cost_warmup']:,} env steps ({warm['method']}) does not avoid it: "
                    f"{warm['unpenalized_reward']:.2f} unpenalised, {100 * warm['fall_fraction']:.0f}% falls. Even at c = 0 "
                    f"the robot earns far less than c per decision this early (training episode return "
                    f"{free['final_train_return']:.3f} after {free['env_steps']:,} env steps), so a warm-up would have to "
                    "last until the policy walks: longer runs than this budget."]
        main_tarc = t.get("TARC-4")
        ref = (f" (TARC-4 with the constant c at {s['probe_reference']['TARC-4']['env_steps']:,} steps: "
               f"{main_tarc['unpenalized_reward']['mean']:.2f}, {100 * main_tarc['fall_fraction']['mean']:.0f}% falls)"
               if main_tarc else "")
        for r in warms[1:]:
            out += ["", f"Ramped in over the first {r['cost_warmup']:,} of {r['env_steps']:,} env steps ({r['method']}, "
                    f"seed {r['seed']}): "
                    f"with c paid in full from there, the training episode return goes from {r['return_at_warmup_end']:.3f} "
                    f"to {r['final_train_return']:.3f}; on the scenarios {r['unpenalized_reward']:.2f} unpenalised, "
                    f"{100 * r['fall_fraction']:.0f}% falls, {r['queries_per_1000_steps']:.0f} queries / 1000 steps{ref}."
                    + (_own_chain_reading(r, warms) if r["separate_hold_net"] else "")]
        for r in (r for r in s["probes"] if r["method"] == OWN_HOLD_METHOD):
            shared = next((x for x in s.get("long", []) if x["method"] == "TARC-4" and x["seed"] == r["seed"]), None)
            out += ["", f"With its own hold network ({r['method']}, seed {r['seed']}, c = {r['c']:g} from the start, no "
                    f"warm-up), after {r['env_steps']:,} env steps: {r['unpenalized_reward']:.2f} unpenalised, "
                    f"{100 * r['fall_fraction']:.0f}% falls, {r['queries_per_1000_steps']:.0f} queries / 1000 steps"
                    + (f"; TARC-4 with the shared trunk, the same seed, after {shared['env_steps']:,}: "
                       f"{shared['unpenalized_reward']:.2f}, {100 * shared['fall_fraction']:.0f}% falls" if shared else "")
                    + f". {_own_hold_reading(r, shared)}"]
    if s.get("long"):
        out += ["", "## Longer runs", "",
                "Each longer run trains its main run's seed and settings on to the longer budget (from that run's "
                "checkpoint where it was still on disk, else from the start); the targeted runs of the same length are "
                "listed with them. All scored on the same scenarios.", "",
                "| run | seed | env steps | decisions | final training return | PPO-50Hz's training return at as many "
                "decisions | unpenalised (scenarios) | penalised | queries / 1000 steps | falls | at the main budget: "
                "unpenalised, falls |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in s["long"]:
            f = r["from"]
            then = f"{f['unpenalized_reward']:.2f}, {100 * f['fall_fraction']:.0f}% ({f['env_steps']:,} steps)" if f else "-"
            at = "-" if r["ppo50_return_at_decisions"] is None else f"{r['ppo50_return_at_decisions']:.3f}"
            out.append(f"| {r['method']} | {r['seed']} | {r['env_steps']:,} | {r['decisions'] / 1e6:.2f}M | "
                       f"{r['final_train_return']:.3f} | {at} | "
                       f"{r['unpenalized_reward']:.2f} | {r['penalized_reward']:.2f} | {r['queries_per_1000_steps']:.0f} | "
                       f"{100 * r['fall_fraction']:.0f}% | {then} |")
        out += ["", "Each PPO iteration learns from the same number of decisions, so a TARC-4 that holds ~4 steps gets ~1/4 "
                "of PPO-50Hz's iterations per env step; the decisions columns compare the two at equal PPO data.",
                "", "### Over seeds, at each budget", "",
                "| run | env steps | seed(s) | unpenalised: mean [95% CI] (per seed) | penalised | queries / 1000 steps | "
                "falls |", "|---|---|---|---|---|---|---|"]
        for g in s["long_by_budget"]:
            u = g["unpenalized_reward"]
            band = f" [{u['ci'][0]:.2f}, {u['ci'][1]:.2f}]" if len(g["seeds"]) > 1 else ""
            out.append(f"| {g['method']} | {g['env_steps']:,} | {', '.join(map(str, g['seeds']))} | {u['mean']:.2f}"
                       f"{band} ({', '.join(f'{x:.2f}' for x in u['seeds'])}) | "
                       f"{g['penalized_reward']['mean']:.2f} | {g['queries_per_1000_steps']['mean']:.0f} | "
                       f"{100 * g['fall_fraction']['mean']:.0f}% |")
        ppo20 = next((g for g in s["long_by_budget"] if g["method"] == "PPO-20Hz" and len(g["seeds"]) > 1), None)
        at = lambda g: g["method"] if g["method"].endswith(" steps") else f"{g['method']} ({g['env_steps'] / 1e6:g}M)"  # noqa: E731
        tarcs = [(at(g), g["unpenalized_reward"]["seeds"])
                 for g in s["long_by_budget"] if g["method"].startswith("TARC") and len(g["seeds"]) > 1]
        if ppo20 and tarcs:
            out += ["", _spread_line(tarcs, (f"PPO-20Hz ({ppo20['env_steps'] / 1e6:g}M)",
                                             ppo20["unpenalized_reward"]["seeds"]))]
        out += [""] + claim_lines(s["long_comparisons"], pending_together=True) + [
                "", "Learning curves: `go1_long_curves.png`."]
    if s.get("push_tests"):
        out += ["", "## Push recovery (figure 1)", "",
                "One episode walking straight with one scripted kick (no random pushes); mean control frequency "
                "(1 / hold) in the 5 s before the kick, during it and the first second after, then the next 5 s.", "",
                "| run | env steps | before (Hz) | during (Hz) | after (Hz) | queries | fell |", "|---|---|---|---|---|---|---|"]
        hz = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
        out += [f"| {r['method']} ({r['name']}) | {r['env_steps']:,} | "
                + " | ".join(hz(r["frequency_hz_windows"][k]) for k in ("before", "during", "after"))
                + f" | {r['queries']} | {'at step ' + str(r['episode_length']) if r['fell'] else 'no'} |"
                for r in s["push_tests"]]
        if s.get("push_figure"):
            out += ["", f"Plot (the longest TARC run that stays up, else the longest: {s['push_figure']}): "
                    "`go1_push_recovery.png`. Paper (figure 1): "
                    "TARC raises its control frequency during the push and lowers it again once it has recovered."]
    out += ["", "Learning curves: `go1_learning_curves.png`.", ""]
    (RESULTS / "go1_study.md").write_text("\n".join(out))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.go1_study", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--steps", type=int, default=STEPS, help=f"env steps per run (default: {STEPS:,})")
    r.add_argument("--envs", type=int, default=ENVS, help=f"parallel envs per run (default: {ENVS})")
    r.add_argument("--work", default=DEFAULT_WORK, help="checkpoints / TensorBoard (not committed)")
    r.add_argument("--eval-episodes", type=int, default=EVAL_EPISODES, help="episodes per scenario")
    r.add_argument("--only", default=None, help="comma list of groups (main,budget,probe,long) "
                   "and/or run names (started in the order given, e.g. PPO-50Hz_s1_10M,PPO-50Hz_s2)")
    r.add_argument("--workers", type=int, default=2, help="runs at a time (one CPU each)")
    r.add_argument("--address", default=None, help="a running Ray cluster (default: a local one)")
    sub.add_parser("aggregate")
    st = sub.add_parser("status", help="which runs of the plan are done, under way (from their checkpoints) or not "
                        "started")
    st.add_argument("--steps", type=int, default=STEPS, help=f"env steps of a run without its own (default: {STEPS:,})")
    st.add_argument("--work", default=DEFAULT_WORK, help="checkpoints / TensorBoard (not committed)")
    st.add_argument("--only", default=None, help="comma list of groups and/or run names")
    pt = sub.add_parser("push-test", help="add the push-recovery test to finished runs' records, then aggregate")
    pt.add_argument("--only", required=True, help="comma list of run names whose checkpoints are in --work")
    pt.add_argument("--work", default=DEFAULT_WORK, help="checkpoints / TensorBoard (not committed)")
    args = p.parse_args(argv)
    if args.cmd == "status":
        print_progress(select_runs(plan(), args.only, "go1_study"), lambda r: RUNS / f"{r.name}.json",
                       lambda r: r.steps or args.steps, Path(args.work).expanduser())
        return
    if args.cmd == "push-test":
        add_push_tests([n for n in args.only.split(",") if n], Path(args.work).expanduser())
        args.cmd = "aggregate"
    if args.cmd == "run":
        for name in ("steps", "envs", "eval_episodes", "workers"):
            if getattr(args, name) < 1:
                p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    dispatch(args, run_all, aggregate)


if __name__ == "__main__":
    main()
