"""TARC as gymnasium users expect: registered ids, gymnasium's own env checker, a flat Box action format."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import robots.registration  # noqa: F401  (registers the robot ids)
from tarc_core.wrappers import TimeAdaptiveWrapper, box_to_duration

# what check_env says about an unbounded position / a wrapped env / Pendulum's [-2, 2] torque: advice, not errors
ADVICE = [
    "ignore:.*Box observation space (minimum|maximum) value:UserWarning",
    "ignore:.*is different from the unwrapped version:UserWarning",
    "ignore:.*symmetric and normalized space:UserWarning",
]


def _fresh_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_id_resolves_in_a_fresh_interpreter_without_importing_robots():
    code = (
        "import sys, gymnasium as gym\n"
        "env = gym.make('robots:TARC/RCCarPark-v0')\n"
        "obs, _ = env.reset(seed=0)\n"
        "assert obs.shape == (13,) and env.spec.max_episode_steps == 200, (obs.shape, env.spec)\n"
        "env.step(env.action_space.sample())\n"
        "gym.make('TARC/RCCarPark-v0')  # the plain id once the module is loaded\n"
    )
    res = _fresh_python(code)
    assert res.returncode == 0, res.stderr


def test_registering_imports_no_simulator():
    res = _fresh_python("import sys, robots.registration as r, gymnasium as gym\n"
                        "assert 'TARC/RCCarPark-v0' in gym.registry\n"
                        "assert 'robots.rccar.env' not in sys.modules and 'torch' not in sys.modules\n"
                        "r.register_envs()  # again: no 'Overriding environment' warning\n")
    assert res.returncode == 0 and "Overriding" not in res.stderr, res.stderr


@pytest.mark.filterwarnings(*ADVICE)
def test_check_env_passes_on_the_registered_rccar():
    env = gym.make("TARC/RCCarPark-v0").unwrapped
    check_env(env, skip_render_check=True)
    # the bounded part of the observation: sin, cos and the pending (clipped) actions
    np.testing.assert_array_equal(env.observation_space.high[2:4], 1.0)
    np.testing.assert_array_equal(env.observation_space.high[7:], 1.0)
    with pytest.raises(ValueError, match=r"action must hold 2 numbers \[steering, throttle\], got shape \(3,\)"):
        env.reset(seed=0)
        env.step(np.zeros(3, np.float32))


@pytest.mark.filterwarnings(*ADVICE)
@pytest.mark.parametrize("fmt", ["tuple", "dict", "box"])
def test_check_env_passes_on_the_wrapper_around_pendulum(fmt):
    env = TimeAdaptiveWrapper(gym.make("Pendulum-v1"), max_hold=4, gamma=0.9, action_format=fmt)
    check_env(env, skip_render_check=True)
    # the recorded constructor args rebuild the same wrapper from its spec
    remade = gym.make(env.spec)
    assert isinstance(remade, TimeAdaptiveWrapper) and remade.action_space == env.action_space


@pytest.mark.parametrize("i", [1, 2, 3, 4, 7, 10])
def test_box_mapping_edges_and_equal_width_bins(i):
    assert box_to_duration(-1.0, i) == 1 and box_to_duration(1.0, i) == i
    assert box_to_duration(-7.5, i) == 1 and box_to_duration(3.0, i) == i  # clipped into [-1, 1]
    # bin d is [-1 + 2 (d - 1) / i, -1 + 2 d / i): just inside each edge, and every bin's centre
    edges = -1.0 + 2.0 * np.arange(i + 1) / i
    d = np.arange(1, i + 1)
    np.testing.assert_array_equal(box_to_duration(edges[:-1] + 1e-9, i), d)
    np.testing.assert_array_equal(box_to_duration(edges[1:] - 1e-9, i), d)
    np.testing.assert_array_equal(box_to_duration((edges[:-1] + edges[1:]) / 2, i), d)
    # a uniform x reaches every hold 1..i equally often
    x = np.linspace(-1.0, 1.0, 100_001)
    counts = np.bincount(box_to_duration(x, i), minlength=i + 1)[1:]
    assert counts.min() > 0 and counts.max() - counts.min() <= 2
    assert box_to_duration(np.float32(1.0), i).dtype == np.int64


def test_box_mapping_rejects_nan():
    with pytest.raises(ValueError, match="hold coordinate must be a number in"):
        box_to_duration(np.nan, 4)


def test_box_format_space_and_bad_actions():
    w = TimeAdaptiveWrapper(gym.make("Pendulum-v1"), max_hold=3, gamma=0.9, action_format="box")
    assert isinstance(w.action_space, gym.spaces.Box) and w.action_space.dtype == np.float32
    np.testing.assert_array_equal(w.action_space.low, [-2.0, -1.0])
    np.testing.assert_array_equal(w.action_space.high, [2.0, 1.0])
    w.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be a flat vector of 2 numbers \[u, hold\]"):
        w.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="action_format must be 'tuple', 'dict' or 'box', got 'flat'"):
        TimeAdaptiveWrapper(gym.make("Pendulum-v1"), max_hold=3, gamma=0.9, action_format="flat")


def test_rollout_through_the_box_format_equals_holding_by_hand():
    """A Box-only learner's episode on the RC car: each [u, x] holds u for box_to_duration(x) steps."""
    H, gamma = 4, 0.99
    w = TimeAdaptiveWrapper(gym.make("TARC/RCCarPark-v0"), max_hold=H, gamma=gamma, action_format="box")
    ref = gym.make("TARC/RCCarPark-v0")
    obs, _ = w.reset(seed=3)
    ref_obs, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(obs[:-1], ref_obs)
    w.action_space.seed(3)
    t, holds, done = 0, set(), False
    while not done:
        a = w.action_space.sample()
        obs, R, term, trunc, info = w.step(a)
        d = int(box_to_duration(a[-1], H))
        assert info["duration"] == d and obs in w.observation_space
        ret = 0.0
        for j in range(info["steps"]):
            ref_obs, r, *_ = ref.step(a[:-1])
            ret += gamma**j * r
        np.testing.assert_array_equal(obs[:-1], ref_obs)
        assert R == pytest.approx(ret, rel=1e-12, abs=1e-12)
        t += info["steps"]
        holds.add(d)
        done = term or trunc
        assert info["steps"] == d or done
    assert t == 200 and trunc and not term and obs[-1] == pytest.approx(1.0)
    assert holds == set(range(1, H + 1))
