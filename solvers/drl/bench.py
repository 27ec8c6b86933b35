"""Training-cost benchmark: ms per agent-update, achieved GFLOP/s against this machine's fp32 matmul
peak (both measured in the same run), and the cost of K agents trained as one computation.

Run through ``python -m moisac.bench train``. Nothing here is a test: no number is asserted.
"""

from __future__ import annotations

import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from .common import HParams
from .gdmddpg import GDMDDPG
from .replay import ReplayBuffer, ReplayConfig
from .sac import SAC

__all__ = ["matmul_peak_gflops", "update_cost", "run"]

PAPER = {"hidden": 256, "diffusion_steps": 5, "batch_size": 128}
QUICK = {"hidden": 64, "diffusion_steps": 5, "batch_size": 64}


def matmul_peak_gflops(n: int = 2048, repeat: int = 5) -> float:
    """Best fp32 GFLOP/s of an n x n x n matmul with all of torch's threads: the machine's practical peak."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best / 1e9


def _agent_and_buffer(method: str, K: int, sizes: dict, obs_dim: int = 16, act_dim: int = 42):
    hp = HParams().with_overrides({**sizes, **({"algo": "sac"} if method == "sac" else {}),
                                   **({"actor": "mlp"} if method == "ddpg" else {})})
    cls = SAC if method == "sac" else GDMDDPG
    agent = cls(obs_dim, act_dim, hp, list(range(K)))
    buf = ReplayBuffer(K, obs_dim, act_dim, ReplayConfig(scheme="uniform", capacity=4096))
    g = torch.Generator().manual_seed(0)
    for _ in range(1024):
        buf.add(torch.rand(K, obs_dim, generator=g), torch.rand(K, act_dim, generator=g) * 2 - 1,
                torch.randn(K, generator=g), torch.rand(K, obs_dim, generator=g), torch.zeros(K))
    batch = buf.sample(hp.batch_size, [torch.Generator().manual_seed(k) for k in range(K)])
    return agent, batch


def update_cost(method: str, K: int, sizes: dict, seconds: float = 2.0) -> tuple[float, float]:
    """(seconds per K-agent update, FLOPs per K-agent update, counted by torch's flop counter)."""
    agent, batch = _agent_and_buffer(method, K, sizes)
    with FlopCounterMode(display=False) as fc:
        agent.update(batch)
    flops = fc.get_total_flops()
    for _ in range(3):
        agent.update(batch)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or n < 5:
        agent.update(batch)
        n += 1
    return (time.perf_counter() - t0) / n, flops


def run(method: str = "gdmddpg", Ks=(1, 4, 16), seconds: float = 2.0) -> None:
    peak = matmul_peak_gflops()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; fp32 matmul peak (2048^3): {peak:.1f} GFLOP/s")
    print(f"method {method}; one update = critic step + actor step through the chain + soft updates")
    for name, sizes in (("paper", PAPER), ("quick", QUICK)):
        print(f"\n{name} sizes {sizes}")
        print(f"{'K':>4}{'ms/update(K)':>14}{'ms/agent-update':>17}{'GFLOP/agent-upd':>17}{'GFLOP/s':>10}{'% of peak':>11}{'cost vs K=1':>13}")
        base = None
        for K in Ks:
            dt, flops = update_cost(method, K, sizes, seconds)
            base = base or dt
            gfs = flops / dt / 1e9
            print(f"{K:>4}{dt * 1e3:>14.2f}{dt * 1e3 / K:>17.3f}{flops / K / 1e9:>17.4f}{gfs:>10.1f}{100 * gfs / peak:>10.1f}%"
                  f"{dt / base:>12.2f}x")


def paper_cost(methods=("gdmddpg", "ddpg", "sac"), Ks=(1, 4), episodes: int = 2) -> None:
    """Seconds per training episode at the paper's sizes (T = 100, Table I hyperparameters, one update
    per slot) and what that makes a paper-profile run of 4500 episodes. Two warm-up episodes fill the
    buffer past a batch; the `episodes` after them, every slot with its update, are timed."""
    import tempfile

    from .train import make_spec, train

    print(f"paper profile: {episodes} timed episodes of T = 100 per job (after 2 warm-up episodes), "
          f"extrapolated to N_e = 4500, one update per slot")
    print(f"{'method':<10}{'K':>4}{'s/episode':>11}{'h per paper run (K agents)':>29}{'h per agent':>13}")
    for m in methods:
        for K in Ks:
            spec = make_spec(m, episodes + 2, list(range(K)), hp_overrides={"learning_starts": 0},
                             eval_every=0, eval_episodes=1, checkpoint_every=10 ** 9)
            stamps: dict[int, float] = {}
            with tempfile.TemporaryDirectory() as d:
                train(spec, d, progress=False, on_episode=lambda done: stamps.__setitem__(done, time.perf_counter()))
            dt = (stamps[episodes + 2] - stamps[2]) / episodes
            print(f"{m:<10}{K:>4}{dt:>11.2f}{dt * 4500 / 3600:>29.1f}{dt * 4500 / 3600 / K:>13.2f}")
