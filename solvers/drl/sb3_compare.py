"""This project's SAC held against Stable-Baselines3's SAC: same environment, same budget, same
hyperparameters where both have them, same evaluation episodes (seeds), deterministic policies.

Run through ``python -m moisac.bench sac-vs-sb3`` (needs ``pip install stable-baselines3``; it is
not a dependency of the toolkit). Prints each seed's final evaluation return and the mean with a
95% confidence interval (Student t over seeds) for both, and their difference.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from scipy import stats

from moisac.env import IRSISACEnv
from moisac.scenario import Scenario
from solvers.conventions import eval_seed

from .train import make_spec, train

__all__ = ["run", "mean_ci"]


def mean_ci(x: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its Student-t confidence interval."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return float(x.mean()), float("nan")
    return float(x.mean()), float(stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))


def _sb3_eval(model, scenario: Scenario, seed: int, episodes: int) -> float:
    rets = []
    for e in range(episodes):
        env = IRSISACEnv(scenario)
        obs, _ = env.reset(seed=eval_seed(seed, e))  # the episodes moisac's evaluation uses
        total, done = 0.0, False
        while not done:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, done, _, _ = env.step(a)
            total += r
        rets.append(total)
    return float(np.mean(rets))


def run(episodes: int = 60, seeds: Sequence[int] = (0, 1, 2), scenario_overrides: dict | None = None,
        hp_overrides: dict | None = None, eval_episodes: int = 3, out: str = "runs/bench-sac-vs-sb3") -> dict:
    try:
        from stable_baselines3 import SAC as SB3SAC
    except ImportError:  # pragma: no cover - optional
        raise SystemExit("sac-vs-sb3 needs Stable-Baselines3: .venv/bin/pip install stable-baselines3")
    spec = make_spec("sac", episodes, list(seeds), scenario_overrides=scenario_overrides,
                     hp_overrides=hp_overrides, eval_every=0, eval_episodes=eval_episodes, checkpoint_every=10 ** 9)
    hp, sc = spec.hp, spec.scenarios[0]
    T = sc.horizon.slots
    print(f"budget: {episodes} episodes x {T} slots per seed, seeds {list(seeds)}; hidden {hp.hidden}x{hp.hidden}, "
          f"lr {hp.actor_lr}, batch {hp.batch_size}, buffer {hp.buffer_size}, learning_starts {hp.learning_starts}")
    t = time.perf_counter()
    res = train(spec, out, progress=True, resume=False)
    t_ours = time.perf_counter() - t
    ours = [r["return"] for r in res["eval"] if r["episode"] == episodes]
    sb3, t_sb3 = [], 0.0
    for s in seeds:
        t = time.perf_counter()
        model = SB3SAC("MlpPolicy", IRSISACEnv(sc), learning_rate=hp.actor_lr, buffer_size=hp.buffer_size,
                       learning_starts=hp.learning_starts, batch_size=hp.batch_size, tau=hp.tau, gamma=hp.gamma,
                       train_freq=1, gradient_steps=hp.updates_per_step, ent_coef=f"auto_{hp.sac_init_alpha}",
                       policy_kwargs={"net_arch": [hp.hidden, hp.hidden]}, seed=s, device="cpu", verbose=0)
        model.learn(total_timesteps=episodes * T, progress_bar=False)
        t_sb3 += time.perf_counter() - t
        sb3.append(_sb3_eval(model, sc, s, eval_episodes))
    (m1, h1), (m2, h2) = mean_ci(ours), mean_ci(sb3)
    print(f"{'':<16}" + "".join(f"{'seed ' + str(s):>12}" for s in seeds) + f"{'mean +- 95% CI':>22}{'wall s':>9}")
    print(f"{'moisac SAC':<16}" + "".join(f"{x:>12.1f}" for x in ours) + f"{m1:>14.1f} +- {h1:<6.1f}{t_ours:>8.0f}")
    print(f"{'SB3 SAC':<16}" + "".join(f"{x:>12.1f}" for x in sb3) + f"{m2:>14.1f} +- {h2:<6.1f}{t_sb3:>8.0f}")
    d, hd = mean_ci(np.subtract(ours, sb3))
    print(f"difference (moisac - SB3, paired by seed): {d:.1f} +- {hd:.1f}"
          f" -> {'within noise' if abs(d) <= hd else 'outside the 95% CI'}")
    return {"ours": ours, "sb3": sb3}
