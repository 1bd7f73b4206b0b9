"""Playground's own ``Go1JoystickFlatTerrain`` under fixed action distributions, measured the way
``benchmarks.go1_playground`` measures ours.

Run by that benchmark with a Python that has JAX and MuJoCo Playground, never imported by the project:

    JAX_PYTHON benchmarks/go1_playground_jax.py --menagerie DIR --envs 64 --steps 300 --seed 0

``--menagerie`` is a folder holding Menagerie's ``unitree_go1/`` (``tarc go1 setup`` provisions one), so
Playground does not try to clone Menagerie. The env runs as Playground registers it: no pushes (its default),
no domain randomisation (that lives in its training wrapper). Prints one JSON line per policy.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--menagerie", required=True, help="folder with Menagerie's unitree_go1/")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--std", type=float, default=0.693, help="std before the tanh of the noisy policy")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jp
    import numpy as np
    from mujoco_playground import registry
    from mujoco_playground._src import mjx_env

    mjx_env.MENAGERIE_PATH = Path(args.menagerie).expanduser()
    env = registry.load("Go1JoystickFlatTerrain")
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    n = args.envs
    for policy in ("zero", "tanh-normal"):
        state = reset(jax.random.split(jax.random.PRNGKey(args.seed), n))
        key = jax.random.PRNGKey(args.seed + 1)
        alive, length, ret = np.ones(n, bool), np.zeros(n), np.zeros(n)
        for _ in range(args.steps):
            key, k = jax.random.split(key)
            a = jp.zeros((n, 12)) if policy == "zero" else jp.tanh(args.std * jax.random.normal(k, (n, 12)))
            state = step(state, a)
            ret += np.asarray(state.reward) * alive
            length += alive
            alive &= ~(np.asarray(state.done) > 0)
        print(json.dumps({"policy": policy, "survival": float(alive.mean()), "mean_length": float(length.mean()),
                          "reward_per_step": float((ret / length).mean()),
                          "pushes": bool(env._config.pert_config.enable), "impl": str(getattr(env._config, "impl", ""))}),
              flush=True)


if __name__ == "__main__":
    main()
