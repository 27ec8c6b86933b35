"""Benchmark of the per-slot convex baselines: ``run()`` prints milliseconds per slot of each step.

Measured on the same random slots (paper sizes M = 4, N = 3, L = 16, ``Scenario()``, UAV positions
uniform in the area, one NLoS draw each), all in one run:

* BS SDR (cached `BSProblem`, Parameters re-set) against a freshly built problem: time ratio and
  the largest difference of the optimum;
* IRS SDR (cached `IRSProblem`) and the fast element-wise IRS update on the same (W, Gamma): time
  and the objective G reached (fast / SDR-after-randomisation, and SDR value);
* WMMSE (given theta), the sum-rate AO, the full trade-off sweep (`ao.tradeoff`, default taus) and
  the episode configuration's sweep; one short ao-greedy episode for ms per environment slot.

It prints numbers and asserts nothing about time. Targets are Gamma = tau SINR^rate as in the sweep.
"""

from __future__ import annotations

import platform
import statistics
import time

import numpy as np

from moisac import Scenario, physics

from . import ao, bs_step, irs_step
from .closed_forms import wmmse
from .slot import SlotWeights, slot_from_scenario
from .trajectories import EpisodeConfig, run_episode

__all__ = ["run"]


def _ms(f, reps: int = 1) -> tuple[float, object]:
    t = time.perf_counter()
    for _ in range(reps):
        out = f()
    return (time.perf_counter() - t) / reps * 1e3, out


def _med(x) -> str:
    return f"{statistics.median(x):8.2f}"


def run(slots: int = 8, seed: int = 0, episode_slots: int = 10) -> None:
    """Print the benchmark (about 30-60 s on one core)."""
    sc = Scenario()
    w = SlotWeights.of(sc)
    rng = np.random.default_rng(seed)
    print(f"convex baselines benchmark: M={sc.M} N={sc.N} L={sc.L}, {slots} random slots, seed {seed}, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    data = []
    for _ in range(slots):
        q = np.array([rng.uniform(0, 300), rng.uniform(0, 300), sc.uav.altitude])
        s = slot_from_scenario(sc, q, nlos=physics.draw_nlos(rng, (sc.N, sc.M)))
        th0 = physics.sensing_optimal_phases(s.b, s.alpha_br)
        t_rate, (W, th, _) = _ms(lambda: ao.ao_sum_rate(s, th0))
        sinr = s.sinr(W, th)
        Gamma = np.where(0.5 * sinr >= 1e-3, 0.5 * sinr, 0.0)
        data.append((s, W, th, Gamma, t_rate))
    bs_step._problem(sc.M, sc.N)  # build once outside the timing (its cost is the "fresh" column)

    t_bs, t_fresh, dv, t_w = [], [], [], []
    for s, W, th, Gamma, _ in data:
        a, r1 = _ms(lambda: bs_step.bs_sdr(s, th, Gamma), reps=3)
        b, r2 = _ms(lambda: bs_step.bs_sdr(s, th, Gamma, fresh=True))
        t_bs.append(a)
        t_fresh.append(b)
        dv.append(abs(r1.sdr_value - r2.sdr_value) / r2.sdr_value)
        t_w.append(_ms(lambda: wmmse(s.H(th), s.p_max, s.noise), reps=3)[0])
    print(f"\n{'step':46s} {'median ms/slot':>14s}")
    print(f"{'BS SDR, cached problem (re-solve)':46s} {_med(t_bs):>14s}")
    print(f"{'BS SDR, freshly built problem':46s} {_med(t_fresh):>14s}")
    print(f"  fresh / cached time ratio: {statistics.median(t_fresh) / statistics.median(t_bs):.2f}x; "
          f"largest relative difference of the optimum: {max(dv):.1e}")
    print(f"{'WMMSE (given theta, to convergence)':46s} {_med(t_w):>14s}")
    print(f"{'sum-rate AO (WMMSE + element-wise theta)':46s} {_med([d[4] for d in data]):>14s}")

    irs_step.IRSProblem(sc.L, sc.N)
    for tau in (0.5, 0.9):
        t_sdr, t_fast, ratio, gap, irs_fresh = [], [], [], [], []
        for k, (s, W_rate, th, _, _) in enumerate(data):
            sinr = s.sinr(W_rate, th)
            Gamma = np.where(tau * sinr >= 1e-3, tau * sinr, 0.0)
            W = bs_step.bs_sdr(s, th, Gamma).W  # as inside the AO: the IRS step follows a BS step
            a, rs = _ms(lambda: irs_step.irs_sdr(s, W, Gamma, theta_fallback=th))
            b, rf = _ms(lambda: irs_step.irs_elementwise_gain(s, W, th, Gamma, keep=ao.FAST_KEEP), reps=3)
            t_sdr.append(a)
            t_fast.append(b)
            if rs.ok and rf.ok:
                ratio.append(rf.gain / rs.gain)
                gap.append(rf.gain / rs.sdr_value)
            if k < 2 and tau == 0.5:
                irs_fresh.append(_ms(lambda: irs_step.irs_sdr(s, W, Gamma, theta_fallback=th, fresh=True))[0] / a)
        print(f"{f'IRS SDR + randomisation, cached (tau={tau})':46s} {_med(t_sdr):>14s}")
        print(f"{f'IRS fast element-wise update (tau={tau})':46s} {_med(t_fast):>14s}")
        if irs_fresh:
            print(f"  IRS SDR fresh / cached time ratio: {statistics.median(irs_fresh):.2f}x")
        print(f"  fast / SDR time: {statistics.median(t_fast) / statistics.median(t_sdr):.3f}; G reached, fast / "
              f"SDR-randomised: median {statistics.median(ratio):.3f} (min {min(ratio):.3f}, max {max(ratio):.3f}); "
              f"fast / SDR bound: median {statistics.median(gap):.3f} (min {min(gap):.3f})")

    t_full, t_sdr_ao, t_ep, better, eps_ratio = [], [], [], [], []
    cfg = EpisodeConfig()
    for k, (s, *_rest) in enumerate(data):
        a, tr = _ms(lambda: ao.tradeoff(s, w))
        t_full.append(a)
        t_ep.append(_ms(lambda: ao.tradeoff(s, w, taus=cfg.taus, max_iter=cfg.max_iter))[0])
        if k < 3:
            b, tr2 = _ms(lambda: ao.tradeoff(s, w, irs="sdr"))
            t_sdr_ao.append(b)
            better.append(tr.best.value - tr2.best.value)
            eps_ratio += [p.gain / q.gain for p, q in zip(tr.points[2:], tr2.points[2:]) if p.tau == q.tau]
    print(f"{'full AO sweep (4 taus, fast IRS, polish)':46s} {_med(t_full):>14s}")
    print(f"{'episode AO sweep (EpisodeConfig)':46s} {_med(t_ep):>14s}")
    print(f"{'full AO sweep with the IRS SDR step (3 slots)':46s} {_med(t_sdr_ao):>14s}"
          f"   best f(fast) - f(SDR) = {', '.join(f'{x:+.3f}' for x in better)}")
    print(f"  eps points, G(fast AO) / G(SDR AO): median {statistics.median(eps_ratio):.3f} "
          f"(min {min(eps_ratio):.3f}, max {max(eps_ratio):.3f}, {len(eps_ratio)} points)")

    sc_ep = sc.with_overrides({"horizon.slots": episode_slots})
    for method, flight in (("ao-greedy", "greedy"), ("ao-hover", "hover")):
        a, ep = _ms(lambda: run_episode(flight, sc_ep, seed=0, channel_knowledge="full"))
        print(f"{method + f' episode, full knowledge, T={episode_slots}':46s} {a / episode_slots:>14.2f}"
              f"   (mean R {ep['rate'].mean():.2f}, G {ep['gain_db'].mean():.1f} dB)")
    for name, st in (("BS", bs_step.STATS), ("IRS", irs_step.STATS)):
        print(f"{name} SDR solves {st['solves']}: optimal_inaccurate {st['optimal_inaccurate']} (accepted, flagged), "
              f"retried after a solver failure {st['retried']}, solver_error {st['solver_error']}, "
              f"infeasible {st['infeasible']}")

if __name__ == "__main__":
    run()
