"""The Gymnasium interface: the env checker, a random-action episode, seeded resets, bad names."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import haf_drake.tasks.gym_env  # noqa: F401  (registers HafDrake-v0)
from controllers.robot_spec import SpecError
from haf_drake.tasks.observation import proprio_names
from haf_drake.tasks.specs import load_task, sample_instance, task_names

# What check_env says of any unbounded or unnormalized Box: advice, not a failure. And "not equal
# although similar": the checker itself asserts that two seeded steps agree within its tolerance;
# bit-for-bit equality of two separately built contact simulations is not promised (numpy's
# reductions can round differently with memory alignment; seen once in CI under load).
ADVISORY = ("infinity", "we recommend using a symmetric and normalized space", "not equal although similar")


def test_env_checker_passes():
    env = gym.make("HafDrake-v0", task="toy_storage", privileged=True, duration=0.5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ADVISORY)]
    assert not unexpected, unexpected
    env.close()


def test_random_action_episode():
    env = gym.make("HafDrake-v0", task="box_transfer", duration=2.0)
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    assert 1 <= steps <= 40
    assert terminated == (info["fell"] or info["score"] == 100.0)
    assert truncated == (not terminated)
    assert total == pytest.approx(info["score"] / 100.0)
    assert set(info) >= {"score", "milestones", "fell", "t", "seed", "instruction"}
    env.close()


def test_chunk_of_commands_and_bad_actions():
    env = gym.make("HafDrake-v0", task="toy_storage", chunk=4, duration=0.4)
    layout = env.unwrapped.layout
    assert env.action_space.shape == (4, layout.dim)
    env.reset(seed=1)
    chunk = np.tile(layout.nominal, (4, 1))
    pan = layout.index("pan")
    chunk[:, pan] = 0.3
    chunk[1, 0] = np.nan                               # held at the last valid value, as the controller does
    chunk[2, -1] = 9.0                                 # clamped to the channel's limit
    obs, _, terminated, truncated, info = env.step(chunk)
    assert info["t"] == pytest.approx(0.2)
    assert info["command_events"] == {"nonfinite": 1, "clamped": 1}
    assert np.isfinite(obs["state"]).all() and not terminated and not truncated
    with pytest.raises(ValueError, match="shape"):
        env.step(chunk[0])
    obs, _, terminated, truncated, info = env.step(chunk)
    assert truncated and not terminated and info["t"] == pytest.approx(0.4)
    head = proprio_names(env.unwrapped.station.handles.robot).index(layout.spec.channels[pan].joint)
    assert obs["state"][head] > 0.1                    # the head turns toward the commanded pan
    env.close()


def test_same_seed_same_first_observation():
    env = gym.make("HafDrake-v0", task="table_tidy", privileged=True, duration=1.0)
    first, info = env.reset(seed=7)
    again, _ = env.reset(seed=7)
    other, _ = env.reset(seed=8)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.array_equal(first["oracle"], other["oracle"])
    assert info["seed"] == 7 and info["instruction"] == sample_instance(load_task("table_tidy"), 7).instruction
    env.close()


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(SpecError, match="unknown task 'nope'") as err:
        gym.make("HafDrake-v0", task="nope")
    assert all(name in str(err.value) for name in task_names())
