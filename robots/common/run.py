"""A training run in its folder: PPO through ``tarc_core.ppo.PPORunner``, resumable, with a learning curve.

The folder of one run holds ``checkpoint.pt`` (exact resume), TensorBoard events (written by the
runner), ``<robot>.json`` (the train config: how to rebuild the env for eval and resume) and
``metrics.json`` (the learning curve and final metrics). :func:`train` refuses to overwrite a run;
with ``resume`` it continues the checkpoint to a new ``steps`` with the saved settings.
:func:`open_run` is the other direction: a checkpoint (file or folder) -> the run's config.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robots.common.spec import RobotSpec, TrainConfig
from tarc_core.ppo import CHECKPOINT_NAME, PPORunner
from tarc_core.ppo.runner import LOSS_KEYS

__all__ = ["CURVE_KEYS", "METRICS_FILE", "train", "run_dir_of", "open_run"]

METRICS_FILE = "metrics.json"
CURVE_KEYS = ("env_steps", "wall_time", "episode_return", "episode_return_penalized", "queries_per_1000_steps",
              "mean_hold", "query_ratio", "cost", "unstable_resets", "fps", "action_std", *LOSS_KEYS)
"""Per-iteration entries of the runner's history kept in ``metrics.json``: the training signals and PPO's own
(losses, entropy, approximate KL and clip fraction: how much of each update the trust region let through)."""


def train(spec: RobotSpec, cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True,
          ppo_overrides: dict[str, Any] | None = None,
          callback: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Train one run of ``spec``'s robot into ``out``; with ``resume`` continue its checkpoint to
    ``cfg.steps`` (only ``cfg.RESUME_OVERRIDES`` are taken from ``cfg``). Returns the summary written
    to ``metrics.json`` (label, config, env steps, the learning curve with training wall-clock per
    iteration, final metrics); ``callback(metrics)`` runs after every PPO iteration."""
    out = Path(out).expanduser()
    ckpt = out / CHECKPOINT_NAME
    if resume:
        if not ckpt.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {ckpt}")
        saved = json.loads((out / cfg.RUN_CONFIG).read_text())
        cfg = type(cfg).from_dict({**saved, **{k: getattr(cfg, k) for k in cfg.RESUME_OVERRIDES}})
    elif ckpt.exists():
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    ppo_cfg = spec.ppo_config(cfg, **(ppo_overrides or {}))
    env = spec.make_env(cfg, gamma=ppo_cfg.gamma)
    out.mkdir(parents=True, exist_ok=True)
    (out / cfg.RUN_CONFIG).write_text(json.dumps({**cfg.record(), "gamma": ppo_cfg.gamma}, indent=1))
    if resume:
        runner = PPORunner.from_checkpoint(ckpt, env, out_dir=out, progress=progress, total_env_steps=cfg.steps,
                                           compile_update=ppo_cfg.compile_update, device=ppo_cfg.device)
    else:
        runner = PPORunner(env, ppo_cfg, out_dir=out, progress=progress)
    t_start = time.perf_counter()
    wall0 = float(runner.history[-1].get("wall_time", 0.0)) if runner.history else 0.0

    def stamp(m: dict) -> None:  # training wall-clock per iteration (kept in the checkpoint's history)
        m["wall_time"] = wall0 + time.perf_counter() - t_start
        if callback is not None:
            callback(m)

    history = runner.learn(cfg.steps, callback=stamp)
    curve = [{k: h[k] for k in CURVE_KEYS if k in h} for h in history]
    summary = {"label": cfg.label, "config": cfg.to_dict(), "env_steps": runner.env_steps, "curve": curve,
               "final": curve[-1] if curve else {}}
    (out / METRICS_FILE).write_text(json.dumps(summary, indent=1, allow_nan=True))
    return summary


def run_dir_of(checkpoint: str | Path, config_cls: type[TrainConfig]) -> Path:
    """The run folder of a checkpoint file or folder (where ``config_cls.RUN_CONFIG`` lives)."""
    p = Path(checkpoint).expanduser()
    run = p if p.is_dir() else p.parent
    if not (run / CHECKPOINT_NAME).is_file() and not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {p}")
    if not (run / config_cls.RUN_CONFIG).is_file():
        raise FileNotFoundError(f"{run} has no {config_cls.RUN_CONFIG}: not a run directory of "
                                f"`tarc {config_cls.ROBOT} train`")
    return run


def open_run(checkpoint: str | Path, config_cls: type[TrainConfig]) -> tuple[Path, Path, TrainConfig]:
    """``(run folder, checkpoint file, train config)`` of a checkpoint file or run folder."""
    run = run_dir_of(checkpoint, config_cls)
    ckpt = Path(checkpoint).expanduser()
    ckpt = ckpt / CHECKPOINT_NAME if ckpt.is_dir() else ckpt
    cfg = config_cls.from_dict(json.loads((run / config_cls.RUN_CONFIG).read_text()))
    return run, ckpt, cfg
