"""Our Go1 env against MuJoCo Playground's own, in distribution: how long an untrained policy survives.

    python -m benchmarks.go1_playground [--jax-python J] [--envs 256] [--steps 300]

Both envs run the nominal model (no domain randomisation), no pushes (Playground's default), from their own
random starts, under two fixed policies: zero actions (the default pose held) and tanh(N(0, 0.693)) actions,
the initial policy of brax PPO (softplus(0) = 0.693) and of ours. Per env and policy: the fraction that has
not flipped after ``--steps`` control steps, the mean episode length up to then, and the reward per step.

Why it matters: the reward is clipped at 0 per step and a fall is free, so while an untrained policy falls
within a second the task reward is ~0 and a query cost c per decision makes falling optimal (the TARC-4
collapse of the Go1 study). This shows that Playground's env behaves the same, i.e. that the collapse is not
a defect of ours. Trajectories cannot match step for step (different random starts, and Playground's MJX /
MJWarp physics is float32); the statistics can.

``--jax-python``: a Python with JAX and ``mujoco_playground`` (``benchmarks/go1_playground_jax.py`` runs
there, on Menagerie's Go1 from ``tarc go1 setup``); without it only our half runs. Writes
``benchmarks/results/go1_playground.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
STD = 0.693


def ours(envs: int, steps: int, seed: int) -> list[dict[str, Any]]:
    import numpy as np
    import torch

    from robots.go1.env import Go1VecEnv

    out = []
    for policy in ("zero", "tanh-normal"):
        env = Go1VecEnv(num_envs=envs, seed=seed, pushes=False, domain_randomization=False)
        env.reset(seed=seed)
        gen = torch.Generator().manual_seed(seed + 1)
        alive, length, ret = np.ones(envs, bool), np.zeros(envs), np.zeros(envs)
        for _ in range(steps):
            a = torch.zeros(envs, 12) if policy == "zero" else torch.tanh(STD * torch.randn(envs, 12, generator=gen))
            _, r, term, trunc, _ = env.step(a)
            ret += r.numpy() * alive
            length += alive
            alive &= ~(term.numpy() | trunc.numpy())
        env.close()
        out.append({"policy": policy, "survival": float(alive.mean()), "mean_length": float(length.mean()),
                    "reward_per_step": float((ret / length).mean())})
    return out


def theirs(jax_python: str, envs: int, steps: int, seed: int) -> list[dict[str, Any]]:
    from robots.go1.assets import require_model

    script = Path(__file__).with_name("go1_playground_jax.py")
    cmd = [jax_python, str(script), "--menagerie", str(require_model().parent), "--envs", str(envs),
           "--steps", str(steps), "--seed", str(seed), "--std", str(STD)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"go1_playground: the Playground half failed ({jax_python}):\n{proc.stderr[-2000:]}")
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def _survival_ci(p: float, n: int) -> list[float]:
    """Wilson 95% interval of a survival fraction over n envs."""
    z = 1.96
    mid, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, mid - half), min(1.0, mid + half)]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m benchmarks.go1_playground", description=__doc__.splitlines()[0])
    p.add_argument("--jax-python", default=None, help="a Python with JAX and mujoco_playground (else ours only)")
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=300, help="control steps (50 Hz) per env")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.envs < 1 or args.steps < 1:
        p.error(f"--envs and --steps must be >= 1, got {args.envs} and {args.steps}")
    rec: dict[str, Any] = {"envs": args.envs, "steps": args.steps, "seed": args.seed, "policy_std": STD,
                           "ours": ours(args.envs, args.steps, args.seed)}
    if args.jax_python:
        rec["playground"] = theirs(args.jax_python, args.envs, args.steps, args.seed)
    else:
        print("go1_playground: no --jax-python given; measuring ours only", file=sys.stderr)
    for side in ("ours", "playground"):
        for row in rec.get(side, []):
            row["survival_ci"] = _survival_ci(row["survival"], args.envs)
            print(f"{side:10s} {row['policy']:12s} survives {args.steps} steps: {row['survival']:.3f} "
                  f"[{row['survival_ci'][0]:.3f}, {row['survival_ci'][1]:.3f}], mean length {row['mean_length']:.1f}, "
                  f"reward/step {row['reward_per_step']:.2e}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "go1_playground.json").write_text(json.dumps(rec, indent=2) + "\n")
    return rec


if __name__ == "__main__":
    main()
