"""What the run-by-run studies (``rccar_study``, ``vla_study``) share.

A study is a plan of named runs. ``run`` starts worker processes that walk the plan and claim runs
through lock files, so two workers never train the same run and a killed study resumes where it
stopped; each finished run writes one small JSON (atomically) that is committed, and ``aggregate``
builds the tables from whatever JSONs exist. Statistics use the seed as the unit (paper, section 5):
bootstrap CIs over seeds, the exact permutation test and TOST at 5 % of the baseline mean.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["claim", "release", "write_json", "spawn_workers", "work_through", "dispatch", "ci", "compare", "seed_summary", "fmt"]


def claim(work: Path, name: str) -> bool:
    """Claim run ``name`` for this process (an O_EXCL lock file holding the pid; stale locks are taken over)."""
    lock = work / "locks" / f"{name}.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            return True
        except FileExistsError:
            try:
                pid = int(lock.read_text() or 0)
                os.kill(pid, 0)
                return False  # another live worker has it
            except (ValueError, ProcessLookupError, PermissionError):
                lock.unlink(missing_ok=True)
    return False


def release(work: Path, name: str) -> None:
    (work / "locks" / f"{name}.lock").unlink(missing_ok=True)


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` to ``path`` through a temporary file, so a reader never sees half a result."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=True))
    os.replace(tmp, path)


def spawn_workers(module: str, argv: list[str], workers: int, name: str) -> None:
    """Start ``workers`` processes ``python -m module worker argv...`` (one torch thread each) and wait."""
    cmd = [sys.executable, "-m", module, "worker", *argv]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = []
    for _ in range(workers):
        procs.append(subprocess.Popen(cmd, env=env))
        time.sleep(2.0)
    codes = [p.wait() for p in procs]
    if any(codes):
        raise SystemExit(f"{name}: a worker failed (exit codes {codes})")


def work_through(runs, work: Path, done, train, describe) -> None:
    """The worker loop: train (``train(run)`` -> record) every run of the plan that is not ``done`` and
    not claimed by another worker, one torch thread; a failed run is reported, left unclaimed and
    retried by the next ``run``; ``describe(record)`` is the one-line result printed."""
    import torch

    torch.set_num_threads(1)
    for run in runs:
        if done(run) or not claim(work, run.name):
            continue
        try:
            if done(run):  # finished by another worker between the check and the claim
                continue
            t = time.time()
            try:
                rec = train(run)
            except Exception:  # one failed run must not stop the study
                import traceback

                print(f"[{time.strftime('%H:%M:%S')}] {run.name} FAILED:\n{traceback.format_exc()}", flush=True)
                continue
            print(f"[{time.strftime('%H:%M:%S')}] {run.name}: {time.time() - t:.0f}s, {describe(rec)}", flush=True)
        finally:
            release(work, run.name)


def dispatch(args, run_all, worker, aggregate) -> None:
    """``run``: all workers, then the aggregation; ``worker``: one worker; ``aggregate``: tables and plots."""
    if args.cmd == "run":
        run_all(args)
        aggregate(args)
    elif args.cmd == "worker":
        worker(args)
    else:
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
