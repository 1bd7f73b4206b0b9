"""Why the VLA study's steering learns what it learns: the training signals of every run.

    python -m benchmarks.vla_diagnostics [--work ~/.cache/tarc/vla_study]

Reads each committed run of ``benchmarks.vla_study`` (``results/vla_runs/<run>.json``) and the
TensorBoard log its trainer wrote in the study's work folder, and reports per run and per method:

* the learning signal: training episodes and how many succeeded (sparse reward: SAC sees success
  only through these);
* the critic: the mean Q of its training batches against the value a never-succeeding policy has
  at the run's final chunk length (the fixed point the TD targets move towards while nothing
  succeeds; a timeout is not terminal, so it is the infinite-horizon sum, see :func:`failure_value`);
  ``q_fraction`` near 1 means the critic has converged, near 0 that it is still in its transient;
* the critic against the data: the return that actually followed the training decisions
  (:func:`monte_carlo_value`); a batch-mean Q far above it is overestimation (an ensemble mean at a
  high update-to-data ratio, with few successes to fit);
* the chunk length chosen in training episodes (first and last episodes), the SAC temperature and
  the policy entropy at the end;
* for TARC's per-step reward, the break-even value ``-1 / (1 - gamma)``: with a critic that does not
  yet tell states apart, ``Q(s, L) = -sum_{j<L} gamma^j - c + gamma^L V`` gives
  ``Q(s, L + 1) - Q(s, L) = gamma^L (-1 - (1 - gamma) V)``, so one more held step costs more than it
  saves in bootstrapped query costs until ``V`` is below ``-1 / (1 - gamma)`` (-1000 at gamma =
  0.999; -1, failing forever, in success units): a critic above it pushes the actor towards short holds
  whatever c is (:func:`hold_gain`; both reported in the critic's units);
* for TARC runs, the trained critic itself (:func:`critic_by_length`): at the last decisions in the
  final checkpoint's replay, Q with the chunk length set to each L in [l_min, l_max] and the steering
  noise as taken, and the L the actor picks there;
* for every run, how far apart its critic's members are at those decisions (:func:`critic_spread`):
  how much lower the TD targets would be under each ensemble reduction (a random pair's min, mean -
  std, min of all) than under the mean, to set beside the overestimation.

Writes ``results/vla_diagnostics.json``, ``.md`` (a table per run) and ``.png``. The work folder is not
committed, so this runs where the study ran; a run whose log is not in this work folder keeps the row it was
last diagnosed with (not drawn: its curves are in its log only).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from benchmarks.study import seed_summary, write_json
from benchmarks.vla_study import DEFAULT_WORK, METHODS, PROBES, RESULTS, RUNS

TAIL = 20  # logged points averaged for an end-of-training value


def failure_value(gamma: float, length: float, cost: float, reward: str) -> float:
    """Value of holding chunks of ``length`` forever without success (the timeout bootstraps).

    ``reward="step"`` (TARC, eq. 3): each decision earns -sum_{j<L} gamma^j - c and is discounted
    by gamma^L, so V = -1 / (1 - gamma) - c / (1 - gamma^L). ``reward="query"`` (DSRL): -1 - c per
    query, V = -(1 + c) / (1 - gamma^L).
    """
    g_l = gamma**length
    if reward == "step":
        return -1.0 / (1.0 - gamma) - cost / (1.0 - g_l)
    return -(1.0 + cost) / (1.0 - g_l)


def hold_gain(gamma: float, length: int, cost: float, value: float) -> float:
    """``Q(s, L + 1) - Q(s, L)`` under a critic with the same value ``value`` in every state (eq. 3 reward)."""
    def q(n: int) -> float:
        return -sum(gamma**j for j in range(n)) - cost + gamma**n * value
    return q(length + 1) - q(length)


def monte_carlo_value(episodes: list[tuple[bool, int, float]], gamma: float, cost: float, reward: str) -> float:
    """The return that actually followed each training decision, averaged over the decisions of
    ``episodes`` (``(success, env steps, mean chunk length)`` each): what a critic fitted to this
    data should predict for the replayed decisions on average, to set beside the batch-mean Q.

    Decisions start every L steps (the episode's mean L, rounded). ``reward="step"`` (eq. 3): a
    decision of l held steps earns ``-sum_{j<l} gamma^j - c``; ``"query"`` (DSRL): ``-1 - c``, with 0
    for the -1 at the success query. A success ends the episode (terminal); a timeout bootstraps,
    here with :func:`failure_value` (the policy counted as never succeeding after it). Raw units: scale
    by the run's reward unit for success units, as for :func:`failure_value`.
    """
    import numpy as np

    values = []
    for success, steps, length in episodes:
        L = max(1, int(round(length)))
        starts = list(range(0, int(steps), L))
        rewards = []
        for i, t in enumerate(starts):
            held = min(L, int(steps) - t)
            if reward == "step":
                rewards.append(-sum(gamma**j for j in range(held)) - cost)
            else:
                rewards.append((0.0 if success and i == len(starts) - 1 else -1.0) - cost)
        tail = 0.0 if success else failure_value(gamma, L, cost, reward)
        for j, t in enumerate(starts):
            values.append(sum(gamma ** (starts[i] - t) * rewards[i] for i in range(j, len(starts)))
                          + gamma ** (int(steps) - t) * tail)
    return float(np.mean(values)) if values else float("nan")


def _final_decisions(run_dir: Path, states: int = 512):
    """The final checkpoint's policy and its replay's last ``states`` decisions ``(obs, actions)``, or None
    for a run without a checkpoint."""
    from safetensors.torch import load_file

    from tarc_vla.policy.modeling_tarc import TarcPolicy
    from tarc_vla.training.checkpoint import latest_checkpoint

    ck = latest_checkpoint(run_dir)
    if ck is None:
        return None
    policy = TarcPolicy.from_pretrained(str(ck / "pretrained_model"), local_files_only=True).eval()
    rb = load_file(str(ck / "training_state" / "replay.safetensors"))
    obs = {k[len("obs."):]: v[-states:] for k, v in rb.items() if k.startswith("obs.")}
    return policy, obs, rb["action"][-states:]


def critic_by_length(final, step: int = 5) -> dict[str, Any] | None:
    """The final checkpoint's critic against L, at its last replayed decisions (``final``, from
    :func:`_final_decisions`; the mean over them).

    Every L from ``l_min`` to ``l_max`` in steps of ``step`` (and ``l_max``) replaces the L coordinate
    of the stored steering action; returns the mean Q per L, its argmax and the actor's mean L at
    the same states, or None for a fixed-L run or a run without a checkpoint (``final`` None).
    """
    import torch

    from tarc_vla.policy.modeling_tarc import length_to_unit

    if final is None or not final[0].config.adaptive:
        return None
    policy, obs, actions = final
    cfg = policy.config
    lengths = sorted({*range(cfg.l_min, cfg.l_max + 1, step), cfg.l_max})
    q = []
    with torch.no_grad():
        for L in lengths:
            a = actions.clone()
            a[:, -1] = length_to_unit(torch.tensor(L), cfg.l_min, cfg.l_max)
            q.append(float(policy.critic(obs, a).mean()))  # mean over the ensemble and the states
        actor_l = float(policy.decide(obs).lengths.float().mean())
    return {"states": int(actions.shape[0]), "lengths": lengths, "q": q,
            "argmax_length": lengths[max(range(len(q)), key=q.__getitem__)], "actor_length_mean": actor_l}


def ensemble_shifts(qs, lcb_k: float = 1.0) -> dict[str, float]:
    """How far each Q-ensemble reduction sits below the members' mean, from the members' values ``qs``
    ``[E, B]`` (averaged over the B states): ``pair`` the expected min of a random pair (over all pairs),
    ``lcb`` the mean minus ``lcb_k`` std, ``min`` the min of all; with the members' std. A
    pessimistic reduction can only remove an overestimation about as large as these."""
    import itertools

    import torch

    qs = torch.as_tensor(qs, dtype=torch.float64)
    mean = qs.mean(0)
    pairs = torch.stack([torch.minimum(qs[i], qs[j]) for i, j in itertools.combinations(range(qs.shape[0]), 2)])
    std = qs.std(0)
    return {"members": int(qs.shape[0]), "std": float(std.mean()), "pair": float((pairs.mean(0) - mean).mean()),
            "lcb": float(-lcb_k * std.mean()), "min": float((qs.min(0).values - mean).mean())}


def critic_spread(final) -> dict[str, Any] | None:
    """The final checkpoint's critic members at its last replayed decisions as taken (``final``, from
    :func:`_final_decisions`; :func:`ensemble_shifts`), or None for a run without a checkpoint."""
    import torch

    if final is None:
        return None
    policy, obs, actions = final
    with torch.no_grad():
        qs = policy.critic(obs, actions)
    return {"states": int(actions.shape[0]), **ensemble_shifts(qs)}


def _scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(logdir), size_guidance={"scalars": 0})  # 0: keep every point
    ea.Reload()  # a resumed run's purge step drops the redone part (purge_orphaned_data)
    return {tag: [(e.step, e.value) for e in ea.Scalars(tag)] for tag in ea.Tags()["scalars"]}


def _tail(points: list[tuple[int, float]], n: int = TAIL) -> float:
    import numpy as np

    return float(np.mean([v for _, v in points[-n:]])) if points else float("nan")


def run_diagnostics(rec: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """One run's training signals (see the module doc) from its record, its TensorBoard log and its
    final checkpoint in ``run_dir``."""
    import numpy as np

    sc = _scalars(run_dir / "tensorboard")
    cfg = rec["config"]
    success = [v for _, v in sc.get("train/success", [])]
    lengths = [v for _, v in sc.get("train/chunk_length_mean", [])]
    steps = [v for _, v in sc.get("train/episode_length", [])]
    reward = "query" if cfg["dsrl"] else "step"
    cost = rec["train"]["final_cost"]
    final_l = float(np.mean(lengths[-5:])) if lengths else float(rec["checkpoints"][-1]["chunk_length"]["mean"])
    fixed = failure_value(cfg["sac"]["gamma"], final_l, cost, reward)
    scale = 1.0
    if cfg.get("reward_units", "env") == "success":  # the critic learns s (G - c): its fixed point is scaled too
        unit = cfg["policy"]["fixed_length"] if reward == "query" else 1
        scale = 1.0 - cfg["sac"]["gamma"] ** unit
    fixed *= scale
    episodes = list(zip([v > 0.5 for v in success], steps, lengths)) if len(success) == len(steps) == len(lengths) else []
    mc = scale * monte_carlo_value(episodes, cfg["sac"]["gamma"], cost, reward) if episodes else float("nan")
    q = _tail(sc.get("sac/q", []))
    final = _final_decisions(run_dir)  # read once for both probes of the trained critic
    return {
        "name": rec["name"], "method": rec["method"], "seed": rec["seed"], "env_steps": rec["train"].get("env_steps", 0),
        "train_episodes": len(success), "train_successes": int(sum(success)),
        "train_success_rate": float(np.mean(success)) if success else float("nan"),
        "train_chunk_length_first_episodes": float(np.mean(lengths[:5])) if lengths else float("nan"),
        "train_chunk_length_last_episodes": final_l,
        "q_final": q, "failure_value": fixed, "q_fraction": q / fixed, "q_monte_carlo": mc,
        # both in the critic's units: the formulas are in the env's, so Q is unscaled first and the results scaled
        "q_break_even": scale * -1.0 / (1.0 - cfg["sac"]["gamma"]) if reward == "step" else None,
        "hold_gain_final": (scale * hold_gain(cfg["sac"]["gamma"], round(final_l), cost, q / scale)
                            if reward == "step" else None),
        "alpha_init": cfg["sac"].get("init_temperature"), "alpha_final": _tail(sc.get("sac/alpha", [])), "entropy_final": _tail(sc.get("sac/entropy", [])),
        "critic_by_length": critic_by_length(final), "critic_spread": critic_spread(final),
        "reward": reward, "cost_final": cost,
        "curves": {"q": sc.get("sac/q", []), "success": sc.get("train/success", []),
                   "chunk_length": sc.get("train/chunk_length_mean", [])},
    }


def _committed_rows() -> dict[str, dict[str, Any]]:
    """The rows of the diagnostics written before, by run name (the work folder is not committed, so a run
    diagnosed on another machine keeps its row here)."""
    path = RESULTS / "vla_diagnostics.json"
    return {r["name"]: r for r in json.loads(path.read_text())["runs"]} if path.is_file() else {}


def diagnose(work: Path) -> dict[str, Any]:
    recs = [json.loads(p.read_text()) for p in sorted(RUNS.glob("*.json"))]
    logged = [r for r in recs if (work / r["name"] / "tensorboard").is_dir()]
    if not logged:
        raise SystemExit(f"vla_diagnostics: no run of {RUNS} has a TensorBoard log under {work}; "
                         "run it where `python -m benchmarks.vla_study run` ran (or pass --work)")
    before = _committed_rows()
    fresh = {r["name"]: run_diagnostics(r, work / r["name"]) for r in logged}
    # a run whose log is not here keeps the row it was last diagnosed with (no curves: not drawn)
    runs = [fresh[r["name"]] if r["name"] in fresh else {**before[r["name"]], "log_here": False}
            for r in recs if r["name"] in fresh or r["name"] in before]
    keys = ("train_episodes", "train_successes", "train_success_rate", "train_chunk_length_first_episodes",
            "train_chunk_length_last_episodes", "q_final", "failure_value", "q_fraction", "q_monte_carlo", "alpha_final",
            "entropy_final")
    methods = [m for m, _, _ in METHODS + PROBES if any(r["method"] == m for r in runs)]
    per_method = {}
    for m in methods:
        rs = [r for r in runs if r["method"] == m]
        per_method[m] = {k: seed_summary([r[k] for r in rs]) for k in keys}
    out = {"methods": per_method, "runs": [{k: v for k, v in r.items() if k != "curves"} for r in runs]}
    write_json(RESULTS / "vla_diagnostics.json", out)
    _plot([r for r in runs if "curves" in r], methods)
    _write_note(out["runs"])
    return out


def _write_note(runs: list[dict[str, Any]]) -> None:
    """``vla_diagnostics.md``: one row per run, and where the critic stands against the data."""
    lines = ["# VLA study: training signals per run", "",
             "Generated by `python -m benchmarks.vla_diagnostics` from the runs' TensorBoard logs (the study's work "
             "folder) and `vla_runs/*.json` (partial records included). Q: mean over the last logged training batches; "
             "returns that followed: the discounted return after each training decision, averaged over them; never "
             "succeeding: the value of a policy that never succeeds. All in the critic's units.", "",
             "| run | env steps | training episodes | successes | Q | returns that followed | never succeeding | "
             "temperature | entropy (nats) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['name']}{' (as last diagnosed: its log is not here)' if r.get('log_here') is False else ''} "
                     f"| {r['env_steps']:,} | {r['train_episodes']} | {r['train_successes']} | "
                     f"{r['q_final']:.3g} | {r['q_monte_carlo']:.3g} | {r['failure_value']:.3g} | {r['alpha_final']:.2g} | "
                     f"{r['entropy_final']:.1f} |")
    lines.append("")
    for r in runs:
        gap = r["q_final"] - r["q_monte_carlo"]
        if gap > 0.25 * abs(r["failure_value"]):
            lines.append(f"- **{r['name']}**: the critic's Q ({r['q_final']:.3g}) is above the returns that followed "
                         f"({r['q_monte_carlo']:.3g}) by {gap / abs(r['failure_value']):.0%} of the never-succeeding value, "
                         f"with {r['train_successes']} successes in {r['train_episodes']} training episodes: overestimation "
                         "(the ensemble's reduction decides how much of it reaches the TD targets).")
            spread = r.get("critic_spread")
            if spread and abs(spread["min"]) < 0.1 * gap:
                lines.append(f"  Its {spread['members']} critics agree at the last replayed decisions (std "
                             f"{spread['std']:.2g}; their min is {-spread['min']:.2g} below their mean, lcb "
                             f"{-spread['lcb']:.2g}, a random pair's min {-spread['pair']:.2g}): a more pessimistic "
                             f"reduction would lower the TD targets by less than a tenth of the gap ({gap:.2g}). The "
                             "members share the overestimation; it is not their disagreement.")
        else:
            lines.append(f"- **{r['name']}**: Q ({r['q_final']:.3g}) is within 25% of the never-succeeding value of the "
                         f"returns that followed ({r['q_monte_carlo']:.3g}).")
        init = r.get("alpha_init")
        if init and r["alpha_final"] < 0.1 * init:
            lines.append(f"  The temperature fell from {init:g} to {r['alpha_final']:.2g}: the entropy bonus no longer "
                         f"holds the policy's spread (entropy {r['entropy_final']:.1f} nats at the end).")
    (RESULTS / "vla_diagnostics.md").write_text("\n".join(lines + [""]))


def _plot(runs: list[dict[str, Any]], methods: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    colors = dict(zip([m for m, _, _ in METHODS + PROBES],
                      ("tab:blue", "tab:cyan", "tab:red", "tab:orange", "tab:purple", "tab:green")))
    fig, ((a, b), (c, d)) = plt.subplots(2, 2, figsize=(14, 9))
    for r in runs:
        col = colors[r["method"]]
        label = r["method"] if r["seed"] == min(x["seed"] for x in runs if x["method"] == r["method"]) else None
        q = r["curves"]["q"]
        if q:
            a.plot([s for s, _ in q], [v / r["failure_value"] for _, v in q], color=col, alpha=0.6, lw=1, label=label)
        s = r["curves"]["success"]
        if s:
            b.step([x for x, _ in s], np.cumsum([v for _, v in s]), where="post", color=col, alpha=0.6, lw=1, label=label)
        if r["method"].startswith("TARC") and r["curves"]["chunk_length"]:
            L = r["curves"]["chunk_length"]
            c.plot([x for x, _ in L], [v for _, v in L], "-o", ms=2, color=col, alpha=0.6, lw=1, label=label)
        cb = r["critic_by_length"]
        if cb:
            d.plot(cb["lengths"], [q - cb["q"][0] for q in cb["q"]], "-o", ms=3, color=col, alpha=0.7, lw=1, label=label)
            d.axvline(cb["actor_length_mean"], color=col, ls=":", lw=1)
    a.axhline(1.0, color="gray", ls="--", lw=1)
    a.set_title("(a) critic: batch mean Q / value of never succeeding")
    a.set_ylabel("fraction of the fixed point (1 = converged)")
    b.set_title("(b) learning signal: successful training episodes")
    b.set_ylabel("cumulative successes")
    c.set_title("(c) TARC: mean chunk length of each training episode")
    c.set_ylabel("L")
    d.set_title("(d) TARC final critic: Q(s, L) - Q(s, l_min)\n(dotted: the actor's mean L at the same states)")
    d.set_xlabel("chunk length L")
    d.set_ylabel("mean over the last replay decisions")
    for ax in (a, b, c, d):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    for ax in (a, b, c):
        ax.set_xlabel("env steps")
    fig.tight_layout()
    fig.savefig(RESULTS / "vla_diagnostics.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.vla_diagnostics", description=__doc__.split("\n\n")[0])
    p.add_argument("--work", default=DEFAULT_WORK, help="the study's work folder (run folders with TensorBoard logs)")
    args = p.parse_args(argv)
    work = Path(args.work).expanduser()
    if not work.is_dir():
        p.error(f"--work folder {args.work} does not exist")
    out = diagnose(work)
    for m, d in out["methods"].items():
        print(f"{m:12s} train successes {d['train_successes']['mean']:.1f}/{d['train_episodes']['mean']:.1f} episodes, "
              f"Q {d['q_final']['mean']:.3g} vs never-succeeding {d['failure_value']['mean']:.3g} "
              f"(fraction {d['q_fraction']['mean']:.2f}) and vs the returns that followed {d['q_monte_carlo']['mean']:.3g}, "
              f"L first/last episodes "
              f"{d['train_chunk_length_first_episodes']['mean']:.1f}/{d['train_chunk_length_last_episodes']['mean']:.1f}, "
              f"alpha {d['alpha_final']['mean']:.2g}, entropy {d['entropy_final']['mean']:.1f}")
    for r in (r for r in out["runs"] if r["critic_by_length"]):
        cb = r["critic_by_length"]
        print(f"  {r['name']}: final critic Q at L = {cb['lengths'][0]}..{cb['lengths'][-1]}: {cb['q'][0]:.4g}..{cb['q'][-1]:.4g} "
              f"(best L {cb['argmax_length']}), actor's L there {cb['actor_length_mean']:.1f}")
    for r in (r for r in out["runs"] if r["q_break_even"] is not None):
        side = "below (long holds pay)" if r["q_final"] < r["q_break_even"] else "above (short holds look cheaper)"
        print(f"  {r['name']}: Q {r['q_final']:.3g}, {side} the break-even {r['q_break_even']:.3g}; "
              f"Q(L+1) - Q(L) at L = {r['train_chunk_length_last_episodes']:.0f}: {r['hold_gain_final']:+.2g}")


if __name__ == "__main__":
    main()
