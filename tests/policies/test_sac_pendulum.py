"""Slow: the steering SAC (same actor, critics and update as HAF-Steer) solves Pendulum-v1."""

import time

import numpy as np
import pytest
import torch

from policies.steer.sac import ReplayBuffer, SACConfig, SpectralSAC

gym = pytest.importorskip("gymnasium")

TOTAL_STEPS = 6_000      # env steps (one update each after the random warm-up)
RANDOM_STEPS = 1_000     # uniform random actions first
EVAL_EVERY = 1_000
EVAL_EPISODES = 10       # deterministic (mean action) episodes of 200 steps


def evaluate(agent: SpectralSAC, env, episodes: int, seed: int) -> float:
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, ret = False, 0.0
        while not done:
            a = agent.act(torch.as_tensor(obs, dtype=torch.float32)[None], True)[0].numpy()
            obs, r, term, trunc, _ = env.step(a)
            ret += float(r)
            done = term or trunc
        returns.append(ret)
    return float(np.mean(returns))


@pytest.mark.slow
def test_sac_solves_pendulum():
    torch.manual_seed(0)
    env, eval_env = gym.make("Pendulum-v1"), gym.make("Pendulum-v1")
    cfg = SACConfig(hidden=256, layers=2, batch_size=256, utd=1, gamma=0.99, polyak=0.005,
                    actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, init_alpha=0.2,
                    target_entropy=-1.0, offline_ratio_start=0.0, offline_ratio_end=0.0,
                    seed=0)
    agent = SpectralSAC(3, 1, 2.0, cfg)   # Pendulum torque in [-2, 2]
    buf = ReplayBuffer(3, 1, TOTAL_STEPS)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    history, t0 = [], time.perf_counter()
    for step in range(1, TOTAL_STEPS + 1):
        if step <= RANDOM_STEPS:
            a = rng.uniform(-2.0, 2.0, 1).astype(np.float32)
        else:
            a = agent.act(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(obs, a, float(r), nxt, float(term))   # a time-limit end is not terminal
        obs = nxt
        if term or trunc:
            obs, _ = env.reset()
        if step > RANDOM_STEPS:
            agent.train_step(None, buf)
        if step % EVAL_EVERY == 0:
            history.append((step, evaluate(agent, eval_env, EVAL_EPISODES, 1000)))
    print(f"Pendulum-v1 SAC: eval returns {history}, {time.perf_counter() - t0:.0f} s")
    # the last two evaluations (20 episodes): a random policy scores about -1200
    assert np.mean([r for _, r in history[-2:]]) > -400, history
