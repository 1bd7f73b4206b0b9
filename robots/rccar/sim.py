"""RC-car simulator: the ETH drift car's blended kinematic / Pacejka model, batched in torch.

One call of :func:`step` advances N cars by one control period (dt = 1/30 s) with a fixed chain of
tensor operations (no Python loop over cars). The model, its parameters and the integrator follow
the authors' simulator exactly:

* the stored state is ``[p_x, p_y, theta, v_x, v_y, omega]`` with **world-frame** velocities;
* per step the velocity is rotated into the body frame by ``-(theta + angle_offset)``, integrated
  for 3 sub-steps of ``h = dt / 3`` with the authors' accumulating Runge-Kutta variant
  (:func:`rk_substep`), theta is wrapped to (-pi, pi] and the velocity rotated back by
  ``+(theta' + angle_offset)``;
* the vector field blends a kinematic bicycle model (low speed) with a Pacejka magic-formula tyre
  model (high speed, drifting), :func:`blended_ode`.

Parameters are a dict of floats or tensors of shape ``[N]`` (one value per car, used for domain
randomisation); the computation dtype and device are those of ``state`` (float32 by default,
float64 when the caller passes float64 tensors).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor

__all__ = [
    "DEFAULT_PARAMS",
    "PARAM_NAMES",
    "DT",
    "SUBSTEPS",
    "GRAVITY",
    "as_param_tensors",
    "blended_ode",
    "rk_substep",
    "step",
    "compiled_substep",
    "COMPILE_OPTIONS",
]

DT: float = 1.0 / 30.0
"""Control period of the real car (f_max = 30 Hz)."""
SUBSTEPS: int = 3
"""Integrator sub-steps per control period (h = DT / SUBSTEPS)."""
GRAVITY: float = 9.81

DEFAULT_PARAMS: dict[str, float] = {
    "m": 1.65,
    "i_com": 0.06,
    "l_f": 0.13,
    "l_r": 0.17,
    "b_f": 2.75,
    "b_r": 5.0,
    "c_f": 1.45,
    "c_r": 1.3,
    "d_f": 0.4,
    "d_r": 0.3,
    "c_m_1": 30.0,
    "c_m_2": 1.25,
    "c_d": 0.0,
    "steering_limit": 0.6,
    "blend_ratio_lb": 0.001,
    "blend_ratio_ub": 0.017,
    "angle_offset": 0.0,
    "use_blend": 1.0,
}
"""Car 2 of the ETH lab, blend model: the nominal parameters of the authors' simulator."""

PARAM_NAMES: tuple[str, ...] = tuple(DEFAULT_PARAMS)


def as_param_tensors(
    params: Mapping[str, float | Tensor] | None,
    batch: int,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> dict[str, Tensor]:
    """Return every model parameter as a ``[batch]`` tensor of ``dtype`` on ``device``.

    Missing names take their :data:`DEFAULT_PARAMS` value; unknown names are an error (a typo
    would otherwise silently fall back to the default).
    """
    params = dict(params or {})
    unknown = sorted(set(params) - set(DEFAULT_PARAMS))
    if unknown:
        raise KeyError(f"unknown RC-car parameter(s) {unknown}; allowed: {list(PARAM_NAMES)}")
    out: dict[str, Tensor] = {}
    for name, default in DEFAULT_PARAMS.items():
        value = params.get(name, default)
        t = torch.as_tensor(value, dtype=dtype, device=device)
        out[name] = t.expand(batch) if t.ndim == 0 else t.reshape(batch)
    return out


State = tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]
"""A state as its six component tensors (p_x, p_y, theta, v_x, v_y, omega), each [N]: working on
components (no stack / cat inside the vector field) lets the whole step fuse into one loop."""


class _Inputs:
    """Everything :func:`blended_ode` needs that is constant over one control period: the
    parameters and the steering-only terms (beta, sin / cos of delta), computed once per step."""

    def __init__(self, delta: Tensor, d: Tensor, p: Mapping[str, Tensor], h: float):
        self.p, self.d, self.delta, self.h = p, d, delta, h
        beta = torch.atan(torch.tan(delta) / (p["l_f"] + p["l_r"]))  # as the authors code it
        self.sin_beta, self.cos_beta = torch.sin(beta), torch.cos(beta)
        self.sin_delta, self.cos_delta = torch.sin(delta), torch.cos(delta)
        self.c_m_2_sq, self.c_d_sq = p["c_m_2"] ** 2, p["c_d"] ** 2
        self.blend_ub_sq = p["blend_ratio_ub"] ** 2
        self.blend_lb_sq = p["blend_ratio_lb"] ** 2 + 1e-6
        self.use_blend = p["use_blend"] > 0.5


def _kinematic(vx: Tensor, vy: Tensor, omega: Tensor, drive: Tensor, u: _Inputs):
    """Kinematic bicycle accelerations (body frame); the lateral terms relax towards the no-slip
    solution over one integrator step ``h``, as in the authors' code."""
    p = u.p
    vx_dot = drive / p["m"] * u.cos_beta
    vy_dot = (vx * u.sin_beta * p["l_r"] - vy) / u.h
    omega_dot = (vx * u.sin_beta - omega) / u.h
    return vx_dot, vy_dot, omega_dot


def _pacejka(vx: Tensor, vy: Tensor, omega: Tensor, drive: Tensor, u: _Inputs):
    """Pacejka magic-formula accelerations (body frame)."""
    p = u.p
    alpha_f = -torch.atan((omega * p["l_f"] + vy) / (vx + 1e-6)) + u.delta
    alpha_r = torch.atan((omega * p["l_r"] - vy) / (vx + 1e-6))
    f_fy = p["d_f"] * GRAVITY * torch.sin(p["c_f"] * torch.atan(p["b_f"] * alpha_f))
    f_ry = p["d_r"] * GRAVITY * torch.sin(p["c_r"] * torch.atan(p["b_r"] * alpha_r))
    m = p["m"]
    vx_dot = (drive - f_fy * u.sin_delta + m * vy * omega) / m
    vy_dot = (f_ry + f_fy * u.cos_delta - m * vx * omega) / m
    omega_dot = (f_fy * p["l_f"] * u.cos_delta - f_ry * p["l_r"]) / p["i_com"]
    return vx_dot, vy_dot, omega_dot


def blended_ode(x: State, u: _Inputs) -> State:
    """Time derivative of the body-frame state ``x``: ``lambda * pacejka + (1 - lambda) *
    kinematic`` with ``lambda = clip((v_x - ub^2) / (lb^2 + 1e-6), 0, 1)`` where
    ``use_blend > 0.5``, the kinematic model alone elsewhere. The position kinematics use the
    state's own theta (no angle offset)."""
    _, _, theta, vx, vy, omega = x
    cos_t, sin_t = torch.cos(theta), torch.sin(theta)
    # Longitudinal drive force c_m_1 d - c_m_2^2 v_x - c_d^2 v_x |v_x| (shared by both models).
    drive = u.p["c_m_1"] * u.d - u.c_m_2_sq * vx - u.c_d_sq * vx * vx.abs()
    kin = _kinematic(vx, vy, omega, drive, u)
    pac = _pacejka(vx, vy, omega, drive, u)
    lam = ((vx - u.blend_ub_sq) / u.blend_lb_sq).clamp(0.0, 1.0)
    lam = torch.where(u.use_blend, lam, torch.zeros_like(lam))
    vx_dot, vy_dot, omega_dot = (k + lam * (q - k) for k, q in zip(kin, pac))
    return (vx * cos_t - vy * sin_t, vx * sin_t + vy * cos_t, omega, vx_dot, vy_dot, omega_dot)


def _axpy(x: State, a: float, k: State) -> State:
    return tuple(xi + a * ki for xi, ki in zip(x, k))  # type: ignore[return-value]


def rk_substep(x: State, u: _Inputs) -> State:
    """One sub-step of the authors' Runge-Kutta variant (the stage points accumulate; this is
    not textbook RK4, whose trajectories drift from the reference by up to 6e-2 in 30 steps):
    ``k1 = f(x); k2 = f(x + h/2 k1); k3 = f(x + h/2 (k1 + k2)); k4 = f(x + h/2 (k1 + k2) + h k3)``,
    ``x' = x + h (k1/6 + k2/3 + k3/3 + k4/6)``."""
    h = u.h
    k1 = blended_ode(x, u)
    x2 = _axpy(x, 0.5 * h, k1)
    k2 = blended_ode(x2, u)
    x3 = _axpy(x2, 0.5 * h, k2)
    k3 = blended_ode(x3, u)
    k4 = blended_ode(_axpy(x3, h, k3), u)
    return tuple(
        xi + h * (a / 6.0 + b / 3.0 + c / 3.0 + e / 6.0) for xi, a, b, c, e in zip(x, k1, k2, k3, k4)
    )  # type: ignore[return-value]


def _rotate(vx: Tensor, vy: Tensor, angle: Tensor) -> tuple[Tensor, Tensor]:
    c, s = torch.cos(angle), torch.sin(angle)
    return vx * c - vy * s, vx * s + vy * c


def _substep(x: State, delta: Tensor, d: Tensor, p: Mapping[str, Tensor], h: float) -> State:
    return rk_substep(x, _Inputs(delta, d, p, h))


_COMPILED: dict[str, object] = {}

COMPILE_OPTIONS: dict[str, object] = {"cpp.threads": 1, "cpp.enable_tiling_heuristics": False}
"""Inductor settings for the compiled simulator on the CPU: one thread (a step of a few thousand cars is
too short to split: the OpenMP barriers between its loops cost more than they save, and on a busy machine
they spin for milliseconds) and vectorised loops even though the state's [N, 6] columns are strided
(the tiling heuristic would fall back to scalar libm calls, 3x slower here; the vector transcendental
functions differ from libm's by at most 1 ulp)."""


def compiled_substep():
    """:func:`rk_substep` fused into one loop over the cars by ``torch.compile`` (dynamic batch size,
    so one compilation serves every N; compiled on first use, a few seconds to a minute)."""
    if "substep" not in _COMPILED:
        _COMPILED["substep"] = torch.compile(_substep, dynamic=True, options=COMPILE_OPTIONS)
    return _COMPILED["substep"]


def step(
    state: Tensor,
    action: Tensor,
    params: Mapping[str, float | Tensor] | None = None,
    dt: float = DT,
    substeps: int = SUBSTEPS,
    compiled: bool = False,
) -> Tensor:
    """Advance ``state`` [N, 6] (world-frame velocities) by one control period under ``action``
    [N, 2] = (steering, throttle) in [-1, 1] (clipped). ``params``: dict of floats or [N] tensors
    (missing names use :data:`DEFAULT_PARAMS`). ``compiled``: run the sub-steps through
    :func:`compiled_substep` (same numbers up to float rounding, much faster for many cars on CPU).
    Returns the next state [N, 6], same dtype/device."""
    if state.ndim != 2 or state.shape[-1] != 6:
        raise ValueError(f"state must have shape [N, 6], got {tuple(state.shape)}")
    if action.shape != (state.shape[0], 2):
        raise ValueError(f"action must have shape [{state.shape[0]}, 2], got {tuple(action.shape)}")
    p = params if _is_ready(params, state) else as_param_tensors(params, state.shape[0], state.dtype, state.device)
    action = action.to(state.dtype).clamp(-1.0, 1.0)
    delta = action[:, 0] * p["steering_limit"]
    d = action[:, 1]
    offset = p["angle_offset"]
    px, py, theta, vx, vy, omega = state.unbind(-1)
    # World -> body frame (the offset models a mis-aligned motion-capture heading).
    vx, vy = _rotate(vx, vy, -(theta + offset))
    x: State = (px, py, theta, vx, vy, omega)
    h = dt / substeps
    if compiled:
        fn = compiled_substep()
        for _ in range(substeps):
            x = fn(x, delta, d, p, h)
    else:
        u = _Inputs(delta, d, p, h)
        for _ in range(substeps):
            x = rk_substep(x, u)
    px, py, theta, vx, vy, omega = x
    theta = torch.atan2(torch.sin(theta), torch.cos(theta))
    vx, vy = _rotate(vx, vy, theta + offset)
    return torch.stack((px, py, theta, vx, vy, omega), dim=-1)


def _is_ready(params: Mapping[str, float | Tensor] | None, state: Tensor) -> bool:
    """True when ``params`` already holds every parameter as a [N] tensor matching ``state``
    (the env's fast path: no conversion per step)."""
    if params is None or len(params) != len(DEFAULT_PARAMS):
        return False
    t = params.get("m")
    return (
        isinstance(t, Tensor)
        and t.shape == (state.shape[0],)
        and t.dtype == state.dtype
        and t.device == state.device
        and all(isinstance(params.get(k), Tensor) for k in PARAM_NAMES)
    )


if __name__ == "__main__":  # pragma: no cover - quick manual check
    s = torch.tensor([[1.42, -1.04, math.pi, 0.0, 0.0, 0.0]])
    for _ in range(10):
        s = step(s, torch.tensor([[1.0, 1.0]]))
    print(s)
