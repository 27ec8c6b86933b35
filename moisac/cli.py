"""The `moisac` command line. Verbs so far: `demo`. (`train`, `study` and `reproduce` come next.)

Bad input (an unknown scenario field, an impossible value) is reported in one line naming the field,
with exit status 2 and no traceback.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from typing import Any, Sequence

import numpy as np

from .scenario import ConfigError, Scenario

__all__ = ["main", "parse_overrides"]


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["bs.power_dbm=35", "reward.zeta=[0.5,0.5,0]"]`` -> dotted overrides; values are TOML literals
    (numbers, true/false, arrays, quoted strings); anything else is taken as a bare string."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(item, item, "--set KEY=VALUE, for example --set bs.power_dbm=35")
        try:
            out[key] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw.strip()
    return out


def _scenario(args: argparse.Namespace) -> Scenario:
    return Scenario().with_overrides(parse_overrides(args.set or []))


def _cmd_demo(args: argparse.Namespace) -> int:
    """One episode of the random and the sensing-optimal policy, with the slot-average metrics."""
    from solvers.heuristic import RandomPolicy, SensingOptimalPolicy

    from .vec import BatchedIRSISACEnv

    sc = _scenario(args)
    seeds = list(range(args.seed, args.seed + args.episodes))
    policies = {"random": RandomPolicy(sc, seed=args.seed), "sensing-optimal": SensingOptimalPolicy([sc] * len(seeds))}
    print(f"moisac demo: M={sc.M} antennas, N={sc.N} users, L={sc.L} IRS elements, P_max={sc.bs.power_dbm:g} dBm, "
          f"T={sc.horizon.slots} slots, {len(seeds)} episode(s) per policy (seeds {seeds[0]}..{seeds[-1]})")
    header = f"{'policy':<16}{'return':>10}{'rate bit/s/Hz':>15}{'G dB':>9}{'energy J/slot':>15}{'penalties':>11}  final UAV position"
    print(header)
    print("-" * len(header))
    for name, policy in policies.items():
        env = BatchedIRSISACEnv([sc] * len(seeds))
        obs, _ = env.reset(seed=seeds)
        ret = np.zeros(len(seeds))
        rate, gain_db, energy, pen = [], [], [], []
        for _ in range(sc.horizon.slots):
            obs, r, term, _, info = env.step(policy(obs))
            ret += r
            rate.append(info["rate"]), gain_db.append(info["gain_db"]), energy.append(info["energy"])
            pen.append(info["violation"])
        pos = info["position"].mean(axis=0)
        print(f"{name:<16}{ret.mean():>10.1f}{np.mean(rate):>15.3f}{np.mean(gain_db):>9.2f}{np.mean(energy):>15.2f}"
              f"{np.sum(pen) / len(seeds):>11.1f}  ({pos[0]:.0f}, {pos[1]:.0f}, {pos[2]:.0f})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="moisac", description="Multi-objective low-altitude IRS-assisted ISAC toolkit.")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    d = sub.add_parser("demo", help="one episode of a random and a sensing-optimal policy, metrics printed",
                       description=_cmd_demo.__doc__)
    d.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    d.add_argument("--episodes", type=int, default=3, help="episodes (seeds) per policy, run as one batch (default 3)")
    d.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="scenario override, repeatable: --set bs.power_dbm=35 --set uav.altitude=60")
    d.set_defaults(func=_cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"moisac: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
