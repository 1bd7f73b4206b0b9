"""The authors' JAX/Brax RC-car PPO, timed the way ``benchmarks.rccar_speed vs-jax`` times ours.

Run by that benchmark with a Python that has JAX and Brax, never imported by the project:

    JAX_PYTHON benchmarks/rccar_speed_jax.py --checkout AUTHORS_CHECKOUT --variant tarc4 --envs 2048 ...
    JAX_PYTHON benchmarks/rccar_speed_jax.py --checkout AUTHORS_CHECKOUT --sim --variant ppo30 --envs 256 --steps 300

It builds the env and the PPO learner as the authors' RC-car launcher and experiment script do
(``RCCar(margin_factor=20, domain_randomization, sample_init_pos, dt_divisor=1)`` behind
``ActionDelayWrapper``; TARC-i additionally behind ``IHSwitchCostWrapper`` with holds in
[1, i] x dt, c = 0.1, the time in the state, and the learner's non-equidistant-time mode), jits
``steps`` of its ``training_step`` inside one ``lax.scan`` (its ``run_training`` recompiles every
epoch, so the jitted scan is what a long run amortises), runs it once to compile and then
``repeats`` times, and prints one JSON line: decisions per second (and env steps per second for
PPO-30Hz, where they are the same).

``--sim`` times the simulator alone instead: ``steps`` env steps of the learner's batched env (the
PPO-30Hz one: Brax's episode, vmap and auto-reset wrappers around the delayed RC car) with uniform
random actions, jitted inside one ``lax.scan``, and prints env steps per second.

Current JAX rejects ``jnp.clip(a_min=, a_max=)``, which the authors' code uses; the shim below
maps those names to ``min`` / ``max``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def _shim_clip(jnp) -> None:
    clip = jnp.clip

    def compat(x, min=None, max=None, a_min=None, a_max=None, **kw):  # noqa: A002 - jnp's own names
        return clip(x, a_min if min is None else min, a_max if max is None else max, **kw)

    jnp.clip = compat


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkout", required=True, help="folder of the authors' repository")
    p.add_argument("--variant", choices=("tarc4", "ppo30"), required=True)
    p.add_argument("--envs", type=int, default=2048)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--minibatches", type=int, default=32)
    p.add_argument("--steps", type=int, default=2, help="training steps per timed call")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--sim", action="store_true", help="time env steps of the batched simulator, not training")
    a = p.parse_args(argv)
    sys.path.insert(0, a.checkout)

    import jax
    import jax.numpy as jnp
    import jax.random as jr
    from jax.nn import swish

    _shim_clip(jnp)
    from envs.rccar.sim.rccar import RCCar
    from optimizer.ppo_mbpo.ppo_brax_env import PPO
    from utils import discrete_to_continuous_discounting
    from wrappers.ActionDelayWrapper import ActionDelayWrapper
    from wrappers.ih_switching_cost import ConstantSwitchCost, IHSwitchCostWrapper

    gamma, unroll, max_hold, cost = 0.9, 10, 4, 0.1
    env = ActionDelayWrapper(env=RCCar(margin_factor=20, domain_randomization=True, sample_init_pos=True,
                                       dt_divisor=1), action_delay=2.0)
    episode_steps = int(200 * env.base_dt / env.dt)
    extra = {}
    if a.variant == "tarc4":
        env = IHSwitchCostWrapper(env=env, num_integrator_steps=episode_steps, min_time_between_switches=env.dt,
                                  max_time_between_switches=max_hold * env.dt,
                                  switch_cost=ConstantSwitchCost(value=jnp.array(cost)), discounting=gamma,
                                  time_as_part_of_state=True)
        extra = dict(non_equidistant_time=True, min_time_between_switches=env.dt,
                     max_time_between_switches=max_hold * env.dt, env_dt=env.dt,
                     continuous_discounting=discrete_to_continuous_discounting(discrete_discounting=gamma, dt=env.dt))
    ppo = PPO(environment=env, num_timesteps=75_000_000, episode_length=episode_steps, action_repeat=1,
              num_envs=a.envs, num_eval_envs=32, lr=3e-4, wd=0.0, entropy_cost=1e-2, unroll_length=unroll,
              discounting=gamma, batch_size=a.batch_size, num_minibatches=a.minibatches, num_updates_per_batch=4,
              num_evals=20, normalize_observations=True, reward_scaling=1.0, max_grad_norm=1e5, clipping_epsilon=0.3,
              gae_lambda=0.95, policy_hidden_layer_sizes=(32,) * 5, policy_activation=swish,
              critic_hidden_layer_sizes=(128,) * 4, critic_activation=swish, deterministic_eval=True,
              normalize_advantage=True, wandb_logging=False, **extra)
    key = jr.PRNGKey(0)
    env_state = ppo.env.reset(jr.split(key, a.envs))
    if a.sim:
        actions = jr.uniform(jr.PRNGKey(1), (a.steps, a.envs, env.action_size), minval=-1.0, maxval=1.0)

        @jax.jit
        def epoch(carry):
            return jax.lax.scan(lambda s, u: (ppo.env.step(s, u), ()), carry, actions)

        carry = env_state
    else:
        @jax.jit
        def epoch(carry):
            return jax.lax.scan(ppo.training_step, carry, (), length=a.steps)

        carry = (ppo.init_training_state(key), env_state, key)
    t = time.perf_counter()
    carry, _ = epoch(carry)
    jax.block_until_ready(carry)
    compile_s = time.perf_counter() - t
    times = []
    for _ in range(a.repeats):
        t = time.perf_counter()
        carry, _ = epoch(carry)
        jax.block_until_ready(carry)
        times.append(time.perf_counter() - t)
    best = min(times)
    common = {"envs": a.envs, "seconds": times, "compile_s": compile_s, "jax": jax.__version__,
              "devices": [str(d) for d in jax.devices()]}
    if a.sim:
        print(json.dumps({"sim_steps": a.steps, "env_steps_per_s": a.steps * a.envs / best, **common}))
    else:
        decisions = a.steps * a.batch_size * a.minibatches * unroll
        print(json.dumps({"variant": a.variant, "batch_size": a.batch_size, "minibatches": a.minibatches,
                          "training_steps": a.steps, "decisions_per_s": decisions / best, **common}))


if __name__ == "__main__":
    main()
