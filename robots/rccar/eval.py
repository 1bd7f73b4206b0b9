"""Evaluate a trained RC-car policy on a fixed set of evaluation episodes (paper section 4-5).

Every method is scored on the same episodes (same seed: same start poses and car parameters) and
with the same query cost c, baselines included:

* penalised reward  sum_t r_t - c * queries   (the Lagrangian's objective, c = 0.1 by default);
* unpenalised reward sum_t r_t;
* mean control frequency f_max / mean hold (Hz), queries per episode and the realised discounted
  query ratio (1 - gamma) sum_t gamma^t q_t / (1 - gamma^T) that a budget K constrains (eq. 1);
* total throttle travel sum_t |tau_t - tau_{t-1}| of the throttle the motor receives (the delayed,
  applied command; the paper's hardware wear metric), steering travel alike;
* parked fraction (the hardware's success test met at some step) and the fraction of episodes
  that stay inside the hardware arena.

:func:`evaluate` returns the JSON-able summary (from the common rollout, ``robots.common.rollout``);
:func:`plot_episode` draws one episode: the path in the plane coloured by hold duration and the
control frequency over time; :func:`run_eval` is ``tarc rccar eval``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from robots.common.rollout import first_episodes
from robots.common.run import open_run, run_dir_of
from robots.common.spec import EvalOptions
from robots.rccar import task
from robots.rccar.config import F_MAX, RCCarTrainConfig, make_env
from tarc_core import metrics
from tarc_core.ppo import load_policy
from tarc_core.settings import setting
from tarc_core.smdp import discounted_query_ratio

__all__ = ["EVAL_SEED", "RCCarEvalOptions", "evaluate", "plot_episode", "run_eval"]

EVAL_SEED = 20240
"""Seed of the fixed evaluation set (start poses and car parameters) shared by every method."""


@torch.no_grad()
def evaluate(checkpoint: str | Path, episodes: int = 100, cost: float = 0.1, seed: int = EVAL_SEED,
             starts: str = "eval", domain_randomization: bool = True, deterministic: bool = True,
             keep_traces: bool = True) -> dict[str, Any]:
    """Run ``episodes`` evaluation episodes (one per car, in parallel) with the checkpoint's policy.

    Returns means over episodes plus per-episode lists; with ``keep_traces`` also the per-step
    trace of episode 0 (under ``"trace"``, for :func:`plot_episode`)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if cost < 0:
        raise ValueError(f"cost must be >= 0, got {cost}")
    _, ckpt, cfg = open_run(checkpoint, RCCarTrainConfig)
    policy, ppo_cfg = load_policy(ckpt)
    env = make_env(cfg, gamma=ppo_cfg.gamma, num_envs=episodes, starts=starts, seed=seed, record=True,
                   compile=False, domain_randomization=domain_randomization)
    roll = first_episodes(policy, env, seed=seed, deterministic=deterministic)
    n, T = episodes, roll.episode_steps
    states, applied = roll.first_episode("state"), roll.first_episode("applied_action")
    rewards = roll.first_episode("reward")
    travel = metrics.command_travel(applied.double())                       # [n, 2]
    queries = roll.episode_queries.double()
    q_flags = roll.query_flags()
    penalized, unpenalized = metrics.episode_returns(rewards.double(), q_flags, cost)
    # eq. 1 on the ratio scale, normalised so that querying every step gives exactly 1
    gamma = ppo_cfg.gamma
    query_ratio = discounted_query_ratio(q_flags, gamma) / (1.0 - gamma**T)
    parked = task.is_parked(states).any(0)
    in_box = task.in_safety_box(states).all(0)
    final_dist = task.goal_distance(states[-1])
    steps_first = roll.holds()
    hold_hist = metrics.hold_histogram(steps_first, env.max_hold).tolist()
    torch.testing.assert_close(unpenalized, roll.episode_return, rtol=1e-4, atol=1e-3)  # trace and wrapper agree
    result: dict[str, Any] = {
        "checkpoint": str(ckpt), "label": cfg.label, "variant": cfg.variant, "max_hold": cfg.max_hold,
        "rate_hz": cfg.rate if cfg.variant == "fixed" else None, "budget": cfg.budget, "train_cost": cfg.cost,
        "episodes": n, "cost": cost, "seed": seed, "starts": starts, "domain_randomization": domain_randomization,
        "deterministic": deterministic,
        "penalized_reward": float(penalized.mean()),
        "unpenalized_reward": float(unpenalized.mean()),
        "control_frequency_hz": metrics.mean_control_frequency(steps_first, F_MAX),
        "queries_per_episode": float(queries.mean()),
        "queries_per_1000_steps": metrics.queries_per_1000_steps(queries, torch.full((n,), T)),
        "discounted_query_ratio": float(query_ratio.mean()),
        "throttle_travel": float(travel[:, 1].mean()),
        "steering_travel": float(travel[:, 0].mean()),
        "parked_fraction": float(parked.double().mean()),
        "in_box_fraction": float(in_box.double().mean()),
        "final_distance": float(final_dist.double().mean()),
        "hold_histogram": hold_hist,
        "per_episode": {
            "penalized_reward": penalized.tolist(), "unpenalized_reward": unpenalized.tolist(),
            "queries": roll.episode_queries.tolist(), "throttle_travel": travel[:, 1].tolist(),
            "parked": parked.tolist(),
        },
    }
    if keep_traces:
        result["trace"] = {"state": states[:, 0].tolist(), "applied_action": applied[:, 0].tolist(),
                           "reward": rewards[:, 0].tolist(), "hold": roll.hold_in_effect(0)}
    return result


def plot_episode(result: dict[str, Any], path: str | Path) -> Path:
    """Save a two-panel figure of evaluation episode 0: the path coloured by hold duration (with
    start, goal pose and arena) and the control frequency f_max / hold over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    tr = result["trace"]
    xy = torch.tensor(tr["state"])[:, :2].numpy()
    hold = torch.tensor(tr["hold"], dtype=torch.float64).numpy()
    max_hold = max(int(result["max_hold"]), 1) if result["variant"] == "tarc" else max(int(hold.max()), 1)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.4))
    segs = [[xy[t], xy[t + 1]] for t in range(len(xy) - 1)]
    lc = LineCollection(segs, cmap="viridis", norm=plt.Normalize(1, max(max_hold, 2)), linewidths=2.5)
    lc.set_array(hold[1:])
    ax0.add_collection(lc)
    fig.colorbar(lc, ax=ax0, label="hold duration (steps)")
    ax0.plot(*xy[0], "o", color="tab:red", label="start")
    ax0.plot(0.0, 0.0, "*", color="k", markersize=12, label="goal (0, 0, 0)")
    (x0, x1), (y0, y1) = task.SAFETY_BOX
    ax0.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], ":", color="gray", lw=1, label="arena")
    ax0.set_xlim(min(x0, xy[:, 0].min()) - 0.1, max(x1, xy[:, 0].max()) + 0.1)
    ax0.set_ylim(min(y0, xy[:, 1].min()) - 0.1, max(y1, xy[:, 1].max()) + 0.1)
    ax0.set_aspect("equal")
    ax0.set_xlabel("p_x (m)")
    ax0.set_ylabel("p_y (m)")
    ax0.legend(loc="lower left", fontsize=8)
    ax0.set_title(f"{result['label']}: path coloured by hold")
    t = torch.arange(len(hold)).numpy() / F_MAX
    freq = F_MAX / hold.clip(min=1)
    ax1.step(t, freq, where="post", color="tab:blue")
    ax1.axhline(result["control_frequency_hz"], ls="--", color="tab:orange",
                label=f"mean over episodes {result['control_frequency_hz']:.1f} Hz")
    ax1.set_ylim(0, F_MAX * 1.08)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("control frequency (Hz)")
    ax1.legend(fontsize=8)
    ax1.set_title(f"episode 0: unpenalised reward {sum(tr['reward']):.1f}, "
                  f"{result['per_episode']['queries'][0]} queries")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@dataclass
class RCCarEvalOptions(EvalOptions):
    """``tarc rccar eval`` flags: the common ones plus the start set, the nominal car and the plot."""

    starts: str = setting("eval", "eval: nominal pose +- noise (default); nominal: exactly the nominal pose; "
                          "train: the training starts", choices=("eval", "nominal", "train"))
    nominal_car: bool = setting(False, "no domain randomisation (the nominal car)")
    no_plot: bool = setting(False, "do not draw episode.png")


def run_eval(opts: RCCarEvalOptions) -> str:
    """``tarc rccar eval``: evaluate, write ``eval.json``, ``episode0_trace.json`` and ``episode.png``
    into ``opts.out`` (default ``<run>/eval``); returns the summary line."""
    run = run_dir_of(opts.checkpoint, RCCarTrainConfig)
    res = evaluate(opts.checkpoint, episodes=opts.episodes, cost=opts.cost,
                   seed=EVAL_SEED if opts.seed is None else opts.seed, starts=opts.starts,
                   domain_randomization=not opts.nominal_car, deterministic=not opts.stochastic)
    out = Path(opts.out).expanduser() if opts.out else run / "eval"
    out.mkdir(parents=True, exist_ok=True)
    if not opts.no_plot:
        res["plot"] = str(plot_episode(res, out / "episode.png"))
    trace = res.pop("trace", None)
    (out / "eval.json").write_text(json.dumps(res, indent=1))
    if trace is not None:
        (out / "episode0_trace.json").write_text(json.dumps(trace))
    return (f"{res['label']} over {res['episodes']} episodes (c = {res['cost']:g}): penalised "
            f"{res['penalized_reward']:.2f}, unpenalised {res['unpenalized_reward']:.2f}, "
            f"{res['control_frequency_hz']:.2f} Hz, {res['queries_per_episode']:.1f} queries, throttle travel "
            f"{res['throttle_travel']:.2f}, parked {100 * res['parked_fraction']:.0f}% -> {out / 'eval.json'}")
