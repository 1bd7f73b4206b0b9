"""``tarc-vla base-eval``: the success rate of an unsteered pi0 base on LIBERO, over noise seeds.

The base runs with one of the latent-noise distributions of :mod:`tarc_vla.policy.noise` per query:
pi0's own i.i.d. N(0, 1) (``iid``), the zero noise (an untrained actor's mode), DSRL's tiled
Gaussian warm-up, a tiled uniform, or an untrained actor's samples ``m tanh(N(0, std))`` tiled or
full 50 x 32 (``--noise-std`` = the actor's ``--init-std``), so that a checkpoint can be compared
with its base under the same noise. ``length`` actions of each chunk are executed (default 20 = the
paper's QF = 20 baseline). Every noise seed plays the same episodes (official init states
``first_init_state + e``); the seed is the unit of the bootstrap CI.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tarc_core.settings import check_positive_int, flag_of, setting
from tarc_vla.env.libero_env import validate_task
from tarc_vla.policy.noise import NOISES, draw_noise

__all__ = ["BASE_NOISES", "BaseEvalConfig", "eval_key", "evaluate_base", "evaluate_base_seeds", "run_base_eval"]

BASE_NOISES = NOISES


def _pi0_chunk_size() -> int:
    """pi0's chunk length, read from lerobot's PI0Config."""
    from lerobot.policies.pi0 import PI0Config

    return PI0Config.__dataclass_fields__["chunk_size"].default


@dataclass
class BaseEvalConfig:
    """Rollouts of the unsteered base (see the module doc)."""

    suite: str = setting("libero_90", "LIBERO suite")
    task: int = setting(57, "task id within the suite")
    episodes: int = setting(10, "episodes per seed, from official init states 0..N-1")
    length: int = setting(20, "actions executed per pi0 chunk (20 = DSRL's QF)")
    seeds: list[int] = setting([0, 1, 2], "noise seeds (comma list); the seed is the unit of the CI")
    noise: str = setting("iid", "pi0's latent noise per query: iid N(0,1), zero (an untrained actor's mode), "
                         "gaussian-tiled (DSRL's warm-up), uniform-tiled, tanh-tiled / tanh-full (an untrained "
                         "actor's samples)", choices=tuple(BASE_NOISES))
    noise_std: float = setting(1.0, "std before the tanh of the tanh-* noises (the actor's --init-std)")
    magnitude: float = setting(1.0, "m of the uniform / tanh noises (the actor's action magnitude)")
    render_size: int | None = setting(None, "camera resolution (default: the base's recorded training resolution, "
                                      "else 256)")
    envs: int = setting(1, "parallel envs (one pi0 pass serves all)")
    first_init_state: int = 0

    def __post_init__(self) -> None:
        validate_task(self.suite, self.task)
        check_positive_int(self, "episodes", "envs")
        chunk = _pi0_chunk_size()
        if not 1 <= self.length <= chunk:
            raise ValueError(f"{flag_of(BaseEvalConfig, 'length')} {self.length} is outside [1, {chunk}] (pi0's chunk size)")
        if self.noise not in BASE_NOISES:
            raise ValueError(f"--noise {self.noise!r} is not one of {', '.join(BASE_NOISES)}")
        if not (self.noise_std > 0 and self.magnitude > 0):
            raise ValueError(f"--noise-std and --magnitude must be > 0, got {self.noise_std} and {self.magnitude}")
        if not self.seeds:
            raise ValueError("--seeds needs at least one seed, e.g. 0,1,2")
        self.seeds = [int(s) for s in self.seeds]

    @property
    def file_name(self) -> str:
        """Where ``tarc-vla base-eval`` writes this evaluation in a base folder by default, one file per
        noise, spread and chunk length: ``base_eval.json`` (i.i.d., the default L), else
        ``base_eval_<key>.json`` (:func:`eval_key`)."""
        key = eval_key(self.noise, self.noise_std, self.length)
        return "base_eval.json" if key == "iid" else f"base_eval_{key}.json"


def eval_key(noise: str, noise_std: float = 1.0, length: int | None = None) -> str:
    """The name of one evaluation of a base, as its default file carries it: ``<noise>[_std<S>][_L<L>]``, the
    std for the tanh noises where it is not 1 (the actor's ``init_std``), ``_L<L>`` where L is given and not
    the default (a fixed-L run's own L)."""
    std = f"_std{noise_std:g}" if noise.startswith("tanh") and noise_std != 1.0 else ""
    suffix = "" if length is None or length == BaseEvalConfig.length else f"_L{length}"
    return f"{noise}{std}{suffix}"


@torch.no_grad()
def evaluate_base(backbone, cfg: BaseEvalConfig, seed: int, progress: bool = True) -> dict:
    """Success rate of ``backbone`` (a ``Pi0Backbone``) on LIBERO with noise seed ``seed``."""
    from tqdm import tqdm

    from tarc_vla.env.libero_env import LiberoVecEnv

    from tarc_vla.env.libero_env import IMAGE_SIZE

    n = min(cfg.envs, cfg.episodes)
    size = cfg.render_size or getattr(backbone, "render_size", None) or IMAGE_SIZE
    env = LiberoVecEnv(cfg.suite, cfg.task, num_envs=n, seed=seed, image_size=size)
    g = torch.Generator().manual_seed(seed)
    episodes, next_ep = [], 0
    try:
        starts = [(cfg.first_init_state + e) % env.n_init_states for e in range(n)]
        obs = env.reset(list(range(n)), init_states=starts)
        next_ep = n
        running = np.ones(n, dtype=bool)
        calls = np.zeros(n, dtype=np.int64)
        bar = tqdm(total=cfg.episodes, desc="base eval", unit="ep", disable=not progress)
        while running.any():
            noise = draw_noise(cfg.noise, n, backbone.chunk_size, backbone.noise_dim, g, cfg.magnitude, cfg.noise_std)
            chunk = backbone.sample_chunk(obs, noise)
            res = env.run_chunks(chunk, np.full(n, cfg.length), running.copy())
            calls[running] += 1
            obs = res.obs
            for i in np.flatnonzero(running & (res.terminated | res.truncated)):
                episodes.append({"success": bool(res.success[i]), "env_steps": int(res.episode_steps[i]),
                                 "pi0_calls": int(calls[i]), "init_state": int(env.init_state_ids[i])})
                bar.update()
                if next_ep < cfg.episodes:
                    obs = env.reset([int(i)], init_states=[(cfg.first_init_state + next_ep) % env.n_init_states])
                    next_ep += 1
                    calls[i] = 0
                else:
                    running[i] = False
        bar.close()
    finally:
        env.close()
    succ = [e["success"] for e in episodes]
    return {"success_rate": float(np.mean(succ)), "episodes": len(episodes), "length": cfg.length,
            "noise": BASE_NOISES[cfg.noise], "noise_name": cfg.noise, "noise_std": cfg.noise_std, "render_size": size,
            "seed": seed, "per_episode": episodes}


def evaluate_base_seeds(backbone, cfg: BaseEvalConfig, progress: bool = True) -> dict:
    """:func:`evaluate_base` once per noise seed of ``cfg.seeds`` on the same init states; the per-seed
    success rates, their mean and bootstrap CI (the seed is the unit, as in the study)."""
    from tarc_core.stats import bootstrap_ci

    runs = [evaluate_base(backbone, cfg, s, progress) for s in cfg.seeds]
    rates = [r["success_rate"] for r in runs]
    ci = [float(x) for x in bootstrap_ci(rates)] if len(rates) >= 2 else [None, None]  # no CI from one seed
    return {"success_rate": float(np.mean(rates)), "success_rate_ci": ci,
            "per_seed": {str(s): r["success_rate"] for s, r in zip(cfg.seeds, runs)}, "seeds": list(cfg.seeds),
            "episodes_per_seed": cfg.episodes, "length": cfg.length, "first_init_state": cfg.first_init_state,
            "noise": runs[0]["noise"], "noise_name": cfg.noise, "noise_std": cfg.noise_std, "runs": runs}


def run_base_eval(base: str, cfg: BaseEvalConfig, device: str, out: Path | None, progress: bool) -> dict:
    """Load ``base``, measure it (:func:`evaluate_base_seeds`), print the summary line and write ``out``."""
    from tarc_vla.backbone.pi0 import Pi0Backbone
    from tarc_vla.policy.configuration_tarc import resolve_device

    bb = Pi0Backbone.load(base, device=resolve_device(device))
    ev = evaluate_base_seeds(bb, cfg, progress=progress)
    ev["base"] = base
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(ev, indent=2))
    print(json.dumps({k: ev[k] for k in ("success_rate", "success_rate_ci", "per_seed", "episodes_per_seed", "length")}))
    if out is not None:
        print(f"wrote {out}")
    return ev
