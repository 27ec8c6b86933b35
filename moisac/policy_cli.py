"""The `moisac export` and `moisac rollout` verbs: a trained run's policy as a small file, and its greedy
evaluation without training (as RL Zoo's enjoy does with its trained agents).

    moisac export RUN_DIR POLICY.pt             # the actors and the spec only (solvers/drl/export.py)
    moisac rollout POLICY.pt                    # its greedy evaluation episodes, one row per seed
    moisac rollout RUN_DIR --zeta 1,0.5,1       # scored (and, for a conditioned agent, shown) another weight

Without ``--episodes``, `rollout` runs the run's own number of evaluation episodes on the runner's
evaluation episodes and the final evaluation's noise streams: a finished run's last eval.csv rows come
back exactly. Bad input (an unreadable file, a wrong weight) exits 2 with one line.
"""

from __future__ import annotations

import argparse
import json
import sys

from .scenario import ConfigError

__all__ = ["add_parsers", "parse_zeta"]


def parse_zeta(text: str) -> tuple[float, float, float]:
    """"1,0.5,1" -> (1.0, 0.5, 1.0): three finite weights >= 0, not all 0 (ConfigError naming --zeta)."""
    try:
        z = tuple(float(v) for v in text.split(","))
    except ValueError:
        z = ()
    if len(z) != 3 or any(not (v == v and abs(v) != float("inf")) or v < 0 for v in z) or sum(z) == 0:
        raise ConfigError("--zeta", text, "three weights zeta1,zeta2,zeta3 >= 0, not all 0, as 1,0.5,1")
    return z


def _load(path: str, device: str | None):
    from solvers import api

    try:
        return api.load_policy(path, device=device)
    except api.CheckpointError as e:
        raise _Refused(" ".join(str(e).split())) from None
    except (KeyError, TypeError, ValueError, RuntimeError) as e:  # a checkpoint that does not fit its spec.json
        raise _Refused(f"{path}: checkpoint does not match its spec.json ({type(e).__name__}: "
                       f"{' '.join(str(e).split())[:300]})") from None


class _Refused(Exception):
    """A file this verb cannot use: printed as one line, exit status 2."""


def _cmd_export(args: argparse.Namespace) -> int:
    """Write a trained DRL run's policy to a small file: its actors' weights and its spec, without the
    critics, optimiser states and replay buffers of checkpoint.pt. `moisac rollout` evaluates it."""
    from pathlib import Path

    from solvers import api

    from .atomic import check_writable

    check_writable(args.out)
    try:
        h = api.export_policy(args.run_dir, args.out)
    except api.CheckpointError as e:
        print(f"moisac: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    ck = Path(args.run_dir) / "checkpoint.pt"
    size = f"{h['bytes'] / 1e3:,.0f} kB" + (f" (checkpoint.pt: {ck.stat().st_size / 1e6:,.1f} MB)" if ck.is_file() else "")
    print(f"{h['method']}: {h['K']} agent(s), seeds {h['seeds']}, after {h['episodes']} training episodes -> "
          f"{args.out}, {size}")
    return 0


def _cmd_rollout(args: argparse.Namespace) -> int:
    """Evaluate a trained policy (an exported file or a run directory) on greedy evaluation episodes,
    without training: one row per agent (seed) of return, rate, G, energy and penalties, and their mean."""
    from solvers import api

    from .atomic import atomic_write, check_writable

    if args.episodes is not None and args.episodes < 1:
        raise ConfigError("--episodes", args.episodes, "an integer >= 1")
    zeta = parse_zeta(args.zeta) if args.zeta is not None else None
    if args.json:
        check_writable(args.json)
    try:
        spec, agent = _load(args.policy, args.device)
    except _Refused as e:
        print(f"moisac: error: {e}", file=sys.stderr)
        return 2
    if agent is None or not api.method(spec.method).learns:
        print(f"moisac: error: {args.policy}: method {spec.method!r} has no networks: no policy to roll out",
              file=sys.stderr)
        return 2
    rows = api.evaluate_policy(spec, agent, episodes=args.episodes, zeta=zeta)
    n = args.episodes or spec.eval_episodes
    weight = f", zeta = {zeta}" if zeta else ""
    print(f"{spec.method}: {spec.K} agent(s), {n} greedy evaluation episode(s) each{weight}")
    print(f"{'seed':>6}{'return':>10}{'rate':>8}{'G dB':>9}{'energy J':>10}{'penalties':>11}")
    for r in rows:
        print(f"{r['seed']:>6}{r['return']:>10.1f}{r['rate']:>8.3f}{r['gain_db']:>9.2f}{r['energy']:>10.2f}"
              f"{r['penalties']:>11.1f}")
    if len(rows) > 1:
        m = {k: sum(r[k] for r in rows) / len(rows) for k in ("return", "rate", "gain_db", "energy", "penalties")}
        print(f"{'mean':>6}{m['return']:>10.1f}{m['rate']:>8.3f}{m['gain_db']:>9.2f}{m['energy']:>10.2f}"
              f"{m['penalties']:>11.1f}")
    if args.json:
        out = [{**r, **({"zeta": list(r["zeta"])} if "zeta" in r else {})} for r in rows]
        atomic_write(args.json, json.dumps({"policy": str(args.policy), "method": spec.method, "episodes": n,
                                            "rows": out}, indent=1, allow_nan=False).encode())
        print(f"-> {args.json}")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("export", help="a trained DRL run's policy as a small file (actors only, no replay)",
                       description=_cmd_export.__doc__)
    e.add_argument("run_dir", metavar="RUN_DIR", help="a run directory of `moisac train` (spec.json, checkpoint.pt)")
    e.add_argument("out", metavar="POLICY", help="the file to write (a .pt)")
    e.set_defaults(func=_cmd_export)
    r = sub.add_parser("rollout", help="evaluate a trained policy (exported file or run directory) without training",
                       description=_cmd_rollout.__doc__)
    r.add_argument("policy", metavar="POLICY", help="a file of `moisac export`, or a run directory of `moisac train`")
    r.add_argument("--episodes", type=int, default=None,
                   help="greedy evaluation episodes per agent (default: the run's own eval_episodes)")
    r.add_argument("--zeta", default=None, metavar="Z1,Z2,Z3",
                   help="evaluate under these importance weights (a weight-conditioned agent is shown them)")
    r.add_argument("--json", metavar="FILE", help="also write the rows as JSON to FILE")
    r.add_argument("--device", default=None, help="torch device (default: cpu for a file, the run's own for a directory)")
    r.set_defaults(func=_cmd_rollout)
