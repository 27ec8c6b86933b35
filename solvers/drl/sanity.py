"""Sanity check of the DRL agents outside this project's environment: Gymnasium's Pendulum-v1.

A correct DDPG, SAC or diffusion-actor DDPG swings the pendulum up within about 10-15k steps (mean
episode return above about -250). Run through ``python -m moisac.bench pendulum``; not a test.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch

from .common import HParams, make_generators
from .gdmddpg import GDMDDPG
from .presets import preset
from .replay import ReplayBuffer, ReplayConfig
from .sac import SAC

__all__ = ["pendulum"]


def pendulum(method: str, steps: int = 12_000, seed: int = 0) -> float:
    """Train one agent of a preset on Pendulum-v1 (actions scaled by 2); mean return of the last 10 episodes."""
    hp = HParams(batch_size=128, learning_starts=1000, actor_lr=1e-3, critic_lr=1e-3, f_min=1000).with_overrides(
        preset(method)["hp"])
    env = gym.make("Pendulum-v1")
    agent = (SAC if hp.algo == "sac" else GDMDDPG)(3, 1, hp, [seed])
    buf = ReplayBuffer(1, 3, 1, ReplayConfig(scheme=hp.replay, capacity=100_000, f_min=hp.f_min))
    gens, rng = make_generators([seed + 5]), np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    ret, rets = 0.0, []
    for t in range(steps):
        if t < hp.learning_starts:
            a = rng.uniform(-1, 1, (1, 1))
        else:
            a = agent.act(torch.as_tensor(obs, dtype=torch.float32)[None], explore=True).numpy()
        obs2, r, term, trunc, _ = env.step(2 * a[0])
        buf.add(obs[None], a, np.array([r]), obs2[None], np.array([float(term)]))
        ret, obs = ret + r, obs2
        if t >= hp.learning_starts:
            batch = buf.sample(hp.batch_size, gens, u=t % 200 + 1, U=200)
            buf.update_priorities(batch.idx, agent.update(batch)["td"])
        if term or trunc:
            rets.append(ret)
            ret, (obs, _) = 0.0, env.reset()
    return float(np.mean(rets[-10:]))


def run(methods=("ddpg", "sac", "gdm-ddpg+np"), steps: int = 12_000) -> None:
    print(f"Pendulum-v1, {steps} steps, one seed; a return above about -250 means the swing-up was learned")
    for m in methods:
        t = time.perf_counter()
        r = pendulum(m, steps)
        print(f"{m:<14} last-10-episode return {r:8.1f}   ({time.perf_counter() - t:.0f} s)")
