"""The reverse-parking drift task: reward, start distributions and domain randomisation.

The car starts about 1.76 m from the goal pose (0, 0, 0) facing away and must turn 180 degrees and
park, usually by drifting (paper section 4, appendix B). The per-step reward is evaluated on the
next state with the applied (delayed) action, r = tol(dist) - 0.005 ||u||^2 (paper eq. 5), where
tol is DeepMind Control's long-tail tolerance. The task has no termination: episodes end by
truncation at the env's 200 steps. Everything here is batched over cars; random
draws map uniforms to states / parameters, so the same code serves a ``torch.Generator``
(``sample_*``) and the env's per-env counter-based streams (``*_from_uniforms``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from robots.common import rng
from robots.rccar.sim import DEFAULT_PARAMS

__all__ = [
    "GOAL",
    "ACTION_COST",
    "DR_RANGES",
    "NOMINAL_START",
    "SAFETY_BOX",
    "StartDistribution",
    "TRAIN_STARTS",
    "EVAL_STARTS",
    "NOMINAL_STARTS",
    "START_SETS",
    "tolerance",
    "goal_distance",
    "reward",
    "is_parked",
    "in_safety_box",
    "NUM_PARAM_UNIFORMS",
    "NUM_START_UNIFORMS",
    "param_table_from_uniforms",
    "params_from_uniforms",
    "starts_from_uniforms",
    "sample_params",
    "sample_starts",
]

GOAL: tuple[float, float, float] = (0.0, 0.0, 0.0)
"""Goal pose (p_x, p_y, theta)."""
ACTION_COST: float = 0.005
"""w in r = tol - w ||u||^2."""
NOMINAL_START: tuple[float, float, float] = (1.42, -1.04, math.pi)
"""Nominal start pose, about 1.76 m from the goal and facing away from it."""
SAFETY_BOX: tuple[tuple[float, float], tuple[float, float]] = ((-1.4, 2.8), (-2.6, 1.5))
"""The hardware's arena limits (x range, y range); used by evaluation as a diagnostic."""

DR_RANGES: dict[str, tuple[float, float]] = {
    "m": (1.6, 1.7),
    "i_com": (0.03, 0.18),
    "l_f": (0.125, 0.135),
    "l_r": (0.165, 0.175),
    "b_f": (2.0, 4.0),
    "b_r": (3.0, 10.0),
    "c_f": (1.1, 2.0),
    "c_r": (0.4, 2.0),
    "d_f": (0.25, 0.6),
    "d_r": (0.15, 0.45),
    "c_m_1": (10.0, 40.0),
    "c_m_2": (1.0, 1.5),
    "c_d": (0.0, 0.0),
    "steering_limit": (0.4, 0.75),
    "blend_ratio_lb": (1e-4, 0.1),
    "blend_ratio_ub": (1e-4, 0.2),
    "angle_offset": (-0.15, 0.15),
    "use_blend": (1.0, 1.0),
}
"""Uniform domain-randomisation ranges of the authors' simulator, redrawn at every reset."""


def tolerance(dist: Tensor, bound: float = 0.1, margin: float = 2.0, value_at_margin: float = 0.1) -> Tensor:
    """DeepMind Control ``tolerance`` with a long-tail sigmoid on bounds (0, ``bound``):
    1 inside the bound, else 1 / (1 + (s x)^2) with x = (dist - bound) / margin and s chosen so
    the value at ``margin`` is ``value_at_margin``; the defaults give 1 / (1 + 2.25 (dist - 0.1)^2)."""
    scale = math.sqrt(1.0 / value_at_margin - 1.0)
    x = (dist - bound).clamp(min=0.0) / margin
    return 1.0 / (1.0 + (scale * x) ** 2)


def _angle_error(theta: Tensor, theta_goal: float) -> Tensor:
    return torch.abs(torch.remainder(theta - theta_goal + math.pi, 2.0 * math.pi) - math.pi)


def goal_distance(state: Tensor) -> Tensor:
    """Combined pose distance sqrt(||p - p_goal||^2 + theta_err^2) of states [..., 6]."""
    dx = state[..., 0] - GOAL[0]
    dy = state[..., 1] - GOAL[1]
    dth = _angle_error(state[..., 2], GOAL[2])
    return torch.sqrt(dx * dx + dy * dy + dth * dth)


def reward(next_state: Tensor, applied_action: Tensor) -> Tensor:
    """Per-step reward r = tol(dist(next_state)) - 0.005 ||u||^2 with u the applied (delayed,
    clipped) action; shapes [..., 6] and [..., 2] -> [...]."""
    u = applied_action.clamp(-1.0, 1.0)
    return tolerance(goal_distance(next_state)) - ACTION_COST * (u * u).sum(-1)


def is_parked(state: Tensor, pos_tol: float = 0.05, angle_tol: float = 0.2, speed_tol: float = 0.5) -> Tensor:
    """The hardware's success test: position within 5 cm, heading within 0.2 rad, speed < 0.5 m/s."""
    pos = torch.sqrt((state[..., 0] - GOAL[0]) ** 2 + (state[..., 1] - GOAL[1]) ** 2)
    speed = torch.sqrt(state[..., 3] ** 2 + state[..., 4] ** 2)
    return (pos < pos_tol) & (_angle_error(state[..., 2], GOAL[2]) < angle_tol) & (speed < speed_tol)


def in_safety_box(state: Tensor) -> Tensor:
    """True where the car is inside the hardware arena (:data:`SAFETY_BOX`)."""
    (x0, x1), (y0, y1) = SAFETY_BOX
    x, y = state[..., 0], state[..., 1]
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


NUM_PARAM_UNIFORMS: int = len(DEFAULT_PARAMS)
"""Uniform draws one car's parameter set consumes (one per parameter)."""
NUM_START_UNIFORMS: int = 9
"""Uniform draws one start state consumes (3 for the pose, 2 x 3 for Box-Muller velocities)."""


def param_table_from_uniforms(u: Tensor, ranges: dict[str, tuple[float, float]] | None = DR_RANGES) -> Tensor:
    """Map uniforms ``u`` [n, NUM_PARAM_UNIFORMS] in (0, 1) to parameter sets as one table [n, P], column j
    the j-th name of ``DEFAULT_PARAMS``, uniform on ``ranges`` (``None``: the nominal car for all);
    parameters missing from ``ranges`` keep their default. ``lo + (hi - lo) u`` in ``u``'s dtype, one
    operation for all columns (a fixed parameter, hi = lo, gives lo exactly)."""
    bounds = [(v, v) if ranges is None else ranges.get(k, (v, v)) for k, v in DEFAULT_PARAMS.items()]
    lo = torch.tensor([b[0] for b in bounds], dtype=u.dtype, device=u.device)
    width = torch.tensor([max(b[1] - b[0], 0.0) for b in bounds], dtype=u.dtype, device=u.device)
    return lo + width * u


def params_from_uniforms(u: Tensor, ranges: dict[str, tuple[float, float]] | None = DR_RANGES) -> dict[str, Tensor]:
    """:func:`param_table_from_uniforms` as a dict of [n] tensors (one per parameter name)."""
    return dict(zip(DEFAULT_PARAMS, param_table_from_uniforms(u, ranges).unbind(-1)))


def sample_params(
    n: int,
    generator: torch.Generator | None = None,
    ranges: dict[str, tuple[float, float]] | None = DR_RANGES,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> dict[str, Tensor]:
    """Draw ``n`` parameter sets uniformly from ``ranges`` (``None``: the nominal car for all)."""
    u = torch.rand(n, NUM_PARAM_UNIFORMS, generator=generator, dtype=dtype, device=device)
    return params_from_uniforms(u, ranges)


@dataclass(frozen=True)
class StartDistribution:
    """Uniform start poses (x, y in ranges; theta = theta_center + U(theta_range)) and Gaussian
    initial world-frame velocities with standard deviations ``vel_std`` (v_x, v_y, omega)."""

    x: tuple[float, float]
    y: tuple[float, float]
    theta_center: float
    theta_range: tuple[float, float]
    vel_std: tuple[float, float, float] = (0.005, 0.005, 0.02)


TRAIN_STARTS = StartDistribution(x=(1.0, 3.0), y=(-2.3, 1.5), theta_center=math.pi, theta_range=(-math.pi, math.pi))
"""The authors' training starts: a wide region behind the goal, any heading."""
EVAL_STARTS = StartDistribution(
    x=(NOMINAL_START[0] - 0.1, NOMINAL_START[0] + 0.1),
    y=(NOMINAL_START[1] - 0.1, NOMINAL_START[1] + 0.1),
    theta_center=NOMINAL_START[2],
    theta_range=(-0.1 * math.pi, 0.1 * math.pi),
)
"""Evaluation starts: the nominal pose plus U(+-0.1) m and U(+-0.1 pi) heading."""
NOMINAL_STARTS = StartDistribution(
    x=(NOMINAL_START[0], NOMINAL_START[0]),
    y=(NOMINAL_START[1], NOMINAL_START[1]),
    theta_center=NOMINAL_START[2],
    theta_range=(0.0, 0.0),
    vel_std=(0.0, 0.0, 0.0),
)
"""Exactly the nominal pose at rest (the speed benchmark's "parks from the nominal start")."""
START_SETS: dict[str, StartDistribution] = {"train": TRAIN_STARTS, "eval": EVAL_STARTS, "nominal": NOMINAL_STARTS}


def starts_from_uniforms(u: Tensor, dist: StartDistribution = TRAIN_STARTS) -> Tensor:
    """Map uniforms ``u`` [n, NUM_START_UNIFORMS] in (0, 1) to start states [n, 6] (theta wrapped
    to (-pi, pi], world-frame velocities ~ N(0, vel_std^2) by Box-Muller)."""
    def lerp(col: Tensor, lo_hi: tuple[float, float]) -> Tensor:
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * col

    theta = dist.theta_center + lerp(u[:, 2], dist.theta_range)
    theta = torch.atan2(torch.sin(theta), torch.cos(theta))
    std = torch.tensor(dist.vel_std, dtype=u.dtype, device=u.device)
    vel = rng.normals_from_uniforms(u[:, 3:6], u[:, 6:9]) * std
    return torch.cat((torch.stack((lerp(u[:, 0], dist.x), lerp(u[:, 1], dist.y), theta), dim=-1), vel), dim=-1)


def sample_starts(
    n: int,
    dist: StartDistribution = TRAIN_STARTS,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Draw ``n`` start states [n, 6] from ``dist``."""
    # Clamp away from 0 so Box-Muller's log stays finite.
    u = torch.rand(n, NUM_START_UNIFORMS, generator=generator, dtype=dtype, device=device).clamp_min(1e-12)
    return starts_from_uniforms(u, dist)
