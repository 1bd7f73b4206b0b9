"""Reward check values, start distributions and domain-randomisation ranges of the parking task."""

import math

import pytest
import torch

from robots.common import rng
from robots.rccar import sim, task


@pytest.mark.parametrize("dist,expected", [(0.0, 1.0), (0.1, 1.0), (0.5, 0.735), (1.0, 0.354), (1.76, 0.139)])
def test_tolerance_check_values(dist, expected):
    assert task.tolerance(torch.tensor(dist)).item() == pytest.approx(expected, abs=5e-4)


def test_reward_at_goal_and_action_cost():
    at_goal = torch.zeros(1, 6)
    assert task.reward(at_goal, torch.zeros(1, 2)).item() == pytest.approx(1.0)
    # r = tol - 0.005 ||u||^2 with the (clipped) applied action
    assert task.reward(at_goal, torch.tensor([[1.0, -1.0]])).item() == pytest.approx(1.0 - 0.01)
    assert task.reward(at_goal, torch.tensor([[3.0, 0.0]])).item() == pytest.approx(1.0 - 0.005)


def test_heading_error_wraps():
    """theta = 2 pi - 0.1 is 0.1 rad from the goal heading, and pi / -pi are the same pose."""
    s = torch.zeros(3, 6)
    s[0, 2] = 2 * math.pi - 0.1
    s[1, 2] = math.pi
    s[2, 2] = -math.pi
    d = task.goal_distance(s)
    assert d[0].item() == pytest.approx(0.1, abs=1e-5)
    assert d[1].item() == pytest.approx(d[2].item(), abs=1e-5)
    assert d[1].item() == pytest.approx(math.pi, abs=1e-5)


def test_nominal_start_reward():
    """At the nominal start (1.76 m away, facing away) the pose distance includes the pi heading error."""
    s = torch.tensor([[*task.NOMINAL_START, 0.0, 0.0, 0.0]])
    dist = math.sqrt(1.42**2 + 1.04**2 + math.pi**2)
    assert task.goal_distance(s).item() == pytest.approx(dist, rel=1e-5)
    assert task.reward(s, torch.zeros(1, 2)).item() == pytest.approx(1 / (1 + 2.25 * (dist - 0.1) ** 2), rel=1e-5)


def test_domain_randomisation_stays_in_range():
    g = torch.Generator().manual_seed(0)
    p = task.sample_params(20_000, g)
    assert set(p) == set(sim.DEFAULT_PARAMS)
    for k, (lo, hi) in task.DR_RANGES.items():
        assert p[k].min().item() >= lo - 1e-6 and p[k].max().item() <= hi + 1e-6, k
        if hi > lo:  # and actually covers the range
            assert p[k].min().item() < lo + 0.01 * (hi - lo) and p[k].max().item() > hi - 0.01 * (hi - lo), k
    # the default car lies inside every range
    for k, v in sim.DEFAULT_PARAMS.items():
        lo, hi = task.DR_RANGES[k]
        assert lo <= v <= hi, k


@pytest.mark.parametrize("ranges", [task.DR_RANGES, None])
def test_param_table_is_the_per_parameter_map(ranges):
    # one [n, P] table, column j = lo + (hi - lo) u_j of the j-th parameter, exactly as computed per name
    u = torch.rand(257, task.NUM_PARAM_UNIFORMS, generator=torch.Generator().manual_seed(2))
    table = task.param_table_from_uniforms(u, ranges)
    assert table.shape == (257, len(sim.PARAM_NAMES)) and table.dtype == u.dtype
    for j, (k, v) in enumerate(sim.DEFAULT_PARAMS.items()):
        lo, hi = (v, v) if ranges is None else ranges[k]
        expected = lo + (hi - lo) * u[:, j] if hi > lo else torch.full_like(u[:, j], lo)
        assert torch.equal(table[:, j], expected), k
    assert list(task.params_from_uniforms(u, ranges)) == list(sim.PARAM_NAMES)


def test_starts_in_range():
    g = torch.Generator().manual_seed(1)
    for dist in (task.TRAIN_STARTS, task.EVAL_STARTS):
        s = task.sample_starts(20_000, dist, g)
        assert dist.x[0] <= s[:, 0].min() and s[:, 0].max() <= dist.x[1]
        assert dist.y[0] <= s[:, 1].min() and s[:, 1].max() <= dist.y[1]
        assert s[:, 2].abs().max() <= math.pi + 1e-6
        err = torch.remainder(s[:, 2] - dist.theta_center + math.pi, 2 * math.pi) - math.pi
        assert err.min() >= dist.theta_range[0] - 1e-4 and err.max() <= dist.theta_range[1] + 1e-4
        std = s[:, 3:].std(0)
        torch.testing.assert_close(std, torch.tensor(dist.vel_std), rtol=0.05, atol=0.0)
    ev = task.sample_starts(1000, task.EVAL_STARTS, g)
    assert (ev[:, :2] - torch.tensor(task.NOMINAL_START[:2])).abs().max() <= 0.1 + 1e-6


def test_counter_based_streams():
    """Per (seed, env, episode) streams: reproducible, distinct across keys, uniform in (0, 1)."""
    envs = torch.arange(4096)
    k0 = rng.stream_keys(7, envs, torch.zeros_like(envs))
    u = rng.uniforms(k0, 8)
    torch.testing.assert_close(u, rng.uniforms(rng.stream_keys(7, envs, torch.zeros_like(envs)), 8))
    assert not torch.equal(u, rng.uniforms(rng.stream_keys(7, envs, torch.ones_like(envs)), 8))
    assert not torch.equal(u, rng.uniforms(rng.stream_keys(8, envs, torch.zeros_like(envs)), 8))
    assert 0.0 < u.min() and u.max() < 1.0
    assert abs(u.mean().item() - 0.5) < 0.01 and abs(u.var().item() - 1 / 12) < 0.003
    # no correlation between draws of one stream or between neighbouring envs
    c = torch.corrcoef(torch.cat((u, u.roll(1, 0)), 1).T)
    assert (c - torch.eye(16)).abs().max() < 0.06
    assert rng.uniforms(k0, 4, torch.float64).dtype == torch.float64
