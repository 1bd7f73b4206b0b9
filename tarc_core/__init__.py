"""tarc_core: the TARC method (time-adaptive control under a query budget), robot-agnostic, in torch.

Modules (imported lazily, so ``import tarc_core`` stays light):
    smdp        per-decision reward (eq. 3), semi-Markov GAE and TD target, query ratios
    lagrangian  dual ascent on the query cost for a hard budget K (eq. 4)
    vec_env     the batched torch environment protocol
    wrappers    time-adaptive wrappers (batched torch envs and gymnasium envs)
    metrics     queries per 1000 steps, control frequency, command travel, returns
    stats       seed-level bootstrap CI, exact permutation test, TOST equivalence
    ppo         PPO on the semi-Markov problem (algorithm, storage, runner, checkpoint)
    sac         SAC on decision transitions (learner); replay: its replay buffer
    modules     the actor-critic with a Gaussian action head and a categorical duration head
    networks    the MLP helper, the critic ensemble, the squashed Gaussian head
    normalizer  running observation normaliser
    logger      TensorBoard scalars + progress bar of every training loop
    allocator   glibc malloc settings that keep freed CPU memory for reuse (faster CPU updates)
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "penalize": "smdp",
    "decision_rewards": "smdp",
    "gae": "smdp",
    "td_target": "smdp",
    "discounted_query_ratio": "smdp",
    "decision_query_ratio": "smdp",
    "lowest_query_ratio": "smdp",
    "DualAscent": "lagrangian",
    "VecEnv": "vec_env",
    "TimeAdaptiveVecEnv": "wrappers",
    "TimeAdaptiveWrapper": "wrappers",
    "box_to_duration": "wrappers",
    "PPOConfig": "ppo",
    "PPORunner": "ppo",
    "load_policy": "ppo",
    "compute_ppo_loss": "ppo",
    "RolloutStorage": "ppo",
    "SAC": "sac",
    "SACConfig": "sac",
    "TrainLogger": "logger",
    "ActorCritic": "modules",
    "RunningNormalizer": "normalizer",
    "queries_per_1000_steps": "metrics",
    "mean_control_frequency": "metrics",
    "command_travel": "metrics",
    "episode_returns": "metrics",
    "bootstrap_ci": "stats",
    "permutation_test": "stats",
    "permutation_p_floor": "stats",
    "tost": "stats",
    "retain_freed_memory": "allocator",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    if name in ("smdp", "lagrangian", "vec_env", "wrappers", "metrics", "stats", "ppo", "sac", "replay",
                "modules", "networks", "normalizer", "logger", "allocator"):
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
