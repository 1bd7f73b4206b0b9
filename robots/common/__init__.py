"""What every robot shares, written once: the robot contract, CLI flags, runs, evaluation rollouts, rng.

Modules, in the order data flows:
    spec     ``RobotSpec`` / ``Command`` / ``TrainConfig``: what a ``robots/<name>/`` package exports
    flags    command-line flags generated from an options dataclass, one-line value errors
    rng      counter-based per-(seed, env, episode) random streams for resets
    run      the run folder: PPO training (``PPORunner``), resume, ``metrics.json``; opening a run for eval
    rollout  the evaluation loop to every env's first episode end, its traces and query statistics

A robot package ``robots/<name>/`` holds ``sim`` (pure physics), ``task`` (reward, termination,
starts, domain randomisation), ``env`` (the batched ``VecEnv``), ``config`` (train config, PPO
preset, ``make_env``) and ``eval`` (its metrics), and exports ``SPEC``.
"""
