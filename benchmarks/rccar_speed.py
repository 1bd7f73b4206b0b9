"""RC-car speed benchmark: simulator throughput and PPO wall-clock.

    python -m benchmarks.rccar_speed sim                       # env steps/s at 2048 cars, eager vs compiled
    python -m benchmarks.rccar_speed sim --envs 256 --jax-python J --checkout C   # and the authors' beside it
    python -m benchmarks.rccar_speed ppo --from-study          # wall-clock figures from the study's runs
    python -m benchmarks.rccar_speed ppo --minutes 15          # or train PPO-30Hz and TARC-4 here
    python -m benchmarks.rccar_speed vs-jax --jax-python J --checkout C   # PPO throughput, ours vs the authors'
    python -m benchmarks.rccar_speed profile                   # where a training step's time goes

``sim`` steps ``RCCarVecEnv`` (dynamics, reward, delay line, observation, auto-reset) with random
actions and reports env steps per second, the eager and the ``torch.compile`` step side by side (with
``--jax-python`` / ``--checkout``, also the authors' batched env, jitted, on the same cores).
``ppo`` reports (a) the wall-clock PPO-30Hz needs to first reach 90% of its final unpenalised
training return and (b) whether, and after how much training wall-clock, TARC-4 parks from the
nominal start (nominal car, the hardware's success test: within 5 cm, 0.2 rad, below 0.5 m/s).
``vs-jax`` times PPO training (decisions per second, warm-up and compilation excluded) of ours and
of the authors' JAX/Brax code side by side, alternating, pinned to the same cores, for TARC-4 and
PPO-30Hz at 256 and 2048 cars (Brax batch semantics: batch = cars / 2 sequences x 32 minibatches,
unroll 10, 4 passes), splits our time into rollout and update, and times the update's matrix products
alone at the same shapes and threads (``gemm_floor``: the most an fp32 implementation of this update can
reach on these cores with torch's MKL, rollout excluded; ``gemm_floor_openblas``: the same with numpy's
OpenBLAS, a check that the bound is not one BLAS library's; ``rollout_plus_floor``: our rollout as measured
plus an update that were its GEMMs alone, the most this design can reach). The authors' half needs a local
checkout of their code and a Python with JAX and Brax (``benchmarks/rccar_speed_jax.py`` runs there);
without them it is skipped with a message and only our numbers are written. ``profile`` splits one
training step of each of those configurations into its parts (simulator, policy sampling, wrapper; matrix
products, activations, the other fused kernels, copies, framework) and draws them against the authors'
time from the last ``vs-jax`` run (``rccar_speed_profile_<threads>t.png``).
Results go to ``benchmarks/results/rccar_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks.study import merge_json

RESULTS = Path(__file__).resolve().parent / "results"
OUT = RESULTS / "rccar_speed.json"
TARGET_STEPS_PER_S = 1_000_000


def _merge(key: str, value: Any) -> dict[str, Any]:
    return merge_json(OUT, key, value)


def _pin_cores(threads: int) -> list[int]:
    """Pin this process to its first ``threads`` cores (both sides of a comparison run on them)."""
    cores = sorted(os.sched_getaffinity(0))[:threads]
    os.sched_setaffinity(0, cores)
    return cores


def _authors_checkout(jax_python: str | None, checkout: str | None) -> str | None:
    """The authors' checkout, expanded, where a JAX Python and an existing checkout are given; else None."""
    if jax_python and checkout and Path(checkout).expanduser().is_dir():
        return str(Path(checkout).expanduser())
    return None


def sim_throughput(num_envs: int = 2048, steps: int = 300, threads: int = 2, jax_python: str | None = None,
                   checkout: str | None = None, rounds: int = 1) -> dict[str, Any]:
    """Env steps per second of the batched simulator, eager and compiled, measured after warm-up; with the
    authors' code (``jax_python``, ``checkout``) also theirs (their learner's batched env, jitted ``steps``
    steps), pinned to the same ``threads`` cores, alternating with our compiled step ``rounds`` times (the
    best of each side is kept)."""
    from robots.rccar.env import RCCarVecEnv

    torch.set_num_threads(threads)
    cores = _pin_cores(threads)
    out: dict[str, Any] = {"num_envs": num_envs, "threads": threads, "steps": steps,
                           "load_average_before": os.getloadavg(), "cpus": os.cpu_count()}
    g = torch.Generator().manual_seed(0)
    authors = _authors_checkout(jax_python, checkout)
    if jax_python and authors is None:
        print(f"sim: the authors' checkout {checkout!r} was not found: timing ours only")
    theirs: list[dict[str, Any]] = []
    for mode in ("eager",) + ("compiled",) * rounds:
        env = RCCarVecEnv(num_envs=num_envs, seed=0, compile=mode == "compiled")
        env.reset()
        n = steps if mode == "compiled" else max(steps // 10, 20)
        acts = torch.rand(20 + n, num_envs, 2, generator=g) * 2 - 1
        t = time.perf_counter()
        for i in range(20):  # warm-up (and compilation)
            env.step(acts[i])
        warm = time.perf_counter() - t
        t = time.perf_counter()
        for i in range(n):
            env.step(acts[20 + i])
        dt = time.perf_counter() - t
        row = {"env_steps_per_s": num_envs * n / dt, "ms_per_step": 1e3 * dt / n, "warmup_s": warm}
        if mode not in out or row["env_steps_per_s"] > out[mode]["env_steps_per_s"]:
            out[mode] = row
        if mode == "compiled" and authors is not None:
            theirs.append(run_theirs(jax_python, authors,
                                     ["--sim", "--variant", "ppo30", "--envs", str(num_envs), "--steps", str(steps),
                                      "--repeats", "2"], cores))
    if theirs:
        out["theirs"] = max(theirs, key=lambda r: r["env_steps_per_s"])
        out["theirs_all"] = [r["env_steps_per_s"] for r in theirs]
        out["ours_over_theirs"] = out["compiled"]["env_steps_per_s"] / out["theirs"]["env_steps_per_s"]
    out["load_average_after"] = os.getloadavg()
    out["compiled_over_eager"] = out["compiled"]["env_steps_per_s"] / out["eager"]["env_steps_per_s"]
    out["target_env_steps_per_s"] = TARGET_STEPS_PER_S
    out["meets_target"] = out["compiled"]["env_steps_per_s"] >= TARGET_STEPS_PER_S
    return out


def time_to_fraction(curve: list[dict[str, Any]], frac: float = 0.9, tail: int = 5) -> dict[str, Any]:
    """Wall-clock at which the training return first reaches ``frac`` of the final return (mean of the
    last ``tail`` iterations; returns are smoothed over 3 iterations, NaN batches skipped)."""
    pts = [(c["wall_time"], c["env_steps"], c["episode_return"]) for c in curve
           if c.get("episode_return") is not None and not math.isnan(c["episode_return"])]
    if len(pts) < tail + 2:
        return {"reached": False, "reason": "curve too short"}
    rets = [p[2] for p in pts]
    final = sum(rets[-tail:]) / tail
    smooth = [sum(rets[max(0, i - 2): i + 1]) / len(rets[max(0, i - 2): i + 1]) for i in range(len(rets))]
    start = rets[0]
    # 90% of the way from the untrained return to the final one (the return is positive from the start)
    target = start + frac * (final - start)
    for (w, s, _), r in zip(pts, smooth):
        if r >= target:
            return {"reached": True, "wall_time_s": w, "env_steps": s, "target_return": target,
                    "final_return": final, "initial_return": start, "total_wall_time_s": pts[-1][0]}
    return {"reached": False, "final_return": final}


def parks_from_nominal(run_dir: Path) -> dict[str, Any]:
    from robots.rccar.eval import evaluate

    res = evaluate(run_dir, episodes=1, starts="nominal", domain_randomization=False, keep_traces=True)
    tr = res["trace"]
    from robots.rccar import task

    states = torch.tensor(tr["state"])
    parked = task.is_parked(states)
    first = int(parked.nonzero()[0]) + 1 if bool(parked.any()) else None
    return {"parked": bool(parked.any()), "parked_at_step": first,
            "final_distance": float(task.goal_distance(states[-1])),
            "unpenalized_reward": res["unpenalized_reward"], "control_frequency_hz": res["control_frequency_hz"]}


def ppo_from_study(work: Path) -> dict[str, Any]:
    runs = RESULTS / "rccar_runs"
    out: dict[str, Any] = {"source": "benchmarks/results/rccar_runs (the study's seed-0 runs)"}
    p30 = runs / "PPO-30Hz_s0.json"
    if p30.exists():
        rec = json.loads(p30.read_text())
        out["ppo30_to_90pct"] = {**time_to_fraction(rec["train"]["curve"]), "run": rec["name"],
                                 "steps": rec["config"]["steps"], "envs": rec["config"]["num_envs"]}
    t4 = runs / "TARC-4_s0.json"
    if t4.exists() and (work / "TARC-4_s0").is_dir():
        rec = json.loads(t4.read_text())
        park = parks_from_nominal(work / "TARC-4_s0")
        out["tarc4_nominal_park"] = {**park, "training_wall_time_s": rec["train"]["wall_time_s"],
                                     "env_steps": rec["train"]["env_steps"],
                                     "within_15_min": park["parked"] and rec["train"]["wall_time_s"] <= 900}
    return out


def ppo_here(minutes: float, envs: int, work: Path, which: str = "both", chunk: int = 500_000,
             compile: bool = True) -> dict[str, Any]:
    """Train PPO-30Hz and/or TARC-4 for ``minutes`` each (in chunks of 500k steps; TARC-4 is checked
    for parking from the nominal start after every chunk)."""
    from robots.common.run import train
    from robots.rccar import SPEC
    from robots.rccar.config import RCCarTrainConfig

    torch.set_num_threads(1)
    out: dict[str, Any] = {"source": f"trained here, {minutes:g} min each, {envs} cars"}
    todo = (("PPO-30Hz", dict(variant="fixed", rate=30.0)), ("TARC-4", dict(variant="tarc", max_hold=4)))
    for name, kw in todo:
        if which != "both" and name.lower().replace("-", "").replace("hz", "") != which:
            continue
        run = work / f"speed_{name}"
        steps, first_park = 0, None
        summary: dict[str, Any] = {}
        while True:
            steps += chunk
            summary = train(SPEC, RCCarTrainConfig(steps=steps, num_envs=envs, compile=compile, **kw), run,
                            resume=(run / "checkpoint.pt").exists(), progress=False)
            wall = summary["curve"][-1]["wall_time"]
            if name == "TARC-4" and first_park is None:
                park = parks_from_nominal(run)
                if park["parked"]:
                    first_park = {**park, "training_wall_time_s": wall, "env_steps": summary["env_steps"]}
            if wall >= 60 * minutes:
                break
        if name == "PPO-30Hz":
            out["ppo30_to_90pct"] = time_to_fraction(summary["curve"])
        else:
            out["tarc4_nominal_park"] = first_park or {"parked": False, **parks_from_nominal(run),
                                                       "training_wall_time_s": wall}
            out["tarc4_nominal_park"]["within_15_min"] = bool(first_park) and first_park["training_wall_time_s"] <= 900
    return out


VS_JAX_CONFIGS = (("tarc4", 256), ("ppo30", 256), ("tarc4", 2048), ("ppo30", 2048))


def _our_runner(variant: str, envs: int, threads: int):
    """Our PPO runner as ``tarc rccar train`` builds it (compiled simulator and update, seed 0), on ``threads``
    threads."""
    from robots.rccar import SPEC
    from robots.rccar.config import RCCarTrainConfig
    from tarc_core.ppo import PPORunner

    torch.set_num_threads(threads)
    kw = dict(variant="tarc", max_hold=4) if variant == "tarc4" else dict(variant="fixed", rate=30.0)
    cfg = RCCarTrainConfig(num_envs=envs, compile=True, seed=0, **kw)
    ppo = SPEC.ppo_config(cfg)
    return PPORunner(SPEC.make_env(cfg, gamma=ppo.gamma), ppo, progress=False)


def _timed(split: dict[str, float], name: str, fn):
    """``fn`` adding its wall-clock seconds to ``split[name]`` at every call."""
    def wrapper(*a, **kw):
        t = time.perf_counter()
        out = fn(*a, **kw)
        split[name] = split.get(name, 0.0) + time.perf_counter() - t
        return out
    return wrapper


def ours_decisions_per_s(variant: str, envs: int, steps: int, threads: int) -> dict[str, Any]:
    """Our PPO (the ``tarc rccar train`` path) for ``steps`` training steps after one warm-up step."""
    runner = _our_runner(variant, envs, threads)
    ppo = runner.cfg
    split = {"rollout": 0.0, "update": 0.0}
    t = time.perf_counter()
    runner.learn(1)  # warm-up: compiles the simulator step for this batch size
    warm = time.perf_counter() - t
    runner._rollout, runner._update = _timed(split, "rollout", runner._rollout), _timed(split, "update", runner._update)
    ticks0, t = runner.env_steps, time.perf_counter()
    for _ in range(steps):
        runner.learn(runner.env_steps + 1)
    wall = time.perf_counter() - t
    decisions = steps * ppo.decisions_per_training_step
    return {"decisions_per_s": decisions / wall, "env_steps_per_s": (runner.env_steps - ticks0) / wall,
            "seconds": wall, "training_steps": steps, "warmup_s": warm, "batch_size": ppo.batch_size,
            "split_s": split, "update_fraction": split["update"] / wall}


def gemm_floor(variant: str, envs: int, threads: int, repeats: int = 3, library: str = "torch") -> dict[str, Any]:
    """The matrix products alone of one training step's update (every minibatch's actor and critic forward
    and backward GEMMs at their shapes, nothing else), timed with ``threads`` threads: an upper bound on
    the decisions/s an fp32 implementation of the same update reaches on these cores with that BLAS, rollout
    excluded. ``library``: ``"torch"`` (its MKL, what our update calls) or ``"numpy"`` (its OpenBLAS, a second
    BLAS as a check that the bound is not one library's)."""
    from threadpoolctl import threadpool_limits

    from robots.rccar import SPEC
    from robots.rccar.config import RCCarTrainConfig

    if library not in ("torch", "numpy"):
        raise ValueError(f"gemm_floor: library must be 'torch' or 'numpy', got {library!r}")

    torch.set_num_threads(threads)
    kw = dict(variant="tarc", max_hold=4) if variant == "tarc4" else dict(variant="fixed", rate=30.0)
    cfg = RCCarTrainConfig(num_envs=envs, compile=False, seed=0, **kw)
    ppo = SPEC.ppo_config(cfg)
    env = SPEC.make_env(cfg, gamma=ppo.gamma, num_envs=1)
    heads = env.action_dim + (env.num_durations if env.num_durations > 1 else 0)
    nets = ((ppo.batch_size * (ppo.unroll_length + 1), (env.obs_dim, *ppo.critic_hidden, 1)),
            (ppo.batch_size * ppo.unroll_length, (env.obs_dim, *ppo.policy_hidden, heads)))
    g = torch.Generator().manual_seed(0)
    array = (lambda t: t) if library == "torch" else (lambda t: t.numpy())  # noqa: E731
    mats = [(*(array(torch.randn(*shape, generator=g)) for shape in ((rows, d_in), (d_in, d_out), (rows, d_out))), i > 0)
            for rows, dims in nets for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:]))]

    def one_minibatch() -> None:
        for x, w, gy, needs_dx in mats:
            x @ w                 # forward
            x.T @ gy              # weight gradient
            if needs_dx:
                gy @ w.T          # input gradient (not for the first layer)

    flops = sum(2 * x.shape[0] * w.shape[0] * w.shape[1] * (3 if dx else 2) for x, w, _, dx in mats)
    steps = ppo.num_minibatches * ppo.num_updates_per_batch
    best = math.inf
    with threadpool_limits(threads, user_api="blas"):
        one_minibatch()
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(steps):
                one_minibatch()
            best = min(best, time.perf_counter() - t)
    return {"library": library, "seconds": best, "gflop": flops * steps / 1e9, "gflop_per_s": flops * steps / 1e9 / best,
            "decisions_per_s": ppo.decisions_per_training_step / best}


GEMM_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")
COPY_OPS = ("aten::index", "aten::copy_", "aten::cat", "aten::_to_copy", "aten::clone", "aten::stack")
UPDATE_PARTS = (  # (part, does a profiler event of this name belong to it); the first match wins
    ("matrix products", lambda name: name in GEMM_OPS),
    ("swish activations", lambda name: "silu" in name or "sigmoid" in name),
    ("loss, GAE, clip, Adam", lambda name: name.startswith("graph_")),
    ("gathers and copies", lambda name: name in COPY_OPS),
    ("framework and Python", lambda name: True),
)
"""How :func:`profile_training_step` splits the compiled update: Inductor's fused kernels are named
``graph_<n>_cpp_fused_<ops>`` with kernel profiling on, so the activations' kernels are told apart from the
rest (the loss, the GAE recomputed in every minibatch, the gradient-norm clip and Adam); what matches nothing
(Dynamo's guards, the graphs' Python wrappers, small ATen calls) is the framework's."""


def profile_training_step(variant: str, envs: int, threads: int) -> dict[str, Any]:
    """Where one training step's time goes: the rollout split into the simulator (``env.step`` of the car
    batch: dynamics, reward, delay line, observations, resets), the policy's sampling and the rest (the
    time-adaptive wrapper's hold bookkeeping, storage, Python); the update split by :data:`UPDATE_PARTS` from
    ``torch.profiler``'s self times, scaled to the update's unprofiled wall-clock. ``gae_s`` times the
    semi-Markov GAE alone, compiled at one minibatch's shapes, for all minibatches of the step (it is part
    of the fused kernels)."""
    import torch._inductor.config as inductor_config
    from torch.profiler import ProfilerActivity, profile

    from tarc_core.smdp import gae

    with inductor_config.patch({"cpp.enable_kernel_profile": True}):  # names each fused kernel in the profile
        runner = _our_runner(variant, envs, threads)
        cfg = runner.cfg
        runner.learn(1)  # warm-up: compiles the simulator and the update for these shapes
        rollout_parts: dict[str, float] = {}
        sim, policy = runner.env.env, runner.policy
        step, sample = sim.step, policy.sample
        sim.step, policy.sample = _timed(rollout_parts, "simulator", step), _timed(rollout_parts, "policy sampling", sample)
        t = time.perf_counter()
        storage = runner._rollout(runner.cost)
        rollout_s = time.perf_counter() - t
        sim.step, policy.sample = step, sample
        rollout_parts["wrapper, storage, Python"] = rollout_s - sum(rollout_parts.values())
        state = {k: v.clone() for k, v in runner.policy.state_dict().items()}
        opt_state = runner.optimizer.state_dict()
        t = time.perf_counter()
        runner._update(storage)
        update_s = time.perf_counter() - t
        runner.policy.load_state_dict(state)
        runner.optimizer.load_state_dict(opt_state)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            runner._update(storage)
        self_us = {part: 0.0 for part, _ in UPDATE_PARTS}
        for event in prof.key_averages():
            part = next(p for p, belongs in UPDATE_PARTS if belongs(event.key))
            self_us[part] += event.self_cpu_time_total
        total_us = sum(self_us.values())
        update_parts = {part: update_s * us / total_us for part, us in self_us.items()}
        mb = next(storage.minibatches(cfg.num_minibatches, cfg.batch_size, torch.Generator().manual_seed(0),
                                      runner.device))
        values = runner.policy.value(mb["critic_obs"]).detach()
        args = (mb["reward"], values, values, mb["steps"], mb["terminated"], mb["truncated"], cfg.gamma, cfg.gae_lambda)
        compiled_gae = torch.compile(gae, dynamic=False, options={"cpp.threads": threads})
        compiled_gae(*args)
        n = cfg.num_minibatches * cfg.num_updates_per_batch
        t = time.perf_counter()
        for _ in range(n):
            compiled_gae(*args)
        gae_s = time.perf_counter() - t
    decisions = cfg.decisions_per_training_step
    return {"variant": variant, "envs": envs, "threads": threads, "decisions": decisions,
            "env_steps": int(storage.data["steps"].sum()), "rollout_s": rollout_s, "update_s": update_s,
            "rollout_parts_s": rollout_parts, "update_parts_s": update_parts, "gae_s": gae_s,
            "ms_per_1000_decisions": 1e6 * (rollout_s + update_s) / decisions}


def profile(threads: int, configs=VS_JAX_CONFIGS) -> dict[str, Any]:
    """:func:`profile_training_step` for each ``(variant, cars)`` of ``configs``, with the authors' decisions/s
    from the last ``vs-jax`` run in the results file where it has them (for the figure's reference lines)."""
    previous = json.loads(OUT.read_text()).get("ppo_vs_jax", {}) if OUT.exists() else {}
    out: dict[str, Any] = {"threads": threads, "load_average_before": os.getloadavg(), "configs": {}}
    for variant, envs in configs:
        key = f"{variant}_{envs}"
        row = profile_training_step(variant, envs, threads)
        theirs = previous.get("configs", {}).get(key, {}).get("theirs")
        if theirs:
            row["theirs_ms_per_1000_decisions"] = 1e6 / theirs["decisions_per_s"]
        out["configs"][key] = row
        parts = {**row["rollout_parts_s"], **row["update_parts_s"]}
        total = row["rollout_s"] + row["update_s"]
        print(f"{key} ({threads} thread{'s' if threads > 1 else ''}): {row['ms_per_1000_decisions']:.1f} ms per 1000 "
              "decisions; " + ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in parts.items())
              + f"; GAE alone {100 * row['gae_s'] / total:.1f}%", flush=True)
    out["load_average_after"] = os.getloadavg()
    return out


def plot_profile(res: dict[str, Any], path: Path) -> None:
    """Stacked bars, one per configuration: milliseconds per 1000 decisions by part, the authors' time and
    two thirds of it (the 1.5x target) marked where known."""
    from benchmarks.study import pyplot, save_figure

    plt = pyplot()
    rows = list(res["configs"].items())
    parts = list(rows[0][1]["rollout_parts_s"]) + list(rows[0][1]["update_parts_s"])
    colors = plt.get_cmap("tab10").colors
    fig, ax = plt.subplots(figsize=(9, 0.9 * len(rows) + 1.8))
    for y, (key, row) in enumerate(rows):
        left = 0.0
        seconds = {**row["rollout_parts_s"], **row["update_parts_s"]}
        for j, part in enumerate(parts):
            width = 1e6 * seconds[part] / row["decisions"]
            ax.barh(y, width, left=left, color=colors[j % len(colors)], label=part if y == 0 else None)
            left += width
        if "theirs_ms_per_1000_decisions" in row:
            theirs = row["theirs_ms_per_1000_decisions"]
            ax.plot([theirs] * 2, [y - 0.45, y + 0.45], color="k", lw=2, label="authors' JAX" if y == 0 else None)
            ax.plot([theirs / 1.5] * 2, [y - 0.45, y + 0.45], color="k", lw=2, ls=":",
                    label="1.5x faster than theirs" if y == 0 else None)
    longest = max(1e6 * (row["rollout_s"] + row["update_s"]) / row["decisions"] for _, row in rows)
    ax.set_xlim(0, 1.45 * longest)  # room on the right for the legend
    ax.set_yticks(range(len(rows)), [k.replace("_", ", ") + " cars" for k, _ in rows])
    ax.invert_yaxis()
    threads = res["threads"]
    save_figure(fig, f"Where a PPO training step's time goes ({threads} thread{'s' if threads > 1 else ''})", path,
                (ax, "ms per 1000 decisions (rollout parts, then update parts)", ""))


def run_theirs(jax_python: str, checkout: str, args: list[str], cores: list[int]) -> dict[str, Any]:
    """benchmarks/rccar_speed_jax.py with ``args`` in the authors' Python, pinned to ``cores``: its JSON line."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parent / "rccar_speed_jax.py"
    proc = subprocess.run([jax_python, str(script), "--checkout", checkout, *args], capture_output=True, text=True,
                          preexec_fn=lambda: os.sched_setaffinity(0, cores), env={**os.environ, "JAX_PLATFORMS": "cpu"})
    if proc.returncode != 0:
        print(proc.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"the authors' benchmark failed (exit {proc.returncode}); its stderr is above")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def theirs_decisions_per_s(jax_python: str, checkout: str, variant: str, envs: int, steps: int,
                           cores: list[int]) -> dict[str, Any]:
    """The authors' jitted training steps, in their Python, pinned to ``cores``."""
    return run_theirs(jax_python, checkout, ["--variant", variant, "--envs", str(envs), "--batch-size", str(envs // 2),
                                             "--steps", str(steps), "--repeats", "2"], cores)


def vs_jax(jax_python: str | None, checkout: str | None, steps: int, rounds: int, threads: int,
           our_threads: int | None = None, configs=VS_JAX_CONFIGS) -> dict[str, Any]:
    """Ours and theirs, alternating ``rounds`` times per configuration; the best of each is kept. Both run on
    the same ``threads`` cores; ``our_threads`` (default ``threads``) is how many threads ours uses on them (on
    a busy machine torch's OpenMP threads wait for each other at every op, so one thread can be faster)."""
    our_threads = threads if our_threads is None else our_threads
    cores = _pin_cores(threads)
    authors = _authors_checkout(jax_python, checkout)
    if authors is None:
        print("vs-jax: no --jax-python / --checkout of the authors' code given (or not found): timing ours only")
    out: dict[str, Any] = {"cores": cores, "threads": threads, "our_threads": our_threads, "training_steps_per_timing": steps, "rounds": rounds,
                           "load_average_before": os.getloadavg(), "configs": {}}
    for variant, envs in configs:
        key = f"{variant}_{envs}"
        ours, theirs = [], []
        for _ in range(rounds):
            ours.append(ours_decisions_per_s(variant, envs, steps, our_threads))
            if authors is not None:
                theirs.append(theirs_decisions_per_s(jax_python, authors, variant, envs, steps, cores))
        best = max(ours, key=lambda r: r["decisions_per_s"])
        floor = gemm_floor(variant, envs, threads)
        floor_openblas = gemm_floor(variant, envs, threads, library="numpy")
        # the most our design can reach: its rollout as measured plus an update that were its GEMMs alone (faster BLAS)
        bound = best["decisions_per_s"] * best["seconds"] / (best["split_s"]["rollout"] + best["training_steps"]
                                                             * min(floor["seconds"], floor_openblas["seconds"]))
        row: dict[str, Any] = {"ours": best, "ours_all": [r["decisions_per_s"] for r in ours], "gemm_floor": floor,
                               "gemm_floor_openblas": floor_openblas, "rollout_plus_floor_decisions_per_s": bound}
        if theirs:
            tb = max(theirs, key=lambda r: r["decisions_per_s"])
            row.update(theirs=tb, theirs_all=[r["decisions_per_s"] for r in theirs],
                       ours_over_theirs=best["decisions_per_s"] / tb["decisions_per_s"])
        out["configs"][key] = row
        if theirs:
            row["floor_over_theirs"] = floor["decisions_per_s"] / row["theirs"]["decisions_per_s"]
            row["rollout_plus_floor_over_theirs"] = bound / row["theirs"]["decisions_per_s"]
        print(f"{key}: ours {best['decisions_per_s'] / 1e3:.1f}k decisions/s (update {100 * best['update_fraction']:.0f}%)"
              + (f", theirs {row['theirs']['decisions_per_s'] / 1e3:.1f}k, ratio {row['ours_over_theirs']:.2f}"
                 if theirs else "")
              + f"; the update's GEMMs alone: {floor['decisions_per_s'] / 1e3:.1f}k decisions/s "
                f"({floor['gflop_per_s']:.0f} GFLOP/s; OpenBLAS {floor_openblas['gflop_per_s']:.0f})"
              + (f" = {row['floor_over_theirs']:.2f} x theirs" if theirs else "")
              + f"; our rollout plus those GEMMs: {bound / 1e3:.1f}k decisions/s"
              + (f" = {row['rollout_plus_floor_over_theirs']:.2f} x theirs" if theirs else ""), flush=True)
    out["load_average_after"] = os.getloadavg()
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rccar_speed", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sim")
    s.add_argument("--envs", type=int, default=2048)
    s.add_argument("--steps", type=int, default=300)
    s.add_argument("--threads", type=int, default=2)
    s.add_argument("--rounds", type=int, default=1, help="alternating timings of our compiled step and theirs")
    s.add_argument("--jax-python", default=None, help="a Python with jax and brax: also time the authors' simulator")
    s.add_argument("--checkout", default=None, help="local checkout of the authors' code")
    q = sub.add_parser("ppo")
    q.add_argument("--from-study", action="store_true", help="use the study's seed-0 PPO-30Hz and TARC-4 runs")
    q.add_argument("--work", default="~/.cache/tarc/rccar_study")
    q.add_argument("--minutes", type=float, default=15.0)
    q.add_argument("--envs", type=int, default=256)
    q.add_argument("--which", choices=("both", "ppo30", "tarc4"), default="both")
    q.add_argument("--chunk", type=int, default=500_000, help="env steps between parking checks")
    q.add_argument("--no-compile", action="store_true")
    v = sub.add_parser("vs-jax", help="PPO training throughput, ours vs the authors' JAX code, side by side")
    v.add_argument("--jax-python", default=None, help="a Python with jax and brax (the authors' half is skipped without)")
    v.add_argument("--checkout", default=None, help="local checkout of the authors' code")
    v.add_argument("--steps", type=int, default=2, help="training steps per timing (default: 2)")
    v.add_argument("--rounds", type=int, default=2, help="alternating timings per side and configuration")
    v.add_argument("--threads", type=int, default=2, help="cores both sides are pinned to (default: 2)")
    v.add_argument("--our-threads", type=int, default=None,
                   help="torch threads of our half on those cores (default: --threads)")
    f = sub.add_parser("profile", help="where a PPO training step's time goes, per configuration (and a figure)")
    f.add_argument("--threads", type=int, default=1, help="torch threads (default: 1, as the studies train)")
    known = {f"{v}_{n}": (v, n) for v, n in VS_JAX_CONFIGS}
    for sp in (v, f):
        sp.add_argument("--configs", default=",".join(known), help="comma-separated VARIANT_CARS (default: all four)")
    args = p.parse_args(argv)
    if args.cmd in ("profile", "vs-jax"):
        bad = [c for c in args.configs.split(",") if c not in known]
        if bad:
            p.error(f"--configs: unknown {', '.join(bad)}; allowed: {', '.join(known)}")
        configs = [known[c] for c in args.configs.split(",")]
    if args.cmd == "profile":
        if args.threads < 1:
            p.error(f"--threads must be >= 1, got {args.threads}")
        res = profile(args.threads, configs)
        _merge(f"profile_{args.threads}_thread{'s' if args.threads > 1 else ''}", res)
        plot_profile(res, RESULTS / f"rccar_speed_profile_{args.threads}t.png")
        return
    if args.cmd == "vs-jax":
        if args.steps < 1 or args.rounds < 1 or args.threads < 1:
            p.error("--steps, --rounds and --threads must be >= 1")
        if args.our_threads is not None and not 1 <= args.our_threads <= args.threads:
            p.error(f"--our-threads must be in 1..{args.threads} (--threads), got {args.our_threads}")
        key = "ppo_vs_jax" if len(configs) == len(known) else "ppo_vs_jax_" + args.configs.replace(",", "_")
        _merge(key, vs_jax(args.jax_python, args.checkout, args.steps, args.rounds, args.threads, args.our_threads,
                           configs))  # a subset of the configurations goes under its own key
        return
    if args.cmd == "sim":
        if args.envs < 1 or args.steps < 1 or args.threads < 1 or args.rounds < 1:
            p.error("--envs, --steps, --threads and --rounds must be >= 1")
        res = sim_throughput(args.envs, args.steps, args.threads, args.jax_python, args.checkout, args.rounds)
        _merge("sim" if args.envs == 2048 else f"sim_{args.envs}", res)
        print(f"RC-car sim, {res['num_envs']} cars, {res['threads']} threads: compiled "
              f"{res['compiled']['env_steps_per_s'] / 1e6:.2f}M env steps/s ({res['compiled']['ms_per_step']:.2f} ms/step), "
              f"eager {res['eager']['env_steps_per_s'] / 1e6:.3f}M/s; compiled / eager = {res['compiled_over_eager']:.1f}x; "
              f"target 1M/s {'met' if res['meets_target'] else 'NOT met'} (load average "
              f"{res['load_average_before'][0]:.1f} on {res['cpus']} CPUs)"
              + (f"; the authors' {res['theirs']['env_steps_per_s'] / 1e6:.2f}M/s, ours / theirs = "
                 f"{res['ours_over_theirs']:.2f}" if "theirs" in res else ""))
    else:
        work = Path(args.work).expanduser()
        res = ppo_from_study(work) if args.from_study else ppo_here(args.minutes, args.envs, work, args.which,
                                                                    args.chunk, not args.no_compile)
        _merge("ppo_from_study" if args.from_study else "ppo_trained_here", res)
        print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
