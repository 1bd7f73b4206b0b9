"""What the run-by-run studies (``rccar_study``, ``go1_study``, ``vla_study``) share.

A study is a plan of named runs. ``run`` trains the runs of the plan that are not done on Ray
(``run_plan``): a local Ray instance with ``--workers`` CPUs by default, or an existing cluster with
``--address`` (``ray start --head`` ...; every node then needs the repository and the work folder at
the same paths, a shared filesystem). Each run takes one CPU and one torch thread; each finished
run writes one small JSON (atomically) as soon as it finishes, and that JSON is what is committed;
runs whose JSON exists are skipped and an interrupted run resumes from its own checkpoint in the
work folder, so a killed study resumes where it stopped (one ``run`` per study at a time).
``aggregate`` builds the tables from whatever JSONs exist. Statistics use the seed as the unit
(paper, section 5): bootstrap CIs over seeds, the exact permutation test and TOST at 5 % of the
baseline mean.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

__all__ = ["run_plan", "select_runs", "recorded_steps", "minutes_since", "ppo_under_way", "progress", "progress_lines", "print_progress",
           "write_json", "merge_json",
           "dispatch", "ci", "compare", "equivalence_words", "permutation_words", "seed_summary", "fmt", "budget_table",
           "plot_learning_curves", "plot_budget", "plot_budget_traces", "save_figure", "pyplot"]


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` to ``path`` through a temporary file, so a reader never sees half a result."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=True))
    os.replace(tmp, path)


def merge_json(path: Path, key: str, value: Any) -> dict[str, Any]:
    """Set ``key`` of the JSON object in ``path`` (created if missing) to ``value``: one benchmark file
    collects the results of several commands. Returns the whole object."""
    data = json.loads(path.read_text()) if path.exists() else {}
    data[key] = value
    write_json(path, data)
    return data


def _train_one(train: Callable[[Any], dict[str, Any]], run: Any) -> tuple[dict[str, Any], float]:
    """One run inside a Ray worker: one torch thread (``OMP_NUM_THREADS=1`` comes from the runtime env)."""
    import torch

    torch.set_num_threads(1)
    t = time.time()
    return train(run), time.time() - t


def run_plan(runs: Sequence[Any], train: Callable[[Any], dict[str, Any]], done: Callable[[Any], bool],
             describe: Callable[[dict[str, Any]], str], workers: int = 2, address: str | None = None,
             log_to_driver: bool = True) -> list[str]:
    """Train (``train(run)`` -> record, which writes the run's JSON) every run of the plan that is not
    ``done``, at most ``workers`` at a time and started in plan order, as Ray tasks of one CPU each.

    ``address`` attaches to a running Ray cluster instead of starting a local one (an already
    initialised Ray is used as it is). Prints one line per finished run (``describe(record)``); a
    failed run is reported with its traceback and does not stop the others. Returns the names of the
    failed runs (the next ``run`` retries them).
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    pending = [r for r in runs if not done(r)]
    if not pending:
        return []
    import ray

    started = not ray.is_initialized()
    if started:
        env = {"env_vars": {"OMP_NUM_THREADS": "1"}}
        local = {} if address else {"num_cpus": workers}
        ray.init(address=address or "local", include_dashboard=False, log_to_driver=log_to_driver,
                 logging_level="WARNING", runtime_env=env, **local)
    task = ray.remote(num_cpus=1, max_retries=0)(_train_one)
    failed: list[str] = []
    try:
        queue, running = list(pending), {}
        while queue or running:
            while queue and len(running) < workers:
                run = queue.pop(0)
                running[task.remote(train, run)] = run
            (ref,), _ = ray.wait(list(running), num_returns=1)
            run = running.pop(ref)
            stamp = time.strftime("%H:%M:%S")
            try:
                rec, seconds = ray.get(ref)
            except Exception as err:  # one failed run must not stop the study
                failed.append(run.name)
                print(f"[{stamp}] {run.name} FAILED:\n{err}", flush=True)  # a task error carries its traceback
                continue
            print(f"[{stamp}] {run.name}: {seconds:.0f}s, {describe(rec)}", flush=True)
    finally:
        if started:
            ray.shutdown()
    if failed:
        print(f"{len(failed)} of {len(pending)} runs failed ({', '.join(failed)}); `run` again retries them", flush=True)
    return failed


def select_runs(runs: list[Any], only: str | None, prog: str) -> list[Any]:
    """The runs of a plan that ``--only`` names: groups (in plan order) and run names (in the order
    given, so a long run can be started first); every run when ``only`` is empty. An unknown name is a
    one-line error."""
    if not only:
        return list(runs)
    names = [n.strip() for n in only.split(",") if n.strip()]
    groups, by_name = {r.group for r in runs}, {r.name: r for r in runs}
    bad = [n for n in names if n not in groups and n not in by_name]
    if bad:
        raise SystemExit(f"{prog}: --only {bad[0]!r} is neither a group ({', '.join(sorted(groups))}) nor a run "
                         f"name of the plan (e.g. {runs[-1].name})")
    chosen = [by_name[n] for n in names if n in by_name]
    return chosen + [r for r in runs if r.group in names and r not in chosen]


def recorded_steps(path: Path) -> int | None:
    """The env-step budget a run's committed JSON was trained to (None: no JSON yet). A run is done for
    a budget when this reaches it; a larger ``--steps`` extends finished runs from their checkpoints. A
    partial record (``"partial": true``, left by a run in progress) counts the env steps it reached."""
    if not path.exists():
        return None
    rec = json.loads(path.read_text())
    return int(rec["train"]["env_steps"] if rec.get("partial") else rec["config"]["steps"])


def minutes_since(path: Path) -> float:
    """Minutes since ``path`` was last written (a checkpoint's age in ``status``)."""
    return (time.time() - path.stat().st_mtime) / 60


def ppo_under_way(run: Any, work: Path) -> dict[str, Any] | None:
    """A PPO run's place from its checkpoint ``work/<name>/checkpoint.pt`` (None: no checkpoint): env steps,
    the last iteration's training return and the checkpoint's age."""
    from tarc_core.ppo.checkpoint import read_checkpoint

    ckpt = work / run.name / "checkpoint.pt"
    if not ckpt.is_file():
        return None
    state = read_checkpoint(ckpt)
    ret = (state["history"][-1] if state["history"] else {}).get("episode_return")
    return {"env_steps": int(state["env_steps"]), "episode_return": ret,
            "detail": "training return " + ("-" if ret is None else f"{ret:.3f}"),
            "minutes_since_checkpoint": minutes_since(ckpt)}


def progress(runs: Sequence[Any], record: Callable[[Any], Path], target: Callable[[Any], int],
             work: Path, under_way: Callable[[Any, Path], dict[str, Any] | None] = ppo_under_way) -> list[dict[str, Any]]:
    """Where each run of a plan stands (``status``): ``done`` (its JSON ``record(run)`` reaches its
    ``target``), ``under way`` (``under_way(run, work)`` finds its checkpoint: env steps, a ``detail`` and the
    checkpoint's age; a study that was stopped leaves its runs under way with an old checkpoint), ``recorded``
    (a JSON for a smaller budget and no checkpoint: ``run`` would train it again from the start) or
    ``not started``."""
    rows = []
    for run in runs:
        row: dict[str, Any] = {"name": run.name, "group": run.group, "target": int(target(run)),
                               "recorded_steps": recorded_steps(record(run))}
        if row["recorded_steps"] is not None and row["recorded_steps"] >= row["target"]:
            row["state"] = "done"
        elif (found := under_way(run, work)) is not None:
            row.update(state="under way", **found)
        else:
            row["state"] = "recorded" if row["recorded_steps"] is not None else "not started"
        rows.append(row)
    return rows


def progress_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The ``status`` table of :func:`progress`'s rows, one line per run, and a count per state."""
    width = max(len(r["name"]) for r in rows)
    out = []
    for r in rows:
        line = f"{r['name']:<{width}}  {r['group']:<8} {r['state']:<12}"
        if r["state"] == "under way":
            line += (f" {r['env_steps']:>12,} / {r['target']:,} env steps ({r['env_steps'] / r['target']:.0%}), "
                     f"{r['detail']}" + ("" if r["minutes_since_checkpoint"] is None else
                                         f", checkpoint {r['minutes_since_checkpoint']:.0f} min old"))
        elif r["state"] == "recorded":
            line += f" at {r['recorded_steps']:,} of {r['target']:,} env steps, no checkpoint"
        out.append(line.rstrip())
    counts = {k: sum(r["state"] == k for r in rows) for k in ("done", "under way", "recorded", "not started")}
    return out + [", ".join(f"{n} {k}" for k, n in counts.items() if n)]


def print_progress(runs: Sequence[Any], record: Callable[[Any], Path], target: Callable[[Any], int],
                   work: Path, under_way: Callable[[Any, Path], dict[str, Any] | None] = ppo_under_way) -> None:
    """``status``: print :func:`progress_lines` of :func:`progress` (same arguments). A reader that stops
    early (``status | head``) ends the output quietly."""
    try:
        print("\n".join(progress_lines(progress(runs, record, target, work, under_way))), flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at interpreter exit


def dispatch(args, run_all, aggregate) -> None:
    """``run``: every run of the plan, then the aggregation; ``aggregate``: tables and plots."""
    if args.cmd == "run":
        run_all(args)
    aggregate(args)


def ci(vals: list[float]) -> tuple[float, float]:
    """95 % bootstrap CI of the mean over seeds (nan with fewer than 2 seeds)."""
    from tarc_core.stats import bootstrap_ci

    return bootstrap_ci(vals) if len(vals) >= 2 else (math.nan, math.nan)


def compare(a: list[float], b: list[float]) -> dict[str, Any]:
    """``a`` against baseline ``b`` over seeds: difference with bootstrap CI, exact permutation p,
    TOST at 5 % of ``mean(b)``."""
    from tarc_core.stats import bootstrap_ci, permutation_test, tost

    if len(a) < 2 or len(b) < 2:
        return {"n": [len(a), len(b)]}
    t = tost(a, b)
    return {"n": [len(a), len(b)], "delta": float(t.diff), "delta_ci": [float(x) for x in bootstrap_ci(a, b)],
            "permutation_p": float(permutation_test(a, b)), "tost_p": float(t.p), "tost_margin": float(t.margin),
            "tost_p_lower": float(t.p_lower), "tost_p_upper": float(t.p_upper), "equivalent": bool(t.equivalent)}


def equivalence_words(c: dict[str, Any], alpha: float = 0.05) -> str:
    """The TOST verdict of a :func:`compare` result in words. Where only one one-sided test fails it says which:
    "not worse by more than 5%" (non-inferiority) can hold while ``a`` may be more than 5% better; where only
    "not better" holds, what matters is that ``a`` may be more than 5% worse."""
    if c["equivalent"]:
        return "equivalent within 5%"
    worse_ok, better_ok = c["tost_p_lower"] < alpha, c["tost_p_upper"] < alpha
    if worse_ok == better_ok:  # both one-sided tests fail
        return "not shown equivalent within 5%"
    if worse_ok:
        return (f"not shown equivalent within 5%: not worse by more than 5% (p = {c['tost_p_lower']:.3f}), but it may "
                f"be more than 5% better (p = {c['tost_p_upper']:.3f})")
    return f"not shown equivalent within 5%: it may be more than 5% worse (p = {c['tost_p_lower']:.3f})"


def permutation_words(p: float, n_a: int, n_b: int, alpha: float = 0.05) -> str:
    """An exact permutation p in words. With few seeds the test cannot reach ``alpha`` at all
    (:func:`tarc_core.stats.permutation_p_floor`); then "no significant difference" would read as evidence,
    so the words say what the seeds allow."""
    from tarc_core.stats import permutation_p_floor

    floor = permutation_p_floor(n_a, n_b)
    if floor >= alpha:
        return f"{n_a} against {n_b} seeds cannot reach p < {alpha:g}: the lowest p they allow is {floor:.3f}"
    return "a significant difference" if p < alpha else "no significant difference"


def seed_summary(vals: list[float]) -> dict[str, Any]:
    """Mean, 95 % bootstrap CI and the per-seed values: one cell of a study's table."""
    import numpy as np

    return {"mean": float(np.mean(vals)), "ci": list(ci(vals)), "seeds": list(vals)}


def fmt(x: float | None, d: int = 2) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}f}"


def budget_table(per_run: list[dict[str, Any]], by: str = "K") -> list[dict[str, Any]]:
    """One row per budget K (or per value of ``by``, e.g. a probe's name, in the order first met) and per
    training length ``steps`` where the rows carry one, from per-run rows (``K``, ``train_ratio`` and any
    numbers): the mean over the seeds, the realised training ratio's relative error per seed and its mean
    over the seeds (the paper's "mean deviation"; the error of the mean ratio would let seeds on either side
    of K cancel), and whether that is within the paper's 5 % (rows without a budget have no error)."""
    import numpy as np

    groups = list(dict.fromkeys((row[by], row.get("steps", 0)) for row in per_run))
    rows = []
    for v, n in sorted(groups) if by == "K" else groups:
        runs = [row for row in per_run if row[by] == v and row.get("steps", 0) == n]
        mean = {key: (float(np.mean([row[key] for row in runs])) if all(row[key] is not None for row in runs) else None)
                for key in runs[0] if key not in (by, "steps")}
        row = {by: v, **({"steps": n} if "steps" in runs[0] else {}), **mean, "seeds": len(runs)}
        k = row["K"]
        if k is not None:
            row["train_rel_errors"] = [abs(r["train_ratio"] - k) / k for r in runs]
            row["train_rel_error"] = float(np.mean(row["train_rel_errors"]))
            row["within_5pct"] = row["train_rel_error"] <= 0.05
        rows.append(row)
    return rows


def binding_line(rows: list[dict[str, Any]], free_ratio: float, method: str) -> str:
    """The note's reading of a budget sweep (rows of :func:`budget_table`) against the query ratio the
    same method chooses at c = 0: a K below it binds and should be tracked; above it the constraint
    of eq. 1 holds with slack, lambda stays near 0 and the realised ratio is the free policy's."""
    slack = [r for r in rows if r["K"] > free_ratio]
    binding = [r for r in rows if r["K"] <= free_ratio]
    join = lambda key, rs, d=3: ", ".join(f"{r[key]:.{d}f}" for r in rs)  # noqa: E731
    parts = [f"{sum(r['within_5pct'] for r in binding)} of the {len(binding)} budgets below the ratio {method} "
             f"chooses at c = 0 ({free_ratio:.3f}) are tracked within 5% (realised {join('train_ratio', binding)}, "
             f"final lambda {join('final_lambda', binding, 4)}); the evaluation ratio (the policy's mode) is not what "
             f"dual ascent controls and differs ({join('eval_ratio', binding)})"] if binding else []
    if slack:
        parts.append(f"K = {', '.join(f'{r['K']:g}' for r in slack)} {'lies' if len(slack) == 1 else 'lie'} above it: "
                     "there the constraint cannot bind, "
                     f"lambda stays near 0 (final {join('final_lambda', slack, 4)}) and the realised ratio is the free "
                     f"policy's ({join('train_ratio', slack)}), so tracking K there needs a task whose reward pays for "
                     "querying more")
    return f"- **Which budgets can bind.** {'; '.join(parts)}."


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curves(curves: dict[str, list[list[dict[str, Any]]]], panels: Sequence[tuple[str, str]],
                         title: str, path: Path) -> None:
    """One panel per ``(key, ylabel)`` of the training history against env steps: per method (the keys of
    ``curves``, each a list of per-seed histories) the mean over seeds on a common grid up to the shortest
    seed's steps, band = min-max; a seed that trained more than 5 % longer goes on as a thin line."""
    import numpy as np

    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for m, runs in curves.items():
        if not runs:
            continue
        top = min(c[-1]["env_steps"] for c in runs)
        grid = np.linspace(0, top, 60)
        for ax, (key, _) in zip(axes[0], panels):
            ys = []
            for curve in runs:
                c = [x for x in curve if x.get(key) is not None and not math.isnan(x[key])]
                if len(c) >= 2:
                    ys.append(np.interp(grid, [x["env_steps"] for x in c], [x[key] for x in c]))
            if ys:
                y = np.array(ys)
                (line,) = ax.plot(grid / 1e6, y.mean(0), label=f"{m} ({len(ys)} seeds)")
                ax.fill_between(grid / 1e6, y.min(0), y.max(0), alpha=0.15)
                for curve in (c for c in runs if c[-1]["env_steps"] > 1.05 * top):
                    tail = [x for x in curve if x["env_steps"] >= top and x.get(key) is not None
                            and not math.isnan(x[key])]
                    if len(tail) >= 2:
                        ax.plot([x["env_steps"] / 1e6 for x in tail], [x[key] for x in tail], color=line.get_color(),
                                lw=0.8, alpha=0.7)
    for ax, (_, ylabel) in zip(axes[0], panels):
        ax.set_ylabel(ylabel)
        ax.set_xlabel("env steps (M)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_budget_traces(curves: dict[str, tuple[float, list[list[dict[str, Any]]]]], title: str, path: Path) -> None:
    """Per hard-budget setting (``label -> (K, training histories of its seeds)``), the realised discounted
    query ratio against env steps with K as a dashed line of the same colour (its +-5 % band shaded), and
    lambda (the histories' ``cost``, eq. 4) against env steps: whether dual ascent settles on K, and when."""
    if not curves:
        return
    plt = pyplot()
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4))
    for i, (label, (k, histories)) in enumerate(curves.items()):
        color = f"C{i}"
        name = f"{label} ({len(histories)} seeds)" if len(histories) > 1 else label  # on the first seed's line only
        for j, curve in enumerate(histories):
            x = [c["env_steps"] for c in curve]
            a0.plot(x, [c["query_ratio"] for c in curve], color=color, lw=1.2, label=name if j == 0 else None)
            a1.plot(x, [c["cost"] for c in curve], color=color, lw=1.2, label=name if j == 0 else None)
        a0.axhline(k, color=color, ls="--", lw=1)
        a0.axhspan(0.95 * k, 1.05 * k, color=color, alpha=0.08)
    save_figure(fig, title, path, (a0, "env steps", "discounted query ratio (dashed: K, band +-5%)"),
                (a1, "env steps", "lambda (query cost)"))


def plot_budget(rows: list[dict[str, Any]], rewards: Sequence[tuple[str, str]], reference: tuple[str, Any] | None,
                title: str, path: Path) -> None:
    """Realised discounted query ratio against K (target line and +-5 % band) and reward against K:
    ``rewards`` = ``(row key, label)`` lines, ``reference`` = ``(label, seed_summary)`` of a baseline."""
    if not rows:
        return
    plt = pyplot()
    K = [r["K"] for r in rows]
    lo, hi = min(0.2, min(K) - 0.05), max(0.8, max(K) + 0.05)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 4))
    a0.plot([lo, hi], [lo, hi], "k--", lw=1, label="target = K")
    a0.fill_between([lo, hi], [0.95 * lo, 0.95 * hi], [1.05 * lo, 1.05 * hi], color="gray", alpha=0.2, label="+-5%")
    a0.plot(K, [r["train_ratio"] for r in rows], "o-", label="realised (training, last 5 iterations)")
    a0.plot(K, [r["eval_ratio"] for r in rows], "s:", label="realised (evaluation episodes)")
    for (key, label), marker in zip(rewards, ("o-", "s-", "^-")):
        a1.plot(K, [r[key] for r in rows], marker, label=label)
    if reference:
        label, u = reference
        a1.axhline(u["mean"], color="tab:red", ls="--", label=label)
        if not math.isnan(u["ci"][0]):
            a1.axhspan(u["ci"][0], u["ci"][1], color="tab:red", alpha=0.1)
    save_figure(fig, title, path, (a0, "budget K", "discounted query ratio"), (a1, "budget K", "unpenalised evaluation reward"))


def save_figure(fig, title: str, path: Path, *axes) -> None:
    """Label each ``(axis, x label, y label)`` and give it a legend, title the figure and write it."""
    for ax, xlabel, ylabel in axes:
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
