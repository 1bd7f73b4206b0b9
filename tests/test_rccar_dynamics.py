"""The RC-car simulator against the authors' reference trajectories and across the randomisation box."""

import json
import math
from pathlib import Path

import pytest
import torch

from robots.rccar import sim, task

# The authors' simulator's output, stored verbatim next to the simulator.
GOLDEN = Path(sim.__file__).with_name("golden_trajectories.json")


def _golden():
    return json.loads(GOLDEN.read_text())["cases"]


def _rollout(action, dtype, steps=30):
    state = torch.tensor([[1.42, -1.04, math.pi, 0.0, 0.0, 0.0]], dtype=dtype)
    a = torch.tensor([action], dtype=dtype)
    out = {}
    for t in range(1, steps + 1):
        state = sim.step(state, a, sim.DEFAULT_PARAMS)
        out[t] = (state[0].double(), task.reward(state, a)[0].double())
    return out


def _assert_state_close(got, ref, rtol=1e-4, atol=1e-5):
    diff = got - ref
    # theta lives on the circle: pi and -pi are the same heading.
    diff[2] = torch.remainder(diff[2] + math.pi, 2 * math.pi) - math.pi
    bound = atol + rtol * ref.abs()
    assert torch.all(diff.abs() <= bound), f"state {got.tolist()} vs reference {ref.tolist()}"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_golden_trajectories(dtype):
    for name, case in _golden().items():
        traj = _rollout(case["action"], dtype)
        for key in ("t1", "t10", "t30"):
            ref = torch.tensor(case[key], dtype=torch.float64)
            state, r = traj[int(key[1:])]
            _assert_state_close(state, ref[:6])
            assert abs(r.item() - ref[6].item()) <= 1e-5 + 1e-4 * abs(ref[6].item()), (name, key)


def test_textbook_rk4_would_not_match():
    """The accumulating RK variant matters: a textbook RK4 on the same vector field leaves the
    reference (guards against a 'cleanup' that silently changes the model)."""
    case = _golden()["left_full"]
    p = sim.as_param_tensors(None, 1, torch.float64)
    state = torch.tensor([[1.42, -1.04, math.pi, 0.0, 0.0, 0.0]], dtype=torch.float64)
    a = torch.tensor([case["action"]], dtype=torch.float64)
    h = sim.DT / sim.SUBSTEPS
    u = sim._Inputs(a[:, 0] * p["steering_limit"], a[:, 1], p, h)
    f = lambda y: sim.blended_ode(y, u)  # noqa: E731
    for _ in range(30):
        px, py, th, vx, vy, om = state.unbind(-1)
        vx, vy = sim._rotate(vx, vy, -th)
        x = (px, py, th, vx, vy, om)
        for _ in range(3):
            k1 = f(x)
            k2 = f(sim._axpy(x, h / 2, k1))
            k3 = f(sim._axpy(x, h / 2, k2))
            k4 = f(sim._axpy(x, h, k3))
            x = tuple(xi + h * (q1 + 2 * q2 + 2 * q3 + q4) / 6 for xi, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4))
        px, py, th, vx, vy, om = x
        th = torch.atan2(torch.sin(th), torch.cos(th))
        vx, vy = sim._rotate(vx, vy, th)
        state = torch.stack((px, py, th, vx, vy, om), -1)
    ref = torch.tensor(case["t30"][:6], dtype=torch.float64)
    assert (state[0] - ref).abs().max() > 1e-3


def test_dtype_and_batch_independence():
    """float64 in -> float64 out; a batch of cars with different parameters equals stepping each
    car alone (no cross-talk between cars in the vectorised op chain)."""
    g = torch.Generator().manual_seed(0)
    n = 16
    params = task.sample_params(n, g, dtype=torch.float64)
    state = task.sample_starts(n, task.TRAIN_STARTS, g, dtype=torch.float64)
    actions = torch.rand(20, n, 2, generator=g, dtype=torch.float64) * 2 - 1
    batched = state.clone()
    for a in actions:
        batched = sim.step(batched, a, params)
    assert batched.dtype == torch.float64
    for i in (0, 7, 15):
        single = state[i : i + 1].clone()
        p_i = {k: v[i : i + 1] for k, v in params.items()}
        for a in actions:
            single = sim.step(single, a[i : i + 1], p_i)
        torch.testing.assert_close(single[0], batched[i], rtol=1e-10, atol=1e-10)


def test_float32_tracks_float64():
    g = torch.Generator().manual_seed(1)
    n = 64
    params = task.sample_params(n, g, dtype=torch.float64)
    s64 = task.sample_starts(n, task.EVAL_STARTS, g, dtype=torch.float64)
    s32 = s64.float()
    p32 = {k: v.float() for k, v in params.items()}
    a = torch.tensor([0.3, 0.6], dtype=torch.float64).expand(n, 2)
    for _ in range(10):
        s64 = sim.step(s64, a, params)
        s32 = sim.step(s32, a.float(), p32)
    assert s32.dtype == torch.float32
    torch.testing.assert_close(s32.double(), s64, rtol=1e-3, atol=1e-3)


def test_action_is_clipped():
    s = torch.tensor([[1.42, -1.04, math.pi, 0.0, 0.0, 0.0]])
    a = sim.step(s, torch.tensor([[5.0, 3.0]]))
    b = sim.step(s, torch.tensor([[1.0, 1.0]]))
    torch.testing.assert_close(a, b)


def test_unknown_parameter_is_rejected():
    with pytest.raises(KeyError, match="c_m_3"):
        sim.as_param_tensors({"c_m_3": 1.0}, 1)


def test_range_corners_stay_finite():
    """Every parameter set at the corners of the randomisation box (a seeded sample of corners plus
    the all-low / all-high ones) stays finite for 200 steps under random and bang-bang actions."""
    names = [k for k, (lo, hi) in task.DR_RANGES.items() if hi > lo]
    g = torch.Generator().manual_seed(2)
    corners = torch.randint(0, 2, (510, len(names)), generator=g).float()
    corners = torch.cat((torch.zeros(1, len(names)), torch.ones(1, len(names)), corners))
    n = corners.shape[0]
    params = task.sample_params(n, g)
    for j, k in enumerate(names):
        lo, hi = task.DR_RANGES[k]
        params[k] = lo + (hi - lo) * corners[:, j]
    state = task.sample_starts(n, task.TRAIN_STARTS, g)
    for t in range(200):
        if t % 50 < 25:
            a = torch.rand(n, 2, generator=g) * 2 - 1
        else:
            a = torch.sign(torch.rand(n, 2, generator=g) - 0.5)
        state = sim.step(state, a, params)
        assert torch.isfinite(state).all(), f"non-finite state at step {t}"
    assert state[:, 2].abs().max() <= math.pi + 1e-6
    # The cars are actually driven (finite does not mean frozen).
    assert state[:, 3:5].norm(dim=-1).mean() > 0.1
