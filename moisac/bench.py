"""Benchmarks: ``python -m moisac.bench <what>``. They print numbers; they assert nothing about time.

Subcommands (each one a function registered in `_COMMANDS`): ``physics`` (below), ``train`` (agent-slots/s
of the real training loop at K = 1, 16, 64, the product's update path beside the baseline, with FLOPs
and the fraction of the fp32 matmul peak; `solvers.drl.bench`), ``convex``
(ms per slot of each per-slot solver, cached vs fresh problems; `solvers.convex.bench`),
``paper-cost`` (one paper-profile training run, extrapolated from measured episodes),
``learn`` (do the DRL agents learn the task: rate, G, energy, penalties, saturation and return
against random and ao-hover with LoS knowledge; `solvers.drl.learn_bench`),
``pendulum`` (the DRL agents on Gymnasium's Pendulum-v1, a sanity check; `solvers.drl.sanity`) and
``sac-vs-sb3`` (this project's SAC against Stable-Baselines3's on the same budget; `solvers.drl.sb3_compare`).

* ``physics``: the environment's own step, ``BatchMDP.step`` (decode, move, draws, the fused slot
  evaluation, reward, observation), with K = 1 and with many copies (``--copies``, default 256, the
  vector environment's setting: generators drawing ahead), side by side with the physics it runs at
  the paper's sizes (M = 4, N = 3, L = 16, ``Scenario()``, T = 100): the fused batched evaluation
  ``slot_objectives`` (`physics.SlotEvaluator`, whose compiled loop over blocks of copies `kernels._slots`
  the step runs too) on a big batch, the batched
  composition of the public functions ``channels`` (with its random NLoS draw) + ``composite_channel``
  + ``sum_rate`` + ``beampattern_gain``, and a per-slot Python loop over the public functions (the
  baseline), for random UAV positions, full-power W and phases. It first checks that they give the same
  numbers and that one env step equals the public functions composed on its slot. Rates are slots per
  second (an env step of K copies is K slots), with microseconds per call; the load average is printed
  because other processes change them a lot on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from typing import Callable, Sequence

import numpy as np

__all__ = ["main"]


def _cores() -> tuple[int, int]:
    """(usable cores of this process, cores of the machine)."""
    total = os.cpu_count() or 1
    try:
        return len(os.sched_getaffinity(0)), total
    except AttributeError:  # pragma: no cover - not Linux
        return total, total


def _loadavg() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except (AttributeError, OSError):  # pragma: no cover - not Unix
        return "n/a"


def _best_median(rates: Sequence[float]) -> tuple[float, float]:
    return max(rates), statistics.median(rates)


# ----------------------------------------------------------------------------------------------
# physics
# ----------------------------------------------------------------------------------------------


def _physics_inputs(sc, B: int, seed: int):
    """B random slots: UAV positions in the area at the UAV altitude, full-power W, phases in [0, 2 pi)."""
    rng = np.random.default_rng(seed)
    q_r = np.empty((B, 3))
    q_r[:, 0] = rng.uniform(0.0, sc.geometry.x_max, B)
    q_r[:, 1] = rng.uniform(0.0, sc.geometry.y_max, B)
    q_r[:, 2] = sc.uav.altitude
    W = rng.standard_normal((B, sc.M, sc.N)) + 1j * rng.standard_normal((B, sc.M, sc.N))
    W *= np.sqrt(sc.bs.p_max / (np.abs(W) ** 2).sum(axis=(-2, -1), keepdims=True))
    theta = rng.uniform(0.0, 2.0 * np.pi, (B, sc.L))
    return q_r, W, theta


def _env_step_rates(sc, K: int, reps: int, seed: int) -> list[float]:
    """Slots per second of `BatchMDP.step` with K copies, as the vector environment runs it (its
    generators drawing ahead), one episode of T random actions per repetition (resets not timed)."""
    from .mdp import BatchMDP

    m = BatchMDP([sc] * K, draw_ahead=True)
    m.set_rngs([np.random.default_rng(seed + k) for k in range(K)])
    acts = np.random.default_rng(seed).uniform(-1.0, 1.0, (sc.horizon.slots, K, sc.action_dim))
    out = []
    for _ in range(reps):
        m.reset()
        t0 = time.perf_counter()
        for a in acts:
            m.step(a)
        out.append(K * len(acts) / (time.perf_counter() - t0))
    return out


def _env_step_check(ph, sc, K: int, seed: int) -> float:
    """Max relative difference of one `BatchMDP.step`'s (R^U, G) against the public functions composed
    on the same slot (positions, users, NLoS draw read ahead with `BatchMDP.peek_draws`, decoded action)."""
    from .mdp import BatchMDP, decode_action

    m = BatchMDP([sc] * K, draw_ahead=True)
    m.set_rngs([np.random.default_rng(seed + k) for k in range(K)])
    m.reset()
    a = np.random.default_rng(seed).uniform(-1.0, 1.0, (K, sc.action_dim))
    peeks = [m.peek_draws(k) for k in range(K)]
    info = m.step(a).info
    W, theta, _, _ = decode_action(a, sc.M, sc.N, sc.L, m.p_max, m.v_max)
    ch = ph.channels(m.link, info["position"], None, q_u=np.stack([p["q_u"][0] for p in peeks]), q_g=m.q_g,
                     nlos=np.stack([p["nlos"][0] for p in peeks]))
    H = ph.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
    rate, gain = ph.sum_rate(H, W, m.noise), ph.beampattern_gain(ch.b, theta, ch.H_br, W)
    return max(float(np.max(np.abs(info["rate"] - rate) / rate)), float(np.max(np.abs(info["gain"] - gain) / gain)))


def _cmd_physics(args: argparse.Namespace) -> int:
    from . import physics as ph
    from .scenario import Scenario

    sc = Scenario()
    noise = sc.channel.noise_power
    B, n_loop, reps, K_big = args.batch, args.loop, args.repeat, args.copies
    if B < 1 or n_loop < 1 or reps < 1 or K_big < 1:
        print("moisac.bench physics: --batch, --loop, --repeat and --copies must be >= 1", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    q_r, W, theta = _physics_inputs(sc, B, args.seed)
    usable, total = _cores()

    def fused(rng):
        return ph.slot_objectives(sc, q_r, rng, theta, W, noise)

    def composed(rng):
        ch = ph.channels(sc, q_r, rng)
        H = ph.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
        return ph.sum_rate(H, W, noise), ph.beampattern_gain(ch.b, theta, ch.H_br, W)

    def loop(rng, n):
        rate, gain = np.empty(n), np.empty(n)
        for i in range(n):
            ch = ph.channels(sc, q_r[i], rng)
            H = ph.composite_channel(ch.h_bu, ch.h_ru, theta[i], ch.H_br)
            rate[i] = ph.sum_rate(H, W[i], noise)
            gain[i] = ph.beampattern_gain(ch.b, theta[i], ch.H_br, W[i])
        return rate, gain

    def timed(f: Callable[[], object], n: int) -> list[float]:
        out = []
        for _ in range(reps):
            t0 = time.perf_counter()
            f()
            out.append(n / (time.perf_counter() - t0))
        return out

    print(f"moisac.bench physics: M={sc.M} N={sc.N} L={sc.L}, T={sc.horizon.slots}; env step with K = 1 and "
          f"K = {K_big} copies ({4 * reps} episodes each), batch {B} slots, loop {n_loop} slots, {reps} "
          "repetitions (best / median)")
    print(f"machine: {usable} usable of {total} cores ({platform.machine()}, {platform.processor() or 'cpu'}), "
          f"Python {platform.python_version()}, numpy {np.__version__}, OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS', 'unset')}; load average {_loadavg()}")

    # Same numbers: the fused evaluator (slot_objectives, the env's path) == composed == loop (the same
    # seed gives the same NLoS draws slot by slot), and one env step == the public functions.
    n_chk = min(n_loop, B)
    r_f, g_f = fused(np.random.default_rng(args.seed + 1))
    r_c, g_c = composed(np.random.default_rng(args.seed + 1))
    r_l, g_l = loop(np.random.default_rng(args.seed + 1), n_chk)
    err = max(float(np.max(np.abs(a - b) / np.abs(b))) for a, b in
              ((r_f, r_c), (g_f, g_c), (r_f[:n_chk], r_l), (g_f[:n_chk], g_l)))
    err_env = _env_step_check(ph, sc, min(K_big, 64), args.seed)
    print(f"check: fused == composed == loop, max relative difference {err:.1e}; env step == public "
          f"functions {err_env:.1e}" + ("" if max(err, err_env) < 1e-10 else "  <-- MISMATCH"))

    episodes = 4 * reps  # an env-step repetition is one short episode: take more of them
    rows = [("env step, K = 1 (BatchMDP.step)", _env_step_rates(sc, 1, episodes, args.seed), 1),
            (f"env step, K = {K_big} (BatchMDP.step)", _env_step_rates(sc, K_big, episodes, args.seed), K_big),
            ("fused batched (slot_objectives)", timed(lambda: fused(np.random.default_rng(1)), B), B)]
    if not args.no_composed:
        rows.append(("composed batched (public functions)", timed(lambda: composed(np.random.default_rng(1)), B), B))
    rows.append(("per-slot loop (public functions)", timed(lambda: loop(np.random.default_rng(1), n_loop), n_loop), 1))
    loop_best, loop_med = _best_median(rows[-1][1])
    print(f"{'':40}{'best slots/s':>14}{'median slots/s':>16}{'us/call (best)':>16}{'x loop (best)':>15}"
          f"{'x loop (median)':>17}")
    for name, rates, per_call in rows:
        best, med = _best_median(rates)
        print(f"{name:40}{best:14,.0f}{med:16,.0f}{per_call / best * 1e6:16,.1f}{best / loop_best:15,.1f}"
              f"{med / loop_med:17,.1f}")
    print("(us/call: per env step, per batched call, per slot of the loop)")
    print(f"total {time.perf_counter() - t_start:.1f} s")
    return 0


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def _add_physics(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("physics", help="the environment's step (K = 1 and many copies) and the batched physics "
                                       "vs a per-slot loop",
                       description=__doc__.split("* ``physics``: ")[1].split("\n\n")[0].replace("\n  ", " "))
    p.add_argument("--copies", type=int, default=256, help="copies K of the larger env-step batch (default 256)")
    p.add_argument("--batch", type=int, default=100_000, help="slots per batched call (default 100000)")
    p.add_argument("--loop", type=int, default=2_000, help="slots of the per-slot loop (default 2000)")
    p.add_argument("--repeat", type=int, default=5,
                   help="timed repetitions of each (default 5; the env steps time 4x as many episodes)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random inputs (default 0)")
    p.add_argument("--no-composed", action="store_true", help="skip the batched composition of the public functions")
    p.set_defaults(func=_cmd_physics)


def _add_solvers(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train", help="the real training loop's agent-slots/s at K = 1, 16, 64, against the baseline "
                                     "update path, with FLOPs and the fraction of the matmul peak")
    t.add_argument("--methods", default="ddpg,sac,gdmddpg", help="comma-separated DRL methods (default ddpg,sac,gdmddpg)")
    t.add_argument("--K", type=_int_at_least(1), nargs="+", default=[1, 16, 64], help="agent counts (default 1 16 64)")
    t.add_argument("--episodes", type=_int_at_least(1), default=2,
                   help="timed episodes of T = 100 per measurement, after 2 warm-up episodes (default 2; 1 at K >= 64)")
    t.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE",
                   help="hyperparameter of the product path only (repeatable), as joint_step=true; the baseline "
                        "keeps the preset's")
    t.add_argument("--repeat", type=_int_at_least(1), default=2,
                   help="measurements of each path, taken in turn, the best of each kept (default 2)")
    t.set_defaults(func=lambda a: _call("train", tuple(m.strip() for m in a.methods.split(",") if m.strip()),
                                        tuple(a.K), a.episodes, _hp(a.hp), a.repeat))
    pc = sub.add_parser("paper-cost", help="cost of one paper-profile training run (4500 episodes of T = 100)")
    pc.add_argument("--methods", nargs="+", default=["gdmddpg", "ddpg", "sac"])
    pc.add_argument("--K", type=int, nargs="+", default=[1, 4])
    pc.add_argument("--episodes", type=int, default=2, help="measured episodes (default 2)")
    pc.set_defaults(func=lambda a: _call("paper-cost", tuple(a.methods), tuple(a.K), a.episodes))
    c = sub.add_parser("convex", help="per-slot convex solvers: ms per slot, cached vs fresh cvxpy problems")
    c.set_defaults(func=lambda a: _call("convex"))
    p = sub.add_parser("pendulum", help="sanity check: the DRL agents on Gymnasium's Pendulum-v1")
    p.add_argument("--steps", type=int, default=12_000)
    p.add_argument("--methods", nargs="+", default=["ddpg", "sac", "gdm-ddpg+np"])
    p.set_defaults(func=lambda a: _call("pendulum", tuple(a.methods), a.steps))
    lr = sub.add_parser("learn", help="do the DRL agents learn? rate, G, energy, penalties, saturation, return "
                                      "against random and ao-hover (LoS), side by side")
    lr.add_argument("--methods", default="ddpg,sac,gdmddpg", help="comma-separated DRL methods (default ddpg,sac,gdmddpg)")
    lr.add_argument("--seeds", type=int, default=2, help="agents (seeds 0..N-1) per method (default 2)")
    lr.add_argument("--first-seed", type=_int_at_least(0), default=0,
                    help="seeds FIRST..FIRST+N-1 instead (more seeds of an earlier run, default 0)")
    lr.add_argument("--slots", type=int, default=None,
                    help="training slots per agent (default: the converge profile's 200000)")
    lr.add_argument("--horizon", type=int, default=100, help="slots per episode T (default 100)")
    lr.add_argument("--eval-episodes", type=int, default=5, help="evaluation episodes per seed (default 5)")
    lr.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE",
                    help="hyperparameter override (repeatable), over the converge profile's hidden=64 batch_size=64")
    lr.add_argument("--out", default=None,
                    help="keep the run directories here (default: a temporary folder); a killed run resumes from it")
    lr.add_argument("--workers", type=_int_at_least(1), default=1,
                    help="methods trained at once, one process each (default 1: one after another)")
    lr.add_argument("--eval-every", type=_int_at_least(0), default=0,
                    help="also evaluate every N episodes, for each run's eval.csv curve (default 0: at the end only)")
    lr.set_defaults(func=_cmd_learn)
    s = sub.add_parser("sac-vs-sb3", help="this project's SAC against Stable-Baselines3's SAC, same budget")
    s.add_argument("--episodes", type=int, default=60, help="training episodes per seed (default 60)")
    s.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    s.add_argument("--slots", type=int, default=100, help="horizon T (default 100, the paper's)")
    s.set_defaults(func=lambda a: _call("sac-vs-sb3", a.episodes, tuple(a.seeds),
                                        {"horizon.slots": a.slots}))


def _int_at_least(low: int) -> Callable[[str], int]:
    """argparse type: an integer >= `low` (a bad value is a usage error, exit status 2)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {v}")
        return v
    return parse


def _hp(items: Sequence[str]) -> dict:
    from .cli import parse_overrides

    return parse_overrides(list(items))


def _cmd_learn(args: argparse.Namespace) -> int:
    from .cli import parse_overrides

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    budget = {"slots": args.slots} if args.slots else {}  # default: the converge profile's
    _call("learn", methods, args.seeds, horizon=args.horizon, eval_episodes=args.eval_episodes,
          hp=parse_overrides(args.hp), out=args.out, workers=args.workers, eval_every=args.eval_every,
          first_seed=args.first_seed, **budget)
    return 0


def _call(name: str, *args, **kw) -> int:
    """Run the solver benchmark `name` (`solvers.api.benchmark`: the solvers are reached through the api)."""
    from solvers import api

    api.benchmark(name)(*args, **kw)
    return 0


# One entry per subcommand group: a function that adds its parsers (with func=...) to the subparsers.
_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_physics, _add_solvers]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m moisac.bench",
                                     description="moisac benchmarks (they print numbers, they assert nothing).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in _COMMANDS:
        add(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
