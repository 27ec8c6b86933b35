"""Training-throughput benchmark of the real training loop: ``python -m moisac.bench train``.

For each method and agent count K it runs `solvers.drl.train.train` itself (collect: act, env step,
store; train: replay sample, gradient step, priorities) at the converge sizes (networks 64 wide,
batch 64, T = 100), once with the product's update path (``HParams.update = "compiled"``) and once with
the baseline (``"eager"``, the loop as it was before the compiled path), side by side in one process
and in turn (``--repeat`` times each, the best rate of each path kept), and prints one line per
(method, K)::

    METHOD K=k slots_per_s=S baseline_slots_per_s=B gflops=G peak_gflops=P peak_frac=F speedup=S/B ...

* S and B are agent-slots per second (K agents stepping together: K slots per loop step) over whole
  timed episodes, every slot with its gradient step. The warm-up (the random first ``learning_starts``
  slots, the compile and the first updates: `WARMUP_EPISODES` episodes) is outside the timing, and so
  is the final checkpoint (the run is stopped before it).
* G is the achieved GFLOP/s of the product path: its FLOPs per loop step (one ``act`` and one
  ``update``, counted by torch's FlopCounterMode on the same agent run eagerly: the same arithmetic)
  times its loop steps per second. P is the single-thread fp32 matmul peak (1024^3), measured in the
  same run, before the loops (it is measured again after them, and printed, to show the drift); F = G / P.

Caveat: the bench's replay buffer holds only a few hundred transitions, so RPER's cumulative sum over
its window (up to F_u = B_max = 100,000 entries early in a long run) costs less here than in a long run.
Nothing here is a test: no number is asserted. Run it with ``OMP_NUM_THREADS=1`` for one core.
"""

from __future__ import annotations

import gc
import tempfile
import time
from typing import Sequence

import torch
from torch.utils.flop_counter import FlopCounterMode

__all__ = ["matmul_peak_gflops", "loop_rate", "run", "paper_cost", "CONVERGE_SIZES", "WARMUP_EPISODES"]

CONVERGE_SIZES = {"hidden": 64, "batch_size": 64}  # the converge profile's networks and batch
WARMUP_EPISODES = 2  # untimed: the first has the random warm-up slots, the second the compile and first updates
T = 100  # slots per episode


def matmul_peak_gflops(n: int = 1024, repeat: int = 5) -> float:
    """Best fp32 GFLOP/s of an n x n x n matmul on torch's current threads (one, under OMP_NUM_THREADS=1)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best / 1e9


class _Stop(Exception):
    """Ends a benchmark run after its timed episodes, before the final checkpoint."""


def _spec(method: str, K: int, update: str, episodes: int, hp: dict | None = None):
    from .train import make_spec

    over = {**CONVERGE_SIZES, "learning_starts": T, "update": update, **(hp or {})}
    return make_spec(method, episodes + 1, list(range(K)), scenario_overrides={"horizon.slots": T},
                     hp_overrides=over, eval_every=0, eval_episodes=1, checkpoint_every=10 ** 9)


def loop_rate(method: str, K: int, update: str, episodes: int = 2, hp: dict | None = None) -> float:
    """Agent-slots per second of `train` over `episodes` timed episodes after `WARMUP_EPISODES`."""
    from .train import train

    total = WARMUP_EPISODES + episodes
    spec = _spec(method, K, update, total, hp)
    stamps: dict[int, float] = {}

    def on_episode(done: int) -> None:
        stamps[done] = time.perf_counter()
        if done == total:
            raise _Stop

    with tempfile.TemporaryDirectory() as d:
        try:
            train(spec, d, progress=False, on_episode=on_episode)
        except _Stop:
            pass
    gc.collect()
    return K * T * episodes / (stamps[total] - stamps[WARMUP_EPISODES])


def slot_flops(method: str, K: int, update: str, hp: dict | None = None) -> int:
    """FLOPs of one loop step of K agents (one ``act`` and one ``update``), counted on an agent of the
    path's arithmetic run eagerly (the compiled path computes the same operations, fused)."""
    from .train import _start

    spec = _spec(method, K, update, 1, hp)
    run = _start(spec)
    agent = run.agent
    from .common import Compiled

    for f in vars(agent).values():
        if isinstance(f, Compiled):
            f.compiled = None  # the same functions, eagerly: the counter sees every operation
    obs = torch.as_tensor(run.obs, dtype=torch.float32)
    a = agent.act(obs, explore=True).numpy().astype(float)
    for _ in range(T):
        obs2, r, term, _, info = run.env.step(a)
        terms = info["reward_terms"]
        run.buffer.add(run.obs, a, r, obs2, term.astype(float), rew_beam=terms[:, 0] + terms[:, 1])
        run.obs = obs2
    batch = run.buffer.sample(spec.hp.batch_size, run.sample_gens)
    with FlopCounterMode(display=False) as fc:
        agent.act(obs, explore=True)
        agent.update(batch)
    return fc.get_total_flops()


def run(methods: Sequence[str] = ("ddpg", "sac", "gdmddpg"), Ks: Sequence[int] = (1, 16, 64),
        episodes: int = 2, hp: dict | None = None, repeat: int = 2) -> list[str]:
    """Print (and return) one line per (method, K); see the module docstring. The product path and the
    baseline are measured one after the other for each (method, K), so that a drift of the machine's
    speed between hours falls on both, `repeat` times in turn (product, baseline, product, ...), each
    path's best rate kept: a load that comes and goes falls on both paths, not on whichever ran in it.
    ``hp``: hyperparameters of the product path only (as ``{"joint_step": True}``); the baseline is
    always the eager update with the preset's own."""
    hp = dict(hp or {})
    peak0 = matmul_peak_gflops()
    print(f"bench train: the real training loop at converge sizes {CONVERGE_SIZES}, T = {T}, one update per slot; "
          f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); {WARMUP_EPISODES} warm-up episodes, "
          f"then {episodes} timed (1 at K >= 64), best of {repeat} in turn; product path update=compiled{''.join(f' {k}={v}' for k, v in hp.items())}, "
          f"baseline update=eager", flush=True)
    lines = []
    for method in methods:
        for K in Ks:
            n = 1 if K >= 64 else episodes
            s = b = 0.0
            for _ in range(max(1, int(repeat))):  # in turn, the best of each
                s = max(s, loop_rate(method, K, "compiled", n, hp))
                b = max(b, loop_rate(method, K, "eager", n))
            f_new, f_old = slot_flops(method, K, "compiled", hp), slot_flops(method, K, "eager")
            g = f_new * s / K / 1e9  # FLOPs per loop step x loop steps per second
            line = (f"{method} K={K} slots_per_s={s:.0f} baseline_slots_per_s={b:.0f} gflops={g:.4g} "
                    f"peak_gflops={peak0:.1f} peak_frac={g / peak0:.3g} speedup={s / b:.2f} "
                    f"mflop_per_slot={f_new / K / 1e6:.1f} baseline_mflop_per_slot={f_old / K / 1e6:.1f} "
                    f"baseline_gflops={f_old * b / K / 1e9:.2f}")
            print(line, flush=True)  # as measured: a stopped run keeps its lines
            lines.append(line)
    print(f"(matmul peak: {peak0:.1f} GFLOP/s before the runs, the P of every line; {matmul_peak_gflops():.1f} after)",
          flush=True)
    return lines


def paper_cost(methods=("gdmddpg", "ddpg", "sac"), Ks=(1, 4), episodes: int = 2) -> None:
    """Seconds per training episode at the paper's sizes (T = 100, Table I hyperparameters, one update
    per slot) and what that makes a paper-profile run of 4500 episodes. Two warm-up episodes fill the
    buffer past a batch; the `episodes` after them, every slot with its update, are timed."""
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
