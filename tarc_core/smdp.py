"""Semi-Markov (decision-level) quantities of TARC.

A time-adaptive policy picks an action u and a duration (hold) at decision epochs t_n; u is held for
k_n steps and the next decision happens at t_{n+1} = t_n + k_n.  Optimising the Lagrangian of the
query-budget CMDP (eq. 1 / eq. 2) is then an ordinary MDP over decisions with the per-decision reward
of Proposition 1 (eq. 3):

    R_n = sum_{j < k_n} gamma^j r_{t_n + j}  -  c,

and the discount between consecutive decisions is gamma^{k_n} (appendix A, "Remark (training)").

All tensors are time-major: the first dimension is time (env steps ``T`` or decisions ``N``), any
batch dimensions ``*B`` follow.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "penalize",
    "decision_rewards",
    "gae",
    "td_target",
    "discounted_query_ratio",
    "decision_query_ratio",
    "lowest_query_ratio",
]


def _as_bool(x: Tensor | None, like: Tensor) -> Tensor:
    if x is None:
        return torch.zeros(like.shape, dtype=torch.bool, device=like.device)
    return x.to(device=like.device, dtype=torch.bool)


def penalize(reward, queries, cost):
    """The query cost applied once: ``reward - cost * queries`` (the one place it is computed).

    Per decision (``queries = 1``) this turns the unpenalised hold sum ``sum_{j<k} gamma^j r_j`` into
    eq. 3's ``R``; per episode it gives the penalised return ``sum_t r_t - c * (number of queries)``
    that every method is scored with. ``cost`` is the fixed c or the current dual variable lambda
    (eq. 4); tensors broadcast.
    """
    return reward - cost * queries


def decision_rewards(
    rewards: Tensor,
    durations: Tensor,
    gamma: float,
    cost: float | Tensor = 0.0,
    dones: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Per-decision reward of Proposition 1 (eq. 3) from a per-step reward sequence.

    Args:
        rewards: ``[T, *B]`` reward of every env step.
        durations: ``[N, *B]`` integer holds requested by the decisions, each >= 1. Decision 0 starts
            at step 0 and decision n + 1 starts where decision n stopped.
        gamma: discount factor in (0, 1].
        cost: the query cost c (= lambda), a float or a tensor broadcastable to ``[*B]``.
        dones: optional ``[T, *B]`` bool, True at the last step of an episode (terminated or truncated).
            A hold stops after such a step; the next decision starts at the next step (the next
            episode of an auto-resetting env).

    Returns:
        ``(R, k)``, both ``[N, *B]``: ``k_n`` is the number of steps actually executed, ``min(d_n, ...)``
        clipped by an episode end inside the hold and by the end of the reward sequence;
        ``R_n = sum_{j<k_n} gamma^j r_{t_n+j} - c``. Decisions that start after the reward sequence is
        exhausted never happened: they get ``k = 0`` and ``R = 0`` (no reward and no cost).
    """
    if rewards.dim() < 1 or durations.dim() < 1:
        raise ValueError("rewards must be [T, *B] and durations [N, *B] (time-major)")
    if rewards.shape[1:] != durations.shape[1:]:
        raise ValueError(
            f"batch shapes differ: rewards {tuple(rewards.shape)} vs durations {tuple(durations.shape)}"
        )
    if durations.numel() and int(durations.min()) < 1:
        raise ValueError(f"durations must be >= 1, got minimum {int(durations.min())}")
    T, N, batch = rewards.shape[0], durations.shape[0], rewards.shape[1:]
    r = rewards.reshape(T, -1)
    d = durations.reshape(N, -1).long()
    done = _as_bool(dones, rewards).reshape(T, -1)
    M = r.shape[1]
    c = torch.as_tensor(cost, dtype=r.dtype, device=r.device)
    c = torch.broadcast_to(c, batch).reshape(-1) if c.dim() else c

    t = torch.zeros(M, dtype=torch.long, device=r.device)  # start of the current decision
    R = torch.zeros((N, M), dtype=r.dtype, device=r.device)
    k = torch.zeros((N, M), dtype=torch.long, device=r.device)
    max_d = int(d.max()) if d.numel() else 0
    for n in range(N):
        ret = torch.zeros(M, dtype=r.dtype, device=r.device)
        steps = torch.zeros(M, dtype=torch.long, device=r.device)
        disc = torch.ones(M, dtype=r.dtype, device=r.device)
        running = t < T
        for _ in range(max_d):
            idx = t + steps
            run = running & (steps < d[n]) & (idx < T)
            if not bool(run.any()):
                break
            safe = idx.clamp(max=T - 1).unsqueeze(0)
            r_now = r.gather(0, safe).squeeze(0)
            ret = torch.where(run, ret + disc * r_now, ret)
            disc = torch.where(run, disc * gamma, disc)
            steps = steps + run.long()
            ended = done.gather(0, safe).squeeze(0) & run
            running = run & ~ended
        R[n] = torch.where(steps > 0, ret - c, torch.zeros_like(ret))
        k[n] = steps
        t = t + steps
    return R.reshape(N, *batch), k.reshape(N, *batch)


def gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    steps: Tensor,
    terminated: Tensor,
    truncated: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Semi-Markov generalised advantage estimation (appendix A remark), all tensors ``[N, *B]``.

    ``rewards`` are the per-decision rewards R_n (eq. 3), ``values`` V(s_n), ``next_values`` V(s_{n+1})
    of the state the decision led to (for a decision that ended its episode: the pre-reset final
    state), ``steps`` the executed hold k_n. With the per-transition discount g_n = gamma^{k_n}:

        delta_n = R_n + g_n V(s_{n+1}) (1 - terminated_n) - V(s_n)
        A_n     = delta_n + g_n lam (1 - (terminated_n | truncated_n)) A_{n+1},   A_N = 0.

    A timeout (truncated) bootstraps from V(s_{n+1}) but cuts the recursion; a termination does
    neither. With every k_n = 1 this is ordinary GAE, operation for operation.

    Returns ``(advantages, returns)`` with ``returns = advantages + values`` (the critic target).
    """
    g = gamma ** steps.to(values.dtype)
    term = terminated.to(values.dtype)
    not_done = 1.0 - (terminated.bool() | truncated.bool()).to(values.dtype)
    advantages = torch.zeros_like(values)
    last = torch.zeros_like(values[0])
    for n in reversed(range(values.shape[0])):
        delta = rewards[n] + g[n] * next_values[n] * (1.0 - term[n]) - values[n]
        last = delta + g[n] * lam * not_done[n] * last
        advantages[n] = last
    return advantages, advantages + values


def td_target(rewards: Tensor, steps: Tensor, terminated: Tensor, next_q: Tensor, gamma: float) -> Tensor:
    """Semi-Markov TD target for off-policy learners: ``R + gamma^k (1 - terminated) next_q``.

    ``rewards`` are per-decision rewards R (eq. 3), ``steps`` the executed holds k; shapes broadcast.
    A truncated (timed-out) transition bootstraps: pass ``terminated`` only.
    """
    g = gamma ** steps.to(next_q.dtype)
    return rewards + g * (1.0 - terminated.to(next_q.dtype)) * next_q


def discounted_query_ratio(query_flags: Tensor, gamma: float) -> Tensor:
    """Discounted query ratio of whole episodes, ``(1 - gamma) sum_t gamma^t q_t`` ([T, *B] -> [*B]).

    This is the constraint side of eq. 1 divided by 1 / (1 - gamma), so it is compared with the budget
    K in (0, 1]. A fixed-rate controller (q_t = 1) over T steps gives ``1 - gamma^T``. Each column of
    ``query_flags`` is one episode starting at t = 0.
    """
    T = query_flags.shape[0]
    q = query_flags if query_flags.is_floating_point() else query_flags.float()
    w = gamma ** torch.arange(T, dtype=q.dtype, device=q.device)
    w = w.reshape(T, *([1] * (q.dim() - 1)))
    return (1.0 - gamma) * (w * q).sum(0)


def decision_query_ratio(episode_time: Tensor, steps: Tensor, gamma: float) -> Tensor:
    """Batch estimate of the discounted query ratio from decisions (used by the dual ascent, eq. 4).

    Each decision started at episode time t_n (``episode_time``) is one query weighted gamma^{t_n} and
    covers k_n steps whose discounted weight is gamma^{t_n} (1 - gamma^{k_n}) / (1 - gamma). The ratio
    of the two sums,

        (1 - gamma) sum_n gamma^{t_n} / sum_n gamma^{t_n} (1 - gamma^{k_n}),

    is the fraction of the discounted time the policy spent querying. It is available from any batch
    of decisions (episodes need not be complete), and for a whole episode of length T it equals
    ``discounted_query_ratio / (1 - gamma^T)``, so a fixed-rate controller scores exactly 1. Decisions
    with k = 0 (padding) are ignored. Returns a 0-d tensor.
    """
    t = episode_time.to(torch.float64)
    k = steps.to(torch.float64)
    valid = k > 0
    w = torch.where(valid, gamma**t, torch.zeros_like(t))
    if gamma == 1.0:
        covered = (w * k).sum()
        return (w.sum() / covered.clamp_min(1e-12)).to(torch.float32)
    covered = (w * (1.0 - gamma**k)).sum()
    return ((1.0 - gamma) * w.sum() / covered.clamp_min(1e-300)).to(torch.float32)


def lowest_query_ratio(max_hold: int, gamma: float) -> float:
    """The smallest discounted query ratio a policy holding at most ``max_hold`` steps can realise:
    every decision held ``max_hold`` steps, ``(1 - gamma) / (1 - gamma^max_hold)`` (each decision's own
    ratio in :func:`decision_query_ratio` falls with its hold). A budget K below it cannot be met."""
    if max_hold < 1:
        raise ValueError(f"max_hold must be >= 1, got {max_hold}")
    return 1.0 / max_hold if gamma == 1.0 else (1.0 - gamma) / (1.0 - gamma**max_hold)
