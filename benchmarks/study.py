"""What the run-by-run studies (``rccar_study``, ``vla_study``) share.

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
import time
from pathlib import Path
from typing import Any, Callable, Sequence

__all__ = ["run_plan", "write_json", "dispatch", "ci", "compare", "seed_summary", "fmt"]


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` to ``path`` through a temporary file, so a reader never sees half a result."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=True))
    os.replace(tmp, path)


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
            "equivalent": bool(t.equivalent)}


def seed_summary(vals: list[float]) -> dict[str, Any]:
    """Mean, 95 % bootstrap CI and the per-seed values: one cell of a study's table."""
    import numpy as np

    return {"mean": float(np.mean(vals)), "ci": list(ci(vals)), "seeds": list(vals)}


def fmt(x: float | None, d: int = 2) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}f}"
