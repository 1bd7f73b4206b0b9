"""The paper's RC-car simulation study, reproduced on the CPU (paper section 5, appendix C).

    python -m benchmarks.rccar_study run --study paper --workers 2    # 75M env steps x 2048 cars per run, resumable
    python -m benchmarks.rccar_study aggregate --study paper          # table + plots
    python -m benchmarks.rccar_study status --study paper             # done / under way (env steps, return) / not started
    python -m benchmarks.rccar_study run --steps 2000000 --envs 256   # the small CPU study (``--study cpu``)

Two studies share the code and differ in budget and files: ``cpu`` (the first, small study: 2M env
steps with 256 cars, ``rccar_runs/``, ``rccar_study.md``, ...) and ``paper`` (the paper's 75M env
steps with 2048 cars, ``rccar_paper_runs/``, ``rccar_paper_study.md``, ...). The paper study adds
TARC-3 and TARC-9: the authors' TARC-i floors a duration in [1, i] x dt, so it holds at most i - 1
steps, and our TARC-(i - 1) has their effective range (TARC-4 serves as their TARC-5).

``run`` trains and evaluates every run of the plan, two at a time (one torch thread each); each run
writes its own small JSON into ``benchmarks/results/rccar_runs/`` when it completes, and runs whose
JSON exists (with at least ``--steps``) are skipped, so the command resumes (a run interrupted
mid-training resumes from its checkpoint in the work directory) and a larger ``--steps`` extends
a finished study. The plan (started in the order: seed 0 of 1., then 2. and 3. for seed 0, then the
other seeds of 1. and 2.):

1. the main comparison: PPO-30Hz, PPO-10Hz, PPO-7.5Hz, TARC-4, TARC-5, TARC-10 (c = 0.1; paper study:
   and TARC-3, TARC-9), seeds 0-4;
2. the hard constraint (paper figure 3 on this platform): TARC-5 with budget K in {0.3, 0.4, 0.6, 0.7}
   (seed 0; paper study: seeds 0-4);
3. the soft-constraint sensitivity (appendix C): TARC-4 with c in {0.01, 0.03, 0.3, 1.0}, seed 0
   (c = 0.1 is the main comparison's TARC-4);
4. paper study: targeted probes of the hard constraint (seed 0; TARC-10 at a budget it can meet over
   seeds 0-4), and ablations over seeds 0-4 that tell
   why TARC-4 trails PPO-7.5Hz at the rate it settles at: TARC-4 with its hold pinned at 4
   (``--pin-hold``), TARC-4 whose hold starts at 4 (``--init-hold 4``), TARC-4 whose hold head has its
   own network (``--separate-hold-net``), and TARC-5 / TARC-10 / TARC-3 / TARC-9 with their own hold
   networks, tested for the paper's parity claims as the main TARC-i are (``--only ablation`` starts them; they are last
   in the plan).

``aggregate`` builds the table (per-method mean and bootstrap CI over seeds; TARC-i vs its matched
fixed rate and vs PPO-30Hz with the exact permutation p and TOST at 5 % of the baseline mean; the
settled control frequencies; the throttle-travel ratio vs PPO-30Hz), learning curves, the K plot
and ``rccar_summary.json``, and states how the step budget compares with the paper's 75M.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from benchmarks.study import (binding_line, budget_table, compare, dispatch, equivalence_words, fmt, permutation_words,
                              plot_budget, plot_budget_traces, plot_learning_curves, print_progress, recorded_steps, run_plan,
                              seed_summary, select_runs, write_json)

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_WORK = "~/.cache/tarc/rccar_study"
PAPER_STEPS = 75_000_000
PAPER_ENVS = 2048
SEEDS = (0, 1, 2, 3, 4)
MAIN = (("PPO-30Hz", dict(variant="fixed", rate=30.0)), ("PPO-10Hz", dict(variant="fixed", rate=10.0)),
        ("PPO-7.5Hz", dict(variant="fixed", rate=7.5)), ("TARC-4", dict(variant="tarc", max_hold=4)),
        ("TARC-5", dict(variant="tarc", max_hold=5)), ("TARC-10", dict(variant="tarc", max_hold=10)))
AUTHORS_RANGE = (("TARC-3", dict(variant="tarc", max_hold=3)), ("TARC-9", dict(variant="tarc", max_hold=9)))
"""Our TARC-(i - 1) = the authors' TARC-i (their floored duration never reaches i)."""
AUTHORS_EQUIV = {"TARC-3": "TARC-4", "TARC-4": "TARC-5", "TARC-9": "TARC-10"}
BUDGETS = (0.3, 0.4, 0.6, 0.7)
BUDGET_HOLD = 5
COSTS = (0.01, 0.03, 0.3, 1.0)
COST_HOLD = 4
PROBES = (("TARC-5_c0", "TARC-5 c=0", dict(variant="tarc", max_hold=5, cost=0.0)),
          *((f"TARC-5_K{k:g}_l0.1", f"TARC-5 K={k:g} lambda0=0.1", dict(variant="tarc", max_hold=5, budget=k,
                                                                           lambda0=0.1)) for k in BUDGETS),
          ("TARC-10_c0", "TARC-10 c=0", dict(variant="tarc", max_hold=10, cost=0.0)),
          ("TARC-10_K0.15", "TARC-10 K=0.15", dict(variant="tarc", max_hold=10, budget=0.15)),
          *((f"TARC-10_K0.15_lr{lr:g}", f"TARC-10 K=0.15 dual lr {lr:g}", dict(variant="tarc", max_hold=10, budget=0.15,
                                                                              dual_lr=lr)) for lr in (0.2, 0.5, 1.0)),
          ("TARC-10_K0.25", "TARC-10 K=0.25", dict(variant="tarc", max_hold=10, budget=0.25)))
"""Targeted runs on whether the budget can bind: the query ratio the task reward alone chooses (c = 0); the
budget sweep started from lambda = 0.1 instead of the default 0 (from there the first updates push the policy to
its longest hold, and once lambda is 0 the task reward's weak pull does not bring it back up to K); and a budget
below TARC-10's free ratio (K = 0.15), with the default dual step size and with 4x, 10x and 20x it. K = 0.15 lies
2.3% below TARC-10's lowest reachable ratio, (1 - 0.9) / (1 - 0.9^10) = 0.1535 (every decision held 10 steps), so
it cannot be met: the larger steps show how close dual ascent brings the ratio to that floor in the run's some 31
dual updates. K = 0.25 is a budget TARC-10 can meet, between that floor and its free ratio (0.367 at c = 0)."""

REPEATED_PROBES = ("TARC-10_K0.25",)
"""Probes whose reading is a claim of the paper's (a budget TARC-10 can meet is tracked within 5%), so they
run over the main seeds like the TARC-5 sweep; their seeds 1-4 come last in the plan."""


MATCHED = {"TARC-4": "PPO-10Hz", "TARC-5": "PPO-7.5Hz", "TARC-10": "PPO-7.5Hz", "TARC-3": "PPO-10Hz",
           "TARC-9": "PPO-7.5Hz"}
"""Matched fixed rates: the paper pairs TARC-4 with 10 Hz and TARC-5 with 7.5 Hz (appendix C); TARC-10
(paper: ~4 Hz) has no slower baseline, so it is compared with the slowest one, 7.5 Hz; TARC-3 and TARC-9 (the
authors' TARC-4 and TARC-10 ranges) like the runs they stand for."""

class Ablation(NamedTuple):
    """A targeted run, over the main seeds, that removes one part of a TARC-i: read against the TARC-i
    (``free``) and the fixed rate it settles at or is matched with (``fixed``). ``about`` says what it keeps and
    changes (the note's lead), ``like_fixed`` / ``like_free`` what it means when it scores like the one and not the
    other; ``also`` names further baselines it is tested against for the paper's parity claims (TOST)."""

    name: str
    method: str
    cfg: dict[str, Any]
    free: str
    fixed: str
    about: str
    like_fixed: str
    like_free: str
    also: tuple = ()


ABLATIONS = (Ablation("TARC-4-pinned", "TARC-4 pinned", dict(variant="tarc", max_hold=4, pin_hold=True),
                      "TARC-4", "PPO-7.5Hz",
                      "keeps TARC-4's time feature, query cost and per-decision returns and holds every decision for 4 "
                      "steps (`--pin-hold`, no duration head)",
                      "choosing the hold (its exploration and entropy) is what costs the reward",
                      "the rest of the formulation (time feature, query cost) costs the reward, not choosing the hold"),
             Ablation("TARC-4-init4", "TARC-4 from hold 4", dict(variant="tarc", max_hold=4, init_hold=4),
                      "TARC-4", "PPO-7.5Hz",
                      "is TARC-4 whose duration head starts on hold 4 with probability 0.9 instead of near-uniform "
                      "(`--init-hold 4`), free to choose from there",
                      "the early transient of the hold (from near-uniform to 4 while the query cost outweighs the task "
                      "reward, with PPO's joint ratio clipped more often) is what costs the reward",
                      "starting the hold where TARC-4 ends does not recover the reward: the early transient is not the "
                      "cause"),
             Ablation("TARC-4-ownhold", "TARC-4, own hold network", dict(variant="tarc", max_hold=4, separate_hold_net=True),
                      "TARC-4", "PPO-7.5Hz",
                      "is TARC-4 whose duration head has its own network of the policy's sizes instead of sharing the "
                      "action head's trunk (`--separate-hold-net`), so the hold's surrogate and entropy gradients never "
                      "reach the action's features",
                      "the shared trunk is what costs the reward: the hold's gradients disturb the action's features",
                      "separate networks do not recover the reward: the cost lies in sampling the hold (or its entropy "
                      "term), not in features shared with the action", ("PPO-10Hz", "PPO-30Hz")),
             *(Ablation(f"TARC-{i}-ownhold", f"TARC-{i}, own hold network",
                        dict(variant="tarc", max_hold=i, separate_hold_net=True), f"TARC-{i}", MATCHED[f"TARC-{i}"],
                        f"is TARC-{i} with the hold head's own network (`--separate-hold-net`), as TARC-4's ablation: "
                        "whether what that recovers at TARC-4 carries to the other ranges, and the paper's parity claims "
                        "(its matched rate, PPO-30Hz) with it",
                        "with its own hold network it reaches the matched fixed rate: the shared trunk is what costs the "
                        f"reward at TARC-{i} too",
                        f"separate networks do not recover TARC-{i}'s deficit", ("PPO-30Hz",)) for i in (5, 10, 3, 9)))
"""TARC-4 settles at 7.5 Hz, always its longest hold, yet trails PPO-7.5Hz at that rate. Pinned at 4: if it scores
like PPO-7.5Hz, learning the hold costs the reward; if like TARC-4, the rest of the formulation does (the time
feature, the query cost). Started at hold 4: whether the cost is the hold's early transient (its first ~10M env
steps, while c dominates the reward) rather than choosing a hold at all. Own hold network: whether the cost is the
hold head's gradients in the trunk it shares with the action head; TARC-5 and TARC-10 with their own hold networks
carry that to the other ranges, and TARC-3 and TARC-9 to the authors' effective ranges, each against its matched
rate and PPO-30Hz (the paper's parity claims)."""
PAPER_FREQ = {"TARC-4": 10.0, "TARC-5": 7.5, "TARC-10": 4.0}
PAPER_TRAVEL_REDUCTION = 0.21
TRAIN_SET_SEED = 777
EVAL_SETS = {"eval": "evaluation starts (nominal pose +- 0.1 m, +- 0.1 pi, randomised car; the paper's)",
             "eval_train_starts": "training-start distribution (x in [1, 3], y in [-2.3, 1.5], any heading)"}
SET_NAMES = {"eval": "evaluation starts", "eval_train_starts": "training starts"}
METRICS = ("penalized_reward", "unpenalized_reward", "control_frequency_hz", "queries_per_episode",
           "throttle_travel", "parked_fraction", "discounted_query_ratio")


@dataclass(frozen=True)
class Study:
    """One study: its default budget, the parts of its plan, and where its runs and outputs live."""

    name: str
    prefix: str                     # file prefix in benchmarks/results: <prefix>_runs/, <prefix>_study.md, ...
    steps: int                      # default env steps per run
    envs: int                       # default parallel cars
    budget_seeds: tuple[int, ...]   # seeds of the hard-constraint sweep
    methods: tuple                  # the main comparison's (method, config) pairs
    work_subdir: str = ""           # its checkpoints' folder below --work
    probes: tuple = ()              # targeted runs, seed 0 (PROBES; REPEATED_PROBES over SEEDS)
    ablations: tuple = ()           # targeted runs over the seeds (ABLATIONS)

    @property
    def runs(self) -> Path:
        return RESULTS / f"{self.prefix}_runs"

    def out(self, suffix: str) -> Path:
        """An aggregate output: ``study.md``, ``summary.json``, ``learning_curves.png``, ``budget.png``,
        ``budget_traces.png``."""
        return RESULTS / f"{self.prefix}_{suffix}"


STUDIES = {
    "cpu": Study("cpu", "rccar", 3_000_000, 256, (0,), MAIN),
    "paper": Study("paper", "rccar_paper", PAPER_STEPS, PAPER_ENVS, SEEDS, MAIN + AUTHORS_RANGE, "paper", PROBES,
                   ABLATIONS),
}


@dataclass(frozen=True)
class Run:
    name: str      # file stem, e.g. "TARC-4_s0", "TARC-5_K0.6_s0", "TARC-4_c0.3_s0"
    method: str    # table row, e.g. "TARC-4"
    group: str     # "main" | "budget" | "cost" | "probe"
    seed: int
    cfg: dict[str, Any]


def plan(study: Study) -> list[Run]:
    """All runs, in the order they are started. The small study: seeds 0-2 of the main comparison, the
    budget and cost studies, then seeds 3-4. The paper study, whose runs are long: seed 0 of every
    method, the budget and cost sweeps and the probes at seed 0, then seed by seed the rest (a study cut
    short still has every part), and last the other seeds of the repeated probes."""
    main = [Run(f"{m}_s{s}", m, "main", s, {**kw, "seed": s}) for s in SEEDS for m, kw in study.methods]
    budget = [Run(f"TARC-{BUDGET_HOLD}_K{k:g}_s{s}", f"TARC-{BUDGET_HOLD} K={k:g}", "budget", s,
                  dict(variant="tarc", max_hold=BUDGET_HOLD, budget=k, seed=s)) for s in study.budget_seeds
              for k in BUDGETS]
    cost = [Run(f"TARC-{COST_HOLD}_c{c:g}_s0", f"TARC-{COST_HOLD} c={c:g}", "cost", 0,
                dict(variant="tarc", max_hold=COST_HOLD, cost=c, seed=0)) for c in COSTS]
    probe = [Run(f"{name}_s0", method, "probe", 0, {**kw, "seed": 0}) for name, method, kw in study.probes]
    repeated = [Run(f"{name}_s{s}", method, "probe", s, {**kw, "seed": s}) for s in SEEDS[1:]
                for name, method, kw in study.probes if name in REPEATED_PROBES]
    ablation = [Run(f"{a.name}_s{s}", a.method, "ablation", s, {**a.cfg, "seed": s}) for s in SEEDS
                for a in study.ablations]
    first = (1 if study.name == "paper" else 3) * len(study.methods)
    seed0 = [r for r in budget if r.seed == 0]
    return (main[:first] + seed0 + cost + probe + main[first:] + [r for r in budget if r.seed != 0] + ablation
            + repeated)


def _done(run: Run, steps: int, study: Study) -> bool:
    """A run is done when its JSON exists with at least ``steps`` env steps (a larger ``--steps``
    extends finished runs from their checkpoints)."""
    done = recorded_steps(study.runs / f"{run.name}.json")
    return done is not None and done >= steps


# --- running ------------------------------------------------------------------------------------------

def run_one(run: Run, steps: int, envs: int, work: Path, eval_episodes: int, plot: bool,
            study: Study) -> dict[str, Any]:
    """Train (or resume) one run, evaluate it and write ``<study runs>/<name>.json``."""
    from robots.common.run import train
    from robots.rccar import SPEC
    from robots.rccar.config import RCCarTrainConfig
    from robots.rccar.eval import evaluate, plot_episode

    cfg = RCCarTrainConfig(steps=steps, num_envs=envs, **run.cfg)
    out = work / run.name
    resume = (out / "checkpoint.pt").is_file()
    t0 = time.time()
    summary = train(SPEC, cfg, out, resume=resume, progress=False)
    train_s = time.time() - t0
    res = evaluate(out, episodes=eval_episodes)
    trace = res.pop("trace")
    extra = {key: how(out, eval_episodes) for key, (which, how) in EXTRA_EVALS.items() if which(cfg.to_dict())}
    record = {
        "name": run.name, "method": run.method, "group": run.group, "seed": run.seed, "label": cfg.label,
        "config": cfg.to_dict(), "train": {"env_steps": summary["env_steps"],
                                          "wall_time_s": summary["curve"][-1].get("wall_time", train_s),
                                          "curve": summary["curve"]},
        "eval": res, **extra, "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    study.runs.mkdir(parents=True, exist_ok=True)
    if plot and run.seed == 0:
        res["trace"] = trace
        record["plot"] = str(plot_episode(res, study.runs / f"{run.name}.png").relative_to(RESULTS.parent))
        res.pop("trace")
    res.pop("checkpoint", None)
    write_json(study.runs / f"{run.name}.json", record)
    return record


def eval_train_starts(run_dir: Path, episodes: int) -> dict[str, Any]:
    """The same metrics on a fixed set of starts from the training distribution (any heading, wide
    region), where a policy that has not yet learnt the 180-degree drift still earns reward."""
    return _eval_summary(run_dir, episodes, starts="train", seed=TRAIN_SET_SEED)


def eval_sampled(run_dir: Path, episodes: int) -> dict[str, Any]:
    """The training starts with the policy's holds and actions sampled, as in training, instead of its
    mode: the policy and start distribution whose query ratio dual ascent holds at K (eq. 1), measured on
    whole first episodes."""
    return _eval_summary(run_dir, episodes, starts="train", seed=TRAIN_SET_SEED, deterministic=False)


def _eval_summary(run_dir: Path, episodes: int, **kw: Any) -> dict[str, Any]:
    from robots.rccar.eval import evaluate

    res = evaluate(run_dir, episodes=episodes, keep_traces=False, **kw)
    return {k: v for k, v in res.items() if k not in ("per_episode", "checkpoint")}


EXTRA_EVALS = {"eval_train_starts": (lambda cfg: True, eval_train_starts),
               "eval_sampled": (lambda cfg: cfg.get("budget") is not None, eval_sampled)}
"""A run record's evaluations beside ``eval``: (which runs get it, from their config; how)."""


def run_all(args) -> None:
    """Every run of the plan not yet done, ``--workers`` at a time on Ray (``--address``: a running cluster)."""
    study = STUDIES[args.study]
    work = Path(args.work).expanduser() / study.work_subdir
    steps, envs = args.steps or study.steps, args.envs or study.envs
    runs = select_runs(plan(study), args.only, "rccar_study")

    def describe(rec: dict[str, Any]) -> str:
        ev = rec["eval"]
        return (f"unpenalised {ev['unpenalized_reward']:.1f}, {ev['control_frequency_hz']:.2f} Hz, "
                f"parked {100 * ev['parked_fraction']:.0f}%")

    run_plan(runs, lambda r: run_one(r, steps, envs, work, args.eval_episodes, plot=not args.no_plot, study=study),
             lambda r: _done(r, steps, study), describe, workers=args.workers, address=args.address)


# --- aggregation --------------------------------------------------------------------------------------

def load_records(study: Study) -> list[dict[str, Any]]:
    """Every committed run record of ``study``, by file name."""
    return [json.loads(p.read_text()) for p in sorted(study.runs.glob("*.json"))]


def _fill_extra_evals(recs: list[dict[str, Any]], work: Path, episodes: int, study: Study) -> None:
    """Add the evaluations of :data:`EXTRA_EVALS` to run records made before they existed (from the runs'
    checkpoints, where these are still in the work directory)."""
    for r in recs:
        missing = [key for key, (which, _) in EXTRA_EVALS.items() if key not in r and which(r["config"])]
        if missing and (work / r["name"] / "checkpoint.pt").is_file():
            for key in missing:
                r[key] = EXTRA_EVALS[key][1](work / r["name"], episodes)
            (study.runs / f"{r['name']}.json").write_text(json.dumps(r, indent=1, allow_nan=True))


def _probe_comparisons(recs: list[dict[str, Any]]) -> dict[str, Any]:
    """Each repeated probe's unpenalised reward on the training starts against its TARC-i's matched fixed rate,
    PPO-30Hz and the TARC-i itself at c = 0.1 (the main comparison's runs), as the main TARC-i are tested."""
    out = {}
    for name in REPEATED_PROBES:
        runs = [r for r in recs if r["group"] == "probe" and r["name"].rsplit("_s", 1)[0] == name]
        if not runs:
            continue
        tarc = f"TARC-{runs[0]['config']['max_hold']}"
        reward = lambda rs: [r["eval_train_starts"]["unpenalized_reward"] for r in rs]  # noqa: E731
        mine = reward(runs)
        hz = [r["eval_train_starts"]["control_frequency_hz"] for r in runs]
        at = {"mean": sum(mine) / len(mine), "control_frequency_hz": sum(hz) / len(hz)}
        for base in (MATCHED[tarc], "PPO-30Hz", tarc):
            label = f"{tarc} (c = 0.1)" if base == tarc else base
            others = [r for r in recs if r["group"] == "main" and r["method"] == base]
            out[f"{runs[0]['method']} vs {label}"] = {**at, **compare(mine, reward(others))}
    return out


def _method_stats(main: list[dict[str, Any]], key: str, study: Study) -> dict[str, Any]:
    """Per-method table, TARC-vs-baseline tests, travel ratios and settled frequencies on one eval set."""
    import numpy as np

    main = [r for r in main if key in r]
    methods = [m for m, _ in study.methods if any(r["method"] == m for r in main)]
    per = {m: {k: [r[key][k] for r in main if r["method"] == m] for k in METRICS} for m in methods}
    table = {m: {k: seed_summary(v) for k, v in per[m].items()} for m in methods}
    comparisons: dict[str, Any] = {}
    for t, base in MATCHED.items():
        for b in (base, "PPO-30Hz"):
            if t in per and b in per:
                comparisons[f"{t} vs {b}"] = {k: compare(per[t][k], per[b][k])
                                              for k in ("unpenalized_reward", "penalized_reward", "throttle_travel")}
    travel = {}
    if "PPO-30Hz" in per:
        ref = float(np.mean(per["PPO-30Hz"]["throttle_travel"]))
        travel = {m: float(np.mean(per[m]["throttle_travel"])) / ref if ref > 0 else math.nan for m in methods}
    settled = {m: {"measured_hz": table[m]["control_frequency_hz"]["mean"], "ci": table[m]["control_frequency_hz"]["ci"],
                   "paper_hz": PAPER_FREQ.get(m), "f_min_hz": 30.0 / int(m.split("-")[1]), "max_hold": int(m.split("-")[1]),
                   "as_authors": AUTHORS_EQUIV.get(m), "paper_hz_as_authors": PAPER_FREQ.get(AUTHORS_EQUIV.get(m))}
               for m in methods if m.startswith("TARC")}
    return {"description": EVAL_SETS[key], "methods": methods, "table": table, "comparisons": comparisons,
            "throttle_travel_ratio_vs_ppo30": travel, "settled_frequency": settled}


def aggregate(args) -> dict[str, Any]:
    import numpy as np

    from robots.rccar.config import RCCarTrainConfig, make_ppo_config
    from tarc_core.smdp import lowest_query_ratio

    study = STUDIES[args.study]
    recs = load_records(study)
    if not recs:
        raise SystemExit(f"rccar_study: no run results in {study.runs}; run `python -m benchmarks.rccar_study run "
                         f"--study {study.name}` first")
    _fill_extra_evals(recs, Path(args.work).expanduser() / study.work_subdir, args.eval_episodes, study)
    main = [r for r in recs if r["group"] == "main"]
    sets = {key: _method_stats(main, key, study) for key in EVAL_SETS}
    budget = [r for r in recs if r["group"] == "budget"]
    per_run = [{"K": r["config"]["budget"], "eval_ratio": r["eval"]["discounted_query_ratio"],
                "train_ratio": float(np.mean([c["query_ratio"] for c in r["train"]["curve"][-5:]])),
                "final_lambda": r["train"]["curve"][-1]["cost"],
                "unpenalized_reward": r["eval"]["unpenalized_reward"],
                "unpenalized_reward_train_starts": r.get("eval_train_starts", {}).get("unpenalized_reward"),
                "control_frequency_hz": r["eval"]["control_frequency_hz"]} for r in budget]
    budget_rows = budget_table(per_run)
    for row in budget_rows:  # only where a checkpoint was still there to evaluate (see _fill_extra_evals)
        sampled = [r["eval_sampled"]["discounted_query_ratio"] for r in budget
                   if r["config"]["budget"] == row["K"] and "eval_sampled" in r]
        row["eval_sampled_ratio"], row["eval_sampled_seeds"] = (float(np.mean(sampled)) if sampled else None), len(sampled)
    cost_runs = [r for r in recs if r["group"] == "cost"]
    main_c = [r for r in main if r["method"] == f"TARC-{COST_HOLD}" and r["seed"] == 0]
    cost_rows = sorted([{"c": r["config"]["cost"], "unpenalized_reward": r["eval"]["unpenalized_reward"],
                         "unpenalized_reward_train_starts": r.get("eval_train_starts", {}).get("unpenalized_reward"),
                         "penalized_reward": r["eval"]["penalized_reward"],
                         "control_frequency_hz": r["eval"]["control_frequency_hz"]} for r in cost_runs + main_c],
                       key=lambda x: x["c"])
    per_probe = [{"method": r["method"], "c": r["config"]["cost"], "K": r["config"]["budget"],
                  "lambda0": r["config"].get("lambda0", 0.0),
                  "lowest_ratio": lowest_query_ratio(r["config"]["max_hold"],
                                                     make_ppo_config(RCCarTrainConfig(**r["config"])).gamma),
                  "train_ratio": float(np.mean([c["query_ratio"] for c in r["train"]["curve"][-5:]])),
                  "eval_ratio": r["eval"]["discounted_query_ratio"],
                  "eval_ratio_train_starts": r.get("eval_train_starts", {}).get("discounted_query_ratio"),
                  "eval_sampled_ratio": r.get("eval_sampled", {}).get("discounted_query_ratio"),
                  "final_cost": r["train"]["curve"][-1]["cost"],
                  "control_frequency_hz": r["eval"]["control_frequency_hz"],
                  "unpenalized_reward": r["eval"]["unpenalized_reward"],
                  "unpenalized_reward_train_starts": r.get("eval_train_starts", {}).get("unpenalized_reward")}
                 for r in recs if r["group"] == "probe"]
    probe_rows = budget_table(per_probe, by="method")
    steps = sorted({r["config"]["steps"] for r in recs})
    envs = sorted({r["config"]["num_envs"] for r in recs})
    wall = [r["train"]["wall_time_s"] for r in recs]
    budget_note = (f"step budget: {', '.join(f'{s:,}' for s in steps)} env steps per run with {', '.join(map(str, envs))} "
                   f"parallel cars = {steps[0] / PAPER_STEPS:.1%} of the paper's {PAPER_STEPS:,} steps with {PAPER_ENVS} "
                   f"cars (training wall-clock per run {np.min(wall):.0f}-{np.max(wall):.0f} s on 1 CPU thread, shared machine)")
    iterations = {m: float(np.mean([len(r["train"]["curve"]) for r in main if r["method"] == m]))
                  for m, _ in study.methods if any(r["method"] == m for r in main)}
    summary = {"eval_sets": sets, "budget_study": budget_rows, "cost_sweep": cost_rows, "probes": probe_rows,
               "probe_comparisons": _probe_comparisons(recs), "ablations": _ablations(recs, study),
               "ppo_iterations": iterations,
               "budget_note": budget_note, "runs": len(recs), "steps_per_run": steps, "envs": envs,
               "paper": {"steps": PAPER_STEPS, "envs": PAPER_ENVS, "settled_hz": PAPER_FREQ,
                         "throttle_travel_reduction_hw": PAPER_TRAVEL_REDUCTION}}
    study.out("summary.json").write_text(json.dumps(summary, indent=1, allow_nan=True))
    _plot_curves(recs, study)
    _plot_budget(budget_rows, sets["eval_train_starts"]["table"].get("PPO-30Hz"), study)
    plot_budget_traces({f"K={k:g}": (k, [r["train"]["curve"] for r in budget if r["config"]["budget"] == k])
                        for k in sorted({r["config"]["budget"] for r in budget})},
                       f"RC car TARC-{BUDGET_HOLD}: realised query ratio and lambda during training (eq. 4)",
                       study.out("budget_traces.png"))
    _print(summary)
    _write_note(summary, study)
    return summary


def _ablations(recs: list[dict[str, Any]], study: Study) -> list[dict[str, Any]]:
    """Each ablation with its TARC-i and fixed rate, on both evaluation sets: per-method unpenalised reward and
    control rate over seeds, and the ablation against each of the two (difference, CI, permutation p, TOST)."""
    out = []
    for a in study.ablations:
        if not any(r["method"] == a.method for r in recs):
            continue
        sets = {}
        for key in EVAL_SETS:
            runs = {m: [r[key] for r in recs if r["method"] == m and r["group"] in ("main", "ablation") and key in r]
                    for m in (a.method, a.free, a.fixed, *a.also)}
            reward = {m: [e["unpenalized_reward"] for e in v] for m, v in runs.items()}
            sets[key] = {"table": {m: {k: seed_summary([e[k] for e in v]) if v else None
                                       for k in ("unpenalized_reward", "control_frequency_hz", "throttle_travel")}
                                   for m, v in runs.items()},
                         "comparisons": {f"{a.method} vs {b}": compare(reward[a.method], reward[b])
                                         for b in (a.fixed, a.free, *a.also)}}
        out.append({"method": a.method, "free": a.free, "fixed": a.fixed, "also": list(a.also), "config": a.cfg,
                    "sets": sets,
                    "about": a.about, "like_fixed": a.like_fixed, "like_free": a.like_free,
                    "free_settles": [_settles(r, a.cfg["max_hold"]) for r in recs
                                     if r["method"] == a.free and r["group"] == "main"],
                    "settles": [] if a.cfg.get("pin_hold") else [_settles(r, a.cfg["max_hold"]) for r in recs
                                                                 if r["method"] == a.method]})
    return out


def _settles(rec: dict[str, Any], hold: int) -> dict[str, Any]:
    """When a run's sampled training holds reach ``hold`` for good: the first PPO iteration from which its
    training query rate stays within 1 % of 1000 / hold per 1000 env steps (None if it never does)."""
    curve = rec["train"]["curve"]
    bound = 1.01 * 1000.0 / hold
    late = [i for i, c in enumerate(curve) if c["queries_per_1000_steps"] > bound]
    first = late[-1] + 1 if late else 0
    at = curve[first] if first < len(curve) else None
    return {"seed": rec["seed"], "iteration": first + 1 if at else None, "iterations": len(curve),
            "env_steps": at["env_steps"] if at else None}


def _settle_line(a: dict[str, Any]) -> list[str]:
    """How long the free TARC-i samples holds shorter than its longest in training (from its learning curves)."""
    hold = a["config"]["max_hold"]

    def span(rows: list[dict[str, Any]]) -> str | None:
        st = [x for x in rows if x["iteration"]]
        if not st:
            return None
        its, steps = [x["iteration"] for x in st], [x["env_steps"] / 1e6 for x in st]
        if len(st) == 1:
            return f"from PPO iteration {its[0]} of {st[0]['iterations']} ({steps[0]:.1f}M env steps, 1 seed) on"
        return (f"from PPO iteration {min(its)}-{max(its)} of {st[0]['iterations']} ({min(steps):.1f}M-{max(steps):.1f}M "
                f"env steps, {len(st)} seeds) on")

    free, own = span(a["free_settles"]), span(a.get("settles", []))
    if not free:
        return []
    line = (f"In training, {a['free']}'s sampled holds are its longest for good (queries within 1% of {1000 / hold:g} "
            f"per 1000 env steps) {free}")
    if a["config"].get("pin_hold"):
        line += (f": from there it acts as {a['method']} does (the same holds, time feature and query cost), so the two "
                 "differ in those first iterations and in the duration head's share of the network and of the loss.")
    else:
        line += f"; {a['method']}'s {own}." if own else "."
    return [line, ""]


def _parity(a: dict[str, Any], st: dict[str, Any]) -> str:
    """The paper's claims for an ablation tested against further baselines, on one evaluation set: TOST at 5 % of
    the mean of its fixed rate and of each further baseline, and its throttle travel against PPO-30Hz's (ratio of
    means). Ablations without further baselines are not read for parity."""
    said = []
    for b in ([a["fixed"], *a["also"]] if a["also"] else []):
        c = st["comparisons"].get(f"{a['method']} vs {b}", {})
        if "tost_p" in c:
            said.append(f"against {b}, {equivalence_words(c)} (TOST p = {c['tost_p']:.3f})")
    own, ref = (st["table"].get(m, {}).get("throttle_travel") for m in (a["method"], "PPO-30Hz"))
    if "PPO-30Hz" in a["also"] and own and ref and ref["mean"] > 0:
        said.append(f"throttle travel {own['mean'] / ref['mean']:.2f} of PPO-30Hz's (paper, hardware: "
                    f"{1 - PAPER_TRAVEL_REDUCTION:.2f})")
    return f" Parity: {'; '.join(said)}." if said else ""


def _ablation_reading(a: dict[str, Any], key: str) -> str:
    """What the ablation says on one evaluation set, from its two permutation tests (p < 0.05)."""
    c = a["sets"][key]["comparisons"]
    vs_fixed, vs_free = c[f"{a['method']} vs {a['fixed']}"], c[f"{a['method']} vs {a['free']}"]
    if "permutation_p" not in vs_fixed or "permutation_p" not in vs_free:
        return "each of the three needs >= 2 seeds for a test"
    from tarc_core.stats import permutation_p_floor

    # below the exact test's smallest attainable p, "no difference" says nothing
    short = [f"{b} ({c['n'][0]} against {c['n'][1]} seeds: p >= {floor:.2f})"
             for b, c in ((a["fixed"], vs_fixed), (a["free"], vs_free))
             if (floor := permutation_p_floor(*c["n"])) >= 0.05]
    if short:
        return f"too few seeds for a test at 5% against {' and '.join(short)}: undecided"
    like_fixed, like_free = vs_fixed["permutation_p"] >= 0.05, vs_free["permutation_p"] >= 0.05
    # the lead texts assume the free TARC-i below the fixed rate and the change in between or at one of them
    if like_fixed and not like_free:
        if vs_free["delta"] < 0:
            return f"it scores below {a['free']} and, at these seeds, not differently from {a['fixed']}"
        return f"it scores like {a['fixed']} and differs from {a['free']}: {a['like_fixed']}"
    if like_free and not like_fixed:
        if vs_fixed["delta"] > 0:
            return f"it scores above {a['fixed']} and, at these seeds, not differently from {a['free']}"
        return f"it scores like {a['free']} and differs from {a['fixed']}: {a['like_free']}"
    if not like_fixed and not like_free:
        above_fixed, above_free = vs_fixed["delta"] > 0, vs_free["delta"] > 0
        if above_fixed and above_free:
            return (f"it scores above both {a['fixed']} and {a['free']}: {a['like_fixed']}, and with the change the TARC-i "
                    f"does better than {a['fixed']}")
        if not above_fixed and not above_free:
            return f"it scores below both {a['fixed']} and {a['free']}: the change itself costs reward"
        return f"it lies between {a['free']} and {a['fixed']}: it recovers part of the difference, both parts matter"
    return f"it differs from neither {a['fixed']} nor {a['free']} at these seeds: undecided"


def _claims(st: dict[str, Any]) -> list[str]:
    """The paper's RC-car simulation claims, checked one by one against one evaluation set."""
    lines = []
    for m, f in st["settled_frequency"].items():
        at_min = abs(f["measured_hz"] - f["f_min_hz"]) < 0.05 * f["f_min_hz"]
        lines.append(f"- **{m} settles at {f['measured_hz']:.2f} Hz** (CI {fmt(f['ci'][0])}-{fmt(f['ci'][1])}); "
                     f"paper: {_paper_hz(f)}. "
                     + ("It sits at its lower bound f_max / i = " f"{f['f_min_hz']:g} Hz (always the longest hold)."
                        if at_min else f"Lower bound f_max / i = {f['f_min_hz']:g} Hz."))
    for name, c in st["comparisons"].items():
        u = c["unpenalized_reward"]
        if "delta" not in u:
            continue
        diff = permutation_words(u["permutation_p"], *u["n"])
        lines.append(f"- **{name}**, unpenalised reward: delta {u['delta']:+.2f} (bootstrap CI {u['delta_ci'][0]:+.2f} to "
                     f"{u['delta_ci'][1]:+.2f}), permutation p = {u['permutation_p']:.3f} ({diff}), TOST p = "
                     f"{u['tost_p']:.3f}: {equivalence_words(u)}. Paper: comparable reward for the matched pairs.")
    tr = st["throttle_travel_ratio_vs_ppo30"]
    if tr:
        parts = ", ".join(f"{m} {v:.2f}" for m, v in tr.items() if m.startswith("TARC"))
        lines.append(f"- **Throttle travel vs PPO-30Hz**: {parts} (ratio of means; paper, on hardware: TARC-4 0.79, "
                     f"i.e. 21% less).")
    return lines


def _paper_hz(f: dict[str, Any]) -> str:
    """The paper's settled rate for a TARC-i, for its own i and as the authors' TARC-(i + 1), whose floored
    duration holds 1..i steps like our TARC-i."""
    parts = [f"~{f['paper_hz']:g} Hz"] if f.get("paper_hz") else []
    if f.get("paper_hz_as_authors"):
        parts.append(f"~{f['paper_hz_as_authors']:g} Hz as {f['as_authors']} (the same holds, 1..{f['max_hold']})")
    return ", ".join(parts) or "n/a"


def _reading_rates(s: dict[str, Any]) -> list[str]:
    """Statements about the settled rates and the throttle travel that the measured numbers support."""
    st = s["eval_sets"]["eval"]
    lines = []
    sf = st["settled_frequency"]
    if sf and all(abs(f["measured_hz"] - f["f_min_hz"]) < 0.05 * f["f_min_hz"] for f in sf.values()):
        lines.append("- **Settled frequency.** Every TARC-i sits at its lower bound f_max / i: with c = 0.1 per query the "
                     "policies move to the longest hold within a few iterations (the learning curves' query rate), before "
                     "the task reward pays for faster correction; the paper's converged TARC-i settle above f_min "
                     "(TARC-4 ~10 Hz rather than 7.5 Hz).")
    elif sf:
        lines.append("- **Settled frequency.** " + "; ".join(f"{m} {f['measured_hz']:.2f} Hz (f_min {f['f_min_hz']:g} Hz, "
                                                               f"paper {_paper_hz(f)})" for m, f in sf.items()) + ".")
    tt = s["eval_sets"]["eval_train_starts"]["table"]
    if "TARC-4" in tt and "PPO-7.5Hz" in tt:
        from tarc_core.stats import permutation_test

        a, c = tt["TARC-4"]["unpenalized_reward"], tt["PPO-7.5Hz"]["unpenalized_reward"]
        p = permutation_test(a["seeds"], c["seeds"]) if min(len(a["seeds"]), len(c["seeds"])) >= 2 else math.nan
        it = s.get("ppo_iterations", {})
        short = s["steps_per_run"][0] < PAPER_STEPS
        why = ("this early, learning the duration head and paying c per query costs TARC reward, so the paper's parity "
               "with the matched fixed rate is not reproduced at this budget" if short else
               ("parity needs more seeds for a test" if math.isnan(p) else
                permutation_words(p, len(a["seeds"]), len(c["seeds"]))))
        lines.append(f"- **Same rate, same iterations.** TARC-4 runs at 7.5 Hz like PPO-7.5Hz and gets as many PPO "
                     f"iterations ({it.get('TARC-4', 0):.0f} vs {it.get('PPO-7.5Hz', 0):.0f}); on the training starts it "
                     f"reaches {a['mean']:.1f} against {c['mean']:.1f} (permutation p = {p:.3f}): {why}.")
    b = s.get("budget_study") or []
    free = next((r for r in s.get("probes", []) if r["method"] == f"TARC-{BUDGET_HOLD} c=0"), None)
    if b and all(r["train_ratio"] < r["K"] for r in b):
        n_it = round(s["ppo_iterations"].get(f"TARC-{BUDGET_HOLD}", 0)) or "few"
        reason = (f"with c = 0, TARC-{BUDGET_HOLD} queries at a ratio of {free['train_ratio']:.3f} (training), "
                  + ("below every K of the sweep, so none of them can bind" if free["train_ratio"] < min(r["K"] for r in b)
                     else "so the budgets below it should bind") if free else
                  "a policy that gains nothing from querying more often keeps its ratio near the longest hold's")
        tracked = any(r["within_5pct"] for r in b)
        lines.append(f"- **Hard constraint.** In every budget run the realised ratio stays below K (the inequality of "
                     f"eq. 1 holds with slack) instead of tracking it: over ~{n_it} dual updates lambda falls (to 0 for "
                     f"K >= 0.6); {reason}." + ("" if tracked else " The paper's tracking (within 5%, shown on the Go1) "
                                               "needs a task whose reward pays for querying more than K."))
    if b and free:
        lines.append(binding_line(b, free["train_ratio"], f"TARC-{BUDGET_HOLD}"))
    started = [r for r in s.get("probes", []) if r["K"] is not None and r["lambda0"] > 0]
    if started:
        runs = []
        for r in started:
            err = abs(r["train_ratio"] - r["K"]) / r["K"]
            runs.append(f"K = {r['K']:g}: {r['train_ratio']:.3f} ({100 * err:.1f}% from K)")
        lines.append(f"- **Started from lambda = {started[0]['lambda0']:g}** instead of 0, the same budgets realise "
                     f"{'; '.join(runs)} in training. From there the first iterations push the policy to its longest "
                     "hold, lambda soon reaches 0, and the weak pull of the task reward does not bring the ratio back "
                     "up to K; from lambda = 0 the ratio comes down to K from the free policy's and dual ascent holds "
                     "it there.")
    tr = {m: v for m, v in st["throttle_travel_ratio_vs_ppo30"].items() if m.startswith("TARC")}
    if tr and max(tr.values()) < 0.5:
        lines.append("- **Throttle travel.** The TARC policies hold each action for several steps and modulate the throttle "
                     f"little, so their travel is {min(tr.values()):.2f}-{max(tr.values()):.2f} of PPO-30Hz's, far below the "
                     "paper's 0.79; that 21% reduction is a hardware figure for converged policies.")
    return lines


def _write_note(s: dict[str, Any], study: Study) -> None:
    """benchmarks/results/<prefix>_study.md: the tables and the paper's claims point by point."""
    flag = "" if study.name == "cpu" else f" --study {study.name}"
    out = ["# RC-car study (simulation), reproduced on the CPU", "",
           f"Generated by `python -m benchmarks.rccar_study aggregate{flag}` from "
           f"`benchmarks/results/{study.runs.name}/*.json`.", "",
           f"**Budget.** {s['budget_note']}.", ""]
    for key, st in s["eval_sets"].items():
        out += [f"## {st['description']}", "",
                "| method | seeds | penalised (c = 0.1) | unpenalised | control freq (Hz) | queries / episode | throttle travel | parked |",
                "|---|---|---|---|---|---|---|---|"]
        for m in st["methods"]:
            r = st["table"][m]
            cell = lambda k, d=2: f"{fmt(r[k]['mean'], d)} [{fmt(r[k]['ci'][0], d)}, {fmt(r[k]['ci'][1], d)}]"  # noqa: E731
            out.append(f"| {m} | {len(r['penalized_reward']['seeds'])} | {cell('penalized_reward')} | "
                       f"{cell('unpenalized_reward')} | {cell('control_frequency_hz')} | {cell('queries_per_episode', 1)} | "
                       f"{cell('throttle_travel')} | {100 * r['parked_fraction']['mean']:.0f}% |")
        out += ["", "Mean [95% bootstrap CI over seeds]. Paper's claims, checked on this set:", ""] + _claims(st) + [""]
    if s["budget_study"]:
        out += [f"## Hard constraint (TARC-{BUDGET_HOLD}, dual ascent, eq. 4)", "",
                "| K | seeds | realised ratio (training, last 5 iterations) | error (mean over seeds) | realised ratio (evaluation) | final lambda | unpenalised (eval starts) | unpenalised (train starts) |",
                "|---|---|---|---|---|---|---|---|"]
        for r in s["budget_study"]:
            out.append(f"| {r['K']:g} | {r['seeds']} | {r['train_ratio']:.3f} | {100 * r['train_rel_error']:.1f}% "
                       f"({'within' if r['within_5pct'] else 'outside'} 5%) | {r['eval_ratio']:.3f} | {r['final_lambda']:.3f} | "
                       f"{r['unpenalized_reward']:.1f} | {fmt(r['unpenalized_reward_train_starts'], 1)} |")
        sampled = [r for r in s["budget_study"] if r.get("eval_sampled_seeds")]
        if sampled:
            out += ["", "Realised ratio on the training starts with holds and actions sampled as in training (the seeds "
                    "whose checkpoint was kept): " + "; ".join(
                        f"K = {r['K']:g}: {r['eval_sampled_ratio']:.3f} ({r['eval_sampled_seeds']} "
                        f"seed{'s' if r['eval_sampled_seeds'] > 1 else ''})" for r in sampled) + "."]
        out += ["", f"Plot: `{study.out('budget.png').name}`; ratio and lambda along training: "
                f"`{study.out('budget_traces.png').name}`. Numbers are means over seeds; the error is each seed's "
                "|ratio - K| / K, averaged. Paper (figure 3, Go1): realised ratio within 5% of K for every K (mean "
                "deviation).", ""]
    if s["cost_sweep"]:
        out += [f"## Query-cost sensitivity (TARC-{COST_HOLD}, seed 0; appendix C)", "",
                "| c | unpenalised (eval starts) | unpenalised (train starts) | control freq (Hz) |", "|---|---|---|---|"]
        out += [f"| {r['c']:g} | {r['unpenalized_reward']:.1f} | {fmt(r['unpenalized_reward_train_starts'], 1)} | "
                f"{r['control_frequency_hz']:.2f} |" for r in s["cost_sweep"]]
        out += ["", "Paper: the RC car's frequency is insensitive to c (each TARC-i keeps its rate).", ""]
    if s.get("probes"):
        out += ["## Can the budget bind? (targeted runs)", "",
                "| run | seeds | c | K | lowest ratio | realised ratio (training) | error (mean over seeds) | realised ratio (evaluation: eval starts / train starts / train starts, sampled) | final c / lambda | control freq (Hz) | unpenalised (eval starts) | unpenalised (train starts) |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        out += [f"| {r['method']} | {r['seeds']} | {r['c']:g} | {fmt(r['K'], 2)} | {r['lowest_ratio']:.4f} | "
                f"{r['train_ratio']:.3f} | {fmt(100 * r['train_rel_error'], 1) + '%' if 'train_rel_error' in r else '-'} | "
                f"{r['eval_ratio']:.3f} / {fmt(r['eval_ratio_train_starts'], 3)} / "
                f"{fmt(r['eval_sampled_ratio'], 3) if r['eval_sampled_ratio'] is not None else '-'} | "
                f"{r['final_cost']:.3f} | {r['control_frequency_hz']:.2f} | "
                f"{r['unpenalized_reward']:.1f} | {fmt(r['unpenalized_reward_train_starts'], 1)} |" for r in s["probes"]]
        out += ["", "With c = 0 the query ratio is what the task reward alone chooses; a budget K above it cannot bind "
                "(eq. 1 is an inequality), a budget below it must be tracked by dual ascent. The lowest ratio is every "
                "decision held the longest, (1 - gamma) / (1 - gamma^i): a K below it cannot be met at all, the ratio "
                "can at best reach that floor and lambda keeps rising. Numbers are means over the seeds; the error is each "
                "seed's |ratio - K| / K, averaged. The evaluation takes the policy's mode (its most likely hold) on the "
                "evaluation starts and on the training starts; sampled, it draws holds and actions as in training, on "
                "the training starts: the policy and starts whose ratio dual ascent holds at K, on whole first "
                "episodes instead of the training rollouts (-: a run without a budget, or whose checkpoint was not "
                "kept).", ""]
        for pair, c in s.get("probe_comparisons", {}).items():
            if "delta" in c:
                out.append(f"- **{pair}** (training starts, {c['n'][0]} against {c['n'][1]} seeds): {c['mean']:.1f} "
                           f"at {c['control_frequency_hz']:.2f} Hz, "
                           f"{c['delta']:+.1f} [{c['delta_ci'][0]:+.1f}, {c['delta_ci'][1]:+.1f}], permutation p = "
                           f"{c['permutation_p']:.3f}, TOST p = {c['tost_p']:.3f}: {equivalence_words(c)}.")
        out += [""] if s.get("probe_comparisons") else []
    for a in s.get("ablations", []):
        out += [f"## Ablation: {a['method']}, against {a['free']} and {a['fixed']}", "",
                f"{a['method']} {a['about']}.", "",
                *_settle_line(a),
                "| evaluation set | method | seeds | unpenalised | control freq (Hz) | throttle travel |",
                "|---|---|---|---|---|---|"]
        for key, st in a["sets"].items():
            for m, r in st["table"].items():
                u, f, t = r["unpenalized_reward"], r["control_frequency_hz"], r.get("throttle_travel")
                band = f" [{fmt(u['ci'][0])}, {fmt(u['ci'][1])}]" if u and len(u["seeds"]) > 1 else ""
                out.append(f"| {SET_NAMES[key]} | {m} | {len(u['seeds']) if u else 0} | "
                           + (f"{fmt(u['mean'])}{band} | {fmt(f['mean'])} | {fmt(t['mean']) if t else '-'} |"
                              if u else "- | - | - |"))
        out.append("")
        for key, st in a["sets"].items():
            tests = []
            for name, c in st["comparisons"].items():
                tests.append(f"{name} {c['delta']:+.2f} [{c['delta_ci'][0]:+.2f}, {c['delta_ci'][1]:+.2f}], "
                             f"permutation p = {c['permutation_p']:.3f}, TOST p = {c['tost_p']:.3f}"
                             if "delta" in c else f"{name}: too few seeds")
            out.append(f"- **{SET_NAMES[key]}**: {'; '.join(tests)}. Reading: {_ablation_reading(a, key)}."
                       + _parity(a, st))
        out.append("")
    out += [f"Learning curves: `{study.out('learning_curves.png').name}`; one evaluation episode per method (seed 0): "
            f"`{study.runs.name}/<method>_s0.png`.", ""]
    it = s.get("ppo_iterations", {})
    if it:
        short = s["steps_per_run"][0] < PAPER_STEPS
        out += ["## Reading the numbers", "",
                "- **Budget.** Every method gets the same number of env steps, as in the paper"
                + (f", but here that is {s['steps_per_run'][0] / PAPER_STEPS:.1%} of the paper's 75M" if short else
                   " (75M)") + ". A method querying at f Hz makes f / 30 as many "
                "PPO decisions per env step, so it gets proportionally fewer PPO iterations (each iteration has the same "
                "number of decisions and gradient steps): " + ", ".join(f"{m} {v:.0f}" for m, v in it.items()) +
                " iterations." + (" The paper's runs are converged; these are early in training, and the ranking here "
                                  "mostly follows the number of iterations, not the control rate." if short else ""),
                "- **Evaluation starts need the drift.** The paper's evaluation set starts facing away from the goal; "
                "a policy that has not yet learnt the 180-degree turn drives off and scores below an idle car "
                "(about 7.4 on this set, measured with an untrained policy, which barely moves). The training-start table shows what the policies have learnt so far.",
                ] + _reading_rates(s) + [""]
    study.out("study.md").write_text("\n".join(out))


def _print(s: dict[str, Any]) -> None:
    print(f"\nRC-car study: {s['runs']} runs; {s['budget_note']}")
    for key, st in s["eval_sets"].items():
        t = st["table"]
        print(f"\n== {st['description']} ==")
        hdr = (f"{'method':<10} {'seeds':>5} {'penalised (c=0.1) [CI]':>24} {'unpenalised [CI]':>24} {'freq Hz':>8}"
               f" {'queries':>8} {'throttle':>8} {'parked':>7}")
        print(hdr)
        print("-" * len(hdr))
        for m in st["methods"]:
            r = t[m]
            pen, unp = r["penalized_reward"], r["unpenalized_reward"]
            print(f"{m:<10} {len(pen['seeds']):>5} {fmt(pen['mean']):>8} [{fmt(pen['ci'][0])}, {fmt(pen['ci'][1])}]"
                  f" {fmt(unp['mean']):>8} [{fmt(unp['ci'][0])}, {fmt(unp['ci'][1])}]"
                  f" {fmt(r['control_frequency_hz']['mean']):>8} {fmt(r['queries_per_episode']['mean'], 1):>8}"
                  f" {fmt(r['throttle_travel']['mean']):>8} {fmt(100 * r['parked_fraction']['mean'], 0):>6}%")
        print("TARC-i vs baselines (unpenalised reward; delta = TARC - baseline; TOST margin 5% of the baseline mean):")
        for name, c in st["comparisons"].items():
            u = c["unpenalized_reward"]
            if "delta" in u:
                print(f"  {name:<20} delta {u['delta']:+7.2f} CI [{u['delta_ci'][0]:+.2f}, {u['delta_ci'][1]:+.2f}]"
                      f"  permutation p {u['permutation_p']:.3f}  TOST p {u['tost_p']:.3f}"
                      f" ({'equivalent' if u['equivalent'] else 'not shown equivalent'})")
        print("Settled control frequency (measured vs paper):")
        for m, f in st["settled_frequency"].items():
            print(f"  {m:<8} {f['measured_hz']:.2f} Hz CI [{fmt(f['ci'][0])}, {fmt(f['ci'][1])}]  paper {_paper_hz(f)}"
                  f"  (f_min {f['f_min_hz']:g} Hz)")
        if st["throttle_travel_ratio_vs_ppo30"]:
            print("Throttle travel relative to PPO-30Hz (paper, hardware: TARC 0.79):")
            print("  " + ", ".join(f"{m} {v:.2f}" for m, v in st["throttle_travel_ratio_vs_ppo30"].items()))
    if s["budget_study"]:
        print(f"\nHard constraint, TARC-{BUDGET_HOLD} (paper's bar: realised ratio within 5% of K):")
        for r in s["budget_study"]:
            print(f"  K {r['K']:.1f}: train ratio {r['train_ratio']:.3f} ({100 * r['train_rel_error']:.1f}% off,"
                  f" {'ok' if r['within_5pct'] else 'MISSED'}), eval ratio {r['eval_ratio']:.3f}, lambda {r['final_lambda']:.3f},"
                  f" unpenalised {r['unpenalized_reward']:.1f} (train starts {fmt(r['unpenalized_reward_train_starts'], 1)}),"
                  f" {r['control_frequency_hz']:.2f} Hz")
    if s["cost_sweep"]:
        print(f"\nSoft-constraint sensitivity, TARC-{COST_HOLD} seed 0:")
        for r in s["cost_sweep"]:
            print(f"  c {r['c']:<5g} unpenalised {r['unpenalized_reward']:.1f} (train starts "
                  f"{fmt(r['unpenalized_reward_train_starts'], 1)})  {r['control_frequency_hz']:.2f} Hz")


def _plot_curves(recs: list[dict[str, Any]], study: Study) -> None:
    curves = {m: [r["train"]["curve"] for r in recs if r["group"] == "main" and r["method"] == m] for m, _ in study.methods}
    plot_learning_curves(curves, (("episode_return", "training episode return (undiscounted, train starts)"),
                                  ("queries_per_1000_steps", "queries per 1000 env steps")),
                         "RC car: learning curves (mean, band = min-max over seeds)", study.out("learning_curves.png"))


def _plot_budget(rows: list[dict[str, Any]], ppo30: dict[str, Any] | None, study: Study) -> None:
    plot_budget(rows, (("unpenalized_reward", f"TARC-{BUDGET_HOLD}, evaluation starts"),
                       ("unpenalized_reward_train_starts", f"TARC-{BUDGET_HOLD}, training starts")),
                ("PPO-30Hz, training starts (mean, CI)", ppo30["unpenalized_reward"]) if ppo30 else None,
                "RC car: hard query budget by dual ascent (eq. 4)", study.out("budget.png"))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rccar_study", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--study", choices=sorted(STUDIES), default="cpu", help="which study (default: cpu)")
    r.add_argument("--steps", type=int, default=None, help="env steps per run (default: the study's; paper: 75M)")
    r.add_argument("--envs", type=int, default=None, help="parallel cars per run (default: the study's; paper: 2048)")
    r.add_argument("--work", default=DEFAULT_WORK, help="checkpoints / TensorBoard (not committed)")
    r.add_argument("--eval-episodes", type=int, default=100)
    r.add_argument("--only", default=None, help="comma list of groups (main,budget,cost,probe,ablation) "
                   "and/or run names (started in the order given, e.g. PPO-30Hz_s1,TARC-4_s1)")
    r.add_argument("--no-plot", action="store_true")
    r.add_argument("--workers", type=int, default=2, help="runs at a time (one CPU each)")
    r.add_argument("--address", default=None, help="a running Ray cluster (`ray start --head`); default: a local one")
    st = sub.add_parser("status", help="which runs of the plan are done, under way (from their checkpoints) or not "
                        "started")
    st.add_argument("--study", choices=sorted(STUDIES), default="cpu", help="which study (default: cpu)")
    st.add_argument("--steps", type=int, default=None, help="env steps per run (default: the study's)")
    st.add_argument("--work", default=DEFAULT_WORK, help="checkpoints / TensorBoard (not committed)")
    st.add_argument("--only", default=None, help="comma list of groups and/or run names")
    ag = sub.add_parser("aggregate")
    ag.add_argument("--study", choices=sorted(STUDIES), default="cpu", help="which study (default: cpu)")
    ag.add_argument("--work", default=DEFAULT_WORK)
    ag.add_argument("--eval-episodes", type=int, default=100)
    args = p.parse_args(argv)
    if args.cmd == "run" and ((args.steps is not None and args.steps < 1) or (args.envs is not None and args.envs < 1)):
        p.error(f"--steps and --envs must be >= 1, got {args.steps} and {args.envs}")
    if args.cmd == "run" and args.workers < 1:
        p.error(f"--workers must be >= 1, got {args.workers}")
    if args.cmd == "status":
        study = STUDIES[args.study]
        steps = args.steps or study.steps
        print_progress(select_runs(plan(study), args.only, "rccar_study"), lambda r: study.runs / f"{r.name}.json",
                       lambda r: steps, Path(args.work).expanduser() / study.work_subdir)
        return
    dispatch(args, run_all, aggregate)


if __name__ == "__main__":
    main()
