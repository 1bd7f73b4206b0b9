"""VLA speed benchmark: per-query cost split and render-at-decision vs render-every-step.

Per query (one TARC decision, batch 1) it times, side by side on the real LIBERO task-57 env:
  * the pi0 pass (``Pi0Backbone.sample_chunk``; the tiny lerobot pi0 here, full-size figures from
    benchmarks/results/vla_pi0_full_smoke.json when that run exists, else an uncontended reference),
  * the steering forward (tarc_vla's real ``TarcPolicy`` actor on the 64x64 image + proprio),
  * the bookkeeping (chunk slicing, eq. 3's per-decision reward via ``tarc_core.smdp``),
  * the env hold of L actions,
and runs the SAME action chunks in a second env that renders every step (``record_frames=True``)
to compare env steps/s at L = 20 and L = 32 and to check that the decision frames are bit-identical.

Targets: steering + bookkeeping < 1% of the pi0 pass; >= 5x the render-every-step rate.

    python benchmarks/vla_speed.py [--holds 6] [--threads 1] [--out benchmarks/results]

``train`` measures the whole training loop (``Trainer._round``: steering, pi0, the hold, the replay,
the SAC updates, resets) in env steps per second, side by side in one run: the code of a git
revision (``--before``, checked out into a scratch folder) against this working tree, alternating,
each in its own process on one torch thread, at equal settings (DSRL QF = 20, pi0-prefix steering
observation, UTD 20, batch 256, a random pi0 of the study base's size); the working tree renders at
the base's 96x96 input (``--after-render 96``; 256 to separate that effect) and runs its default
learner (compiled losses). Per run it splits the time into SAC updates, env holds, env resets and
pi0 passes, and reports env steps per wall second and per CPU second of the process (the latter
depends less on what else the shared machine runs). It writes the key ``training_loop`` of
``vla_speed.json`` and ``vla_speed_train.png``.

    python benchmarks/vla_speed.py train --before 7fe7be8 [--steps 800] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

#: Full-size pi0 on an idle 2-core CPU with random weights (seconds per query), the reference when no full
#: smoke run exists and the uncontended figure the overhead is also compared with.
FULL_PI0_REFERENCE_S = {"bfloat16": 7.5, "float32": 13.5}


def _median_ms(xs: list[float]) -> float:
    return 1e3 * statistics.median(xs) if xs else float("nan")


def run(holds: int, out: Path, seed: int = 0) -> dict:
    from tarc_core.smdp import decision_rewards, penalize
    from tarc_vla.backbone.pi0 import Pi0Backbone
    from tarc_vla.env.libero_env import LiberoVecEnv, agentview_uint8
    from tarc_vla.policy.configuration_tarc import TarcConfig
    from tarc_vla.policy.modeling_tarc import TarcPolicy, steering_observation

    torch.manual_seed(seed)
    load0 = os.getloadavg()
    backbone = Pi0Backbone.load("tiny", seed=seed)
    cfg = TarcConfig()
    policy = TarcPolicy(cfg).eval()
    gen = torch.Generator().manual_seed(seed)
    gated = LiberoVecEnv(num_envs=1, seed=seed)
    every = LiberoVecEnv(num_envs=1, seed=seed, record_frames=True)

    rows = {}
    identical = True
    decisions_checked = 0
    for L in (20, 32):
        obs = gated.reset(init_states=[0])
        obs_b = every.reset(init_states=[0])
        identical &= all(torch.equal(obs[k], obs_b[k]) for k in obs if k != "task")
        t_steer, t_pi0, t_book, t_env, t_env_every, steps, steps_every = [], [], [], [], [], 0, 0
        for _ in range(holds):
            t0 = time.perf_counter()
            decision = policy.decide(steering_observation(obs, cfg), deterministic=False, generator=gen)
            t1 = time.perf_counter()
            chunk = backbone.sample_chunk(obs, decision.noise)
            t2 = time.perf_counter()
            actions = chunk.numpy()
            lengths = np.full(1, L)  # fixed L here: the benchmark compares L = 20 and L = 32
            t3 = time.perf_counter()
            res = gated.run_chunks(actions, lengths, [True])
            t4 = time.perf_counter()
            rewards = torch.from_numpy(res.rewards.T.copy())  # time-major [T, N]
            hold_return, _ = decision_rewards(rewards, torch.from_numpy(res.steps.clip(min=1))[None], gamma=0.999)
            penalize(hold_return, 1.0, 20.0)
            t5 = time.perf_counter()
            res_b = every.run_chunks(actions, lengths, [True])
            t6 = time.perf_counter()
            t_steer.append(t1 - t0)
            t_pi0.append(t2 - t1)
            t_book.append((t3 - t2) + (t5 - t4))
            t_env.append(t4 - t3)
            t_env_every.append(t6 - t5)
            steps += int(res.steps.sum())
            steps_every += int(res_b.steps.sum())
            same = all(torch.equal(res.obs[k], res_b.obs[k]) for k in res.obs if k != "task")
            same &= np.array_equal(agentview_uint8(res.obs)[0].transpose(1, 2, 0), res_b.frames[0][-1])
            identical &= bool(same)
            decisions_checked += 1
            obs = res.obs
            if res.terminated[0] or res.truncated[0]:
                obs = gated.reset(init_states=[0])
                every.reset(init_states=[0])
        rate = steps / sum(t_env)
        rate_every = steps_every / sum(t_env_every)
        rows[f"L{L}"] = {
            "L": L,
            "decisions": holds,
            "pi0_tiny_ms": _median_ms(t_pi0),
            "steering_ms": _median_ms(t_steer),
            "bookkeeping_ms": _median_ms(t_book),
            "env_hold_ms": _median_ms(t_env),
            "env_hold_render_every_step_ms": _median_ms(t_env_every),
            "env_steps_per_s_render_at_decision": rate,
            "env_steps_per_s_render_every_step": rate_every,
            "speedup_render_at_decision": rate / rate_every,
        }
    gated.close()
    every.close()

    # pi0 batching: one pass serves every env waiting at its decision point
    batch_ms = {}
    for b in (1, 4):
        many = {k: (v.repeat(b, *[1] * (v.dim() - 1)) if torch.is_tensor(v) else v * b) for k, v in obs.items()}
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            backbone.sample_chunk(many, torch.zeros(b, backbone.noise_dim))
            ts.append(time.perf_counter() - t0)
        batch_ms[str(b)] = _median_ms(ts)

    full_path = out / "vla_pi0_full_smoke.json"
    full = json.loads(full_path.read_text()) if full_path.is_file() else {}
    if full.get("seconds_per_query"):
        full_s = statistics.median(full["seconds_per_query"])
        full_src = (f"measured: {full_path.name} ({full['dtype']}, {len(full['seconds_per_query'])} queries, "
                    f"load average {full['loadavg_start'][0]:.1f} at its start)")
    else:
        full_s, full_src = FULL_PI0_REFERENCE_S["bfloat16"], "reference: bf16 on an idle 2-core CPU (not measured here)"
    over = [r["steering_ms"] + r["bookkeeping_ms"] for r in rows.values()]
    result = {
        "benchmark": "vla_speed",
        "task": "libero_90/57",
        "machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
                    "loadavg_start": load0, "loadavg_end": os.getloadavg()},
        "pi0_tiny_parameters": backbone.count_parameters(),
        "pi0_tiny_batch_ms": batch_ms,
        "per_L": rows,
        "frames_identical_at_decisions": bool(identical),
        "decisions_checked": decisions_checked,
        "full_pi0_seconds_per_query": full_s,
        "full_pi0_source": full_src,
        "steering_plus_bookkeeping_over_full_pi0_pct": 100.0 * max(over) / (1e3 * full_s),
        "steering_plus_bookkeeping_over_full_pi0_reference_pct": 100.0 * max(over) / (1e3 * FULL_PI0_REFERENCE_S["bfloat16"]),
        "steering_plus_bookkeeping_over_tiny_pi0_pct": 100.0 * max(over) / min(r["pi0_tiny_ms"] for r in rows.values()),
        "targets": {"overhead_pct_below": 1.0, "render_speedup_at_least": 5.0},
    }
    result["targets_met"] = {
        "overhead_vs_full_pi0": max(result["steering_plus_bookkeeping_over_full_pi0_pct"],
                                    result["steering_plus_bookkeeping_over_full_pi0_reference_pct"]) < 1.0,
        "render_speedup": all(r["speedup_render_at_decision"] >= 5.0 for r in rows.values()),
        "frames_identical": result["frames_identical_at_decisions"],
    }
    return result


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    full = "pi0 (full, measured)" if result["full_pi0_source"].startswith("measured") else "pi0 (full, reference)"
    names = ["steering", "bookkeeping", "pi0 (tiny)", full, "env hold L=20", "env hold L=32"]
    r20, r32 = result["per_L"]["L20"], result["per_L"]["L32"]
    vals = [r20["steering_ms"], r20["bookkeeping_ms"], r20["pi0_tiny_ms"], 1e3 * result["full_pi0_seconds_per_query"],
            r20["env_hold_ms"], r32["env_hold_ms"]]
    ax1.barh(names, vals, color=["C2", "C2", "C0", "C0", "C1", "C1"])
    ax1.set_xscale("log")
    ax1.set_xlabel("ms per query (median, batch 1)")
    ax1.set_title("Per-query cost split")
    for i, v in enumerate(vals):
        ax1.text(v, i, f" {v:.3g}", va="center", fontsize=8)
    x = np.arange(2)
    at = [r20["env_steps_per_s_render_at_decision"], r32["env_steps_per_s_render_at_decision"]]
    ev = [r20["env_steps_per_s_render_every_step"], r32["env_steps_per_s_render_every_step"]]
    ax2.bar(x - 0.2, at, 0.4, label="render at decision")
    ax2.bar(x + 0.2, ev, 0.4, label="render every step")
    ax2.set_xticks(x, ["L = 20", "L = 32"])
    ax2.set_ylabel("env steps / s during holds")
    ax2.set_title(f"LIBERO task 57 (decision frames identical: {result['frames_identical_at_decisions']})")
    ax2.margins(y=0.15)
    for xi, a, e in zip(x, at, ev):
        ax2.text(xi, max(a, e), f"{a / e:.1f}x", ha="center", va="bottom")
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ---------------------------------------------------------------------------------- training loop
def _loop(tree: str, steps: int, render: int | None, out_json: str) -> None:
    """One timed training loop with the ``tarc_vla`` / ``tarc_core`` of ``tree`` (run in a fresh process)."""
    import collections
    import dataclasses
    import functools
    import shutil
    import sys
    import tempfile

    sys.path.insert(0, tree)
    torch.set_num_threads(1)
    from tarc_core.logger import TrainLogger
    from tarc_core.settings import from_dict
    from tarc_vla.backbone.tiny import save_tiny_pi0
    from tarc_vla.base.pretrain import SIZES
    from tarc_vla.training.config import TrainConfig
    from tarc_vla.training.trainer import Trainer

    work = Path(tempfile.mkdtemp(prefix="tarc_vla_speed_"))
    base = save_tiny_pi0(work / "base", seed=0, dims=SIZES["small"])  # the study base's size, random weights
    data = {"task": 57, "steps": 10**9, "eval_every": 10**9, "eval_episodes": 1, "seed": 0, "out": str(work / "run"),
            "dsrl": True, "policy": {"base": str(base), "encoder": "prefix", "device": "cpu", "fixed_length": 20},
            "sac": {"utd": 20, "batch_size": 256, "warmup": 5, "critic_reduction": "mean"}}
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    if "render_size" in names:
        data["render_size"] = render
    tr = Trainer(from_dict(TrainConfig, data))
    times, counts = collections.defaultdict(float), collections.Counter()

    def timed(obj, name, key):
        f = getattr(obj, name)

        @functools.wraps(f)
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                times[key] += time.perf_counter() - t0
                counts[key] += 1
        setattr(obj, name, g)

    for obj, name, key in ((tr.sac, "update", "sac_updates"), (tr.env, "run_chunks", "env_holds"),
                           (tr.env, "reset", "env_resets"), (tr.backbone, "sample_chunk", "pi0_chunk"),
                           (tr.backbone, "prefix_features", "pi0_prefix")):
        timed(obj, name, key)
    log = TrainLogger(work / "tb", total=steps, progress=False)
    obs, ep = tr.env.reset(), tr._fresh_episodes(tr.env.num_envs)
    w0 = time.perf_counter()
    while tr.decisions < 6:  # past the warm-up (and a compiled learner's compilation): every measured round updates
        obs, _ = tr._round(obs, ep, log)
    warmup = time.perf_counter() - w0
    times.clear()
    counts.clear()
    s0, load0, t0, c0 = tr.env_steps, os.getloadavg()[0], time.perf_counter(), time.process_time()
    while tr.env_steps - s0 < steps:
        obs, _ = tr._round(obs, ep, log)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = tr.env_steps - s0
    log.close()
    tr.close()
    shutil.rmtree(work, ignore_errors=True)
    Path(out_json).write_text(json.dumps({
        "env_steps": n, "seconds": wall, "env_steps_per_s": n / wall, "render_size": getattr(tr.env, "image_size", 256),
        "cpu_seconds": cpu, "env_steps_per_cpu_s": n / cpu, "warmup_seconds": warmup,
        "compiled": bool(getattr(tr.cfg.sac, "compile", False)),
        "loadavg_start": load0, "loadavg_end": os.getloadavg()[0],
        "seconds_by_part": dict(times), "calls_by_part": dict(counts)}))


def run_training_loop(before: str, steps: int, repeats: int, after_render: int) -> dict:
    """``repeats`` x (before, after) alternating, each a fresh process; medians and the speed-up."""
    import subprocess
    import sys
    import tempfile

    root = Path(__file__).resolve().parent.parent
    rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", before], check=True, capture_output=True,
                         text=True).stdout.strip()
    scratch = Path(tempfile.mkdtemp(prefix="tarc_before_"))
    archive = subprocess.run(["git", "-C", str(root), "archive", rev, "tarc_core", "tarc_vla"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(scratch)], input=archive, check=True)
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    for _ in range(repeats):
        for label, tree, render in (("before", scratch, 256), ("after", root, after_render)):
            out = scratch / f"{label}.json"
            subprocess.run([sys.executable, str(Path(__file__).resolve()), "_loop", str(tree), str(steps), str(render),
                            str(out)], check=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            runs[label].append(json.loads(out.read_text()))
            r = runs[label][-1]
            print(f"{label}: {r['env_steps_per_s']:.2f} env steps/s ({r['env_steps_per_cpu_s']:.2f} per CPU second, "
                  f"load {r['loadavg_start']:.1f})", flush=True)
    med = {k: statistics.median(r["env_steps_per_s"] for r in v) for k, v in runs.items()}
    med_cpu = {k: statistics.median(r["env_steps_per_cpu_s"] for r in v) for k, v in runs.items()}
    return {"before_revision": rev, "settings": "DSRL QF=20, prefix steering observation, UTD 20, batch 256, critic mean, "
            "random pi0 of the study base's size (small), 1 env, 1 torch thread",
            "env_steps_per_run": steps, "repeats": repeats, "after_render_size": after_render, "runs": runs,
            "median_env_steps_per_s": med, "speedup": med["after"] / med["before"],
            "median_env_steps_per_cpu_s": med_cpu, "speedup_cpu_time": med_cpu["after"] / med_cpu["before"],
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version()}}


def plot_training_loop(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = ("sac_updates", "env_holds", "env_resets", "pi0_chunk", "pi0_prefix")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    labels = [f"{k} #{i}" for k in ("before", "after") for i in range(len(result["runs"][k]))]
    rows = [r for k in ("before", "after") for r in result["runs"][k]]
    x = np.arange(len(rows))
    ax1.bar(x, [r["env_steps_per_s"] for r in rows], color=["C0" if l.startswith("before") else "C2" for l in labels])
    ax1.set_xticks(x, labels, rotation=20)
    ax1.set_ylabel("env steps / s (training loop)")
    ax1.set_title(f"before {result['before_revision']} vs after: {result['speedup']:.2f}x wall, "
                  f"{result.get('speedup_cpu_time', float('nan')):.2f}x CPU time (medians)", fontsize=9)
    bottom = np.zeros(len(rows))
    for p in parts:
        v = np.array([1e3 * r["seconds_by_part"].get(p, 0.0) / r["env_steps"] for r in rows])
        ax2.bar(x, v, bottom=bottom, label=p)
        bottom += v
    other = np.array([1e3 * r["seconds"] / r["env_steps"] for r in rows]) - bottom
    ax2.bar(x, other, bottom=bottom, label="other", color="0.7")
    ax2.set_xticks(x, labels, rotation=20)
    ax2.set_ylabel("ms per env step")
    ax2.set_title("where a training step's time goes")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["_loop"]:  # the child process of `train`
        _loop(argv[1], int(argv[2]), int(argv[3]), argv[4])
        return 0
    if argv[:1] == ["train"]:
        tp = argparse.ArgumentParser(prog="vla_speed.py train", description="training-loop env steps/s, before vs after")
        tp.add_argument("--before", default="7fe7be8", help="git revision of the 'before' code")
        tp.add_argument("--steps", type=int, default=800, help="measured env steps per run")
        tp.add_argument("--repeats", type=int, default=2, help="alternating before/after pairs")
        tp.add_argument("--after-render", type=int, default=96, help="render size of the working tree's run")
        tp.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
        a = tp.parse_args(argv[1:])
        if a.steps < 20 or a.repeats < 1:
            tp.error("--steps must be >= 20 and --repeats >= 1")
        res = run_training_loop(a.before, a.steps, a.repeats, a.after_render)
        path = a.out / "vla_speed.json"
        full = json.loads(path.read_text()) if path.is_file() else {}
        full["training_loop"] = res
        path.write_text(json.dumps(full, indent=2))
        plot_training_loop(res, a.out / "vla_speed_train.png")
        print(f"median env steps/s: before {res['median_env_steps_per_s']['before']:.2f}, after "
              f"{res['median_env_steps_per_s']['after']:.2f} -> {res['speedup']:.2f}x (per CPU second: "
              f"{res['speedup_cpu_time']:.2f}x)")
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--holds", type=int, default=6, help="decisions per L (default 6)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (default 1: on a shared 2-core CPU more threads oversubscribe "
                             "and slow the small steering nets ~50x)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = parser.parse_args(argv)
    if args.holds < 1:
        parser.error(f"--holds must be >= 1, got {args.holds}")
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    result = run(args.holds, args.out)
    (args.out / "vla_speed.json").write_text(json.dumps(result, indent=2))
    plot(result, args.out / "vla_speed.png")
    for key, r in result["per_L"].items():
        print(f"{key}: pi0(tiny) {r['pi0_tiny_ms']:.1f} ms | steering {r['steering_ms']:.2f} ms | bookkeeping "
              f"{r['bookkeeping_ms']:.2f} ms | env hold {r['env_hold_ms']:.0f} ms | steps/s at-decision "
              f"{r['env_steps_per_s_render_at_decision']:.1f} vs every-step {r['env_steps_per_s_render_every_step']:.1f} "
              f"= {r['speedup_render_at_decision']:.1f}x")
    print(f"steering+bookkeeping = {result['steering_plus_bookkeeping_over_full_pi0_pct']:.3f}% of a full pi0 pass "
          f"({result['full_pi0_source']}); {result['steering_plus_bookkeeping_over_full_pi0_reference_pct']:.3f}% of "
          f"the uncontended {FULL_PI0_REFERENCE_S['bfloat16']} s; {result['steering_plus_bookkeeping_over_tiny_pi0_pct']:.1f}% of the tiny pass")
    print(f"decision frames identical: {result['frames_identical_at_decisions']} ({result['decisions_checked']} decisions)")
    print(f"targets met: {result['targets_met']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
