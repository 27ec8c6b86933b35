"""The `moisac` command line. Verbs: `demo`, `train`, `diagnose`, `export`, `rollout` (`moisac.policy_cli`),
`study list|run|status|plot|table`, `reproduce`; `moisac --version`.

Bad input (an unknown scenario field, an impossible value) is reported in one line naming the field,
with exit status 2 and no traceback. Ctrl-C prints one line ("interrupted at episode N; rerun the same
command to resume" where a training run saved its checkpoint) and exits with status 130.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import tomllib
from typing import Any, Sequence

import numpy as np

from .names import pick_name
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
    from solvers import api

    from .vec import BatchedIRSISACEnv

    if args.episodes < 1:
        raise ConfigError("--episodes", args.episodes, "an integer >= 1")
    if args.seed < 0:
        raise ConfigError("--seed", args.seed, "an integer >= 0")
    sc = _scenario(args)
    seeds = list(range(args.seed, args.seed + args.episodes))
    policies = {m: api.policy(m, [sc] * len(seeds), seed=args.seed) for m in ("random", "sensing-optimal")}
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


def _cmd_train(args: argparse.Namespace) -> int:
    """Train K agents of one method (K = --seeds, seeds --seed .. --seed+K-1) as one batched job into
    --out (spec.json, episodes.csv, eval.csv, checkpoint.pt); the same command again resumes it (Ctrl-C
    saves a checkpoint first). A method that does not train runs its evaluation episodes instead."""
    from pathlib import Path

    from solvers import api

    if args.list_methods:
        print(f"methods (solvers.api.REGISTRY):\n{api.describe_methods()}")
        return 0
    if args.algo is not None:  # case-insensitive, a close name suggested
        args.algo = pick_name("--algo", args.algo, list(api.REGISTRY), "method",
                              "all of them: moisac train --list-methods")
    if args.list_hp:
        print(hp_table(args.algo))
        return 0
    missing = [f for f, v in (("--algo", args.algo), ("--out", args.out)) if v is None]
    if missing:
        args.parser.error(f"the following arguments are required: {', '.join(missing)}")
    m = api.method(args.algo)
    if not m.trains:
        return _run_baseline(args)
    _check_counts(args)
    if args.episodes < 1:
        raise ConfigError("--episodes", args.episodes, "an integer >= 1")
    device = api.check_device(args.device, "--device")
    sc = Scenario().with_overrides({**m.scenario, **parse_overrides(args.set or [])})
    _preflight(args, sc, parse_overrides(args.hp or []))
    seeds = tuple(range(args.seed, args.seed + args.seeds))
    job = api.Job(args.algo, (sc,) * len(seeds), seeds, episodes=args.episodes, hp=parse_overrides(args.hp or []),
                  eval_episodes=args.eval_episodes, eval_every=args.eval_every, device=device,
                  checkpoint_every=args.checkpoint_every, dtype=args.dtype, resume=not args.no_resume)
    from .runner.cli import gradient_steps_note

    note = gradient_steps_note(job)  # a budget that ends before learning starts: warn, then run as asked
    if note:
        print(f"moisac: warning: {note}; train for --episodes {note.min_episodes} or more, or set "
              f"--hp {note.binding}", file=sys.stderr)
    try:
        res = api.run(job, args.out, progress=not args.quiet)
    except api.CheckpointError as e:
        print(f"moisac: error: {' '.join(str(e).split())}", file=sys.stderr)  # one line, always
        return 2
    except api.TrainingDiverged as e:
        print(f"moisac: training stopped: {e}", file=sys.stderr)
        return 1
    _print_eval(args.algo, f"{args.episodes} training episodes", len(seeds), str(Path(args.out)), res.eval)
    return 0


def _cmd_diagnose(args: argparse.Namespace) -> int:
    """Measure a trained DRL run on held-out greedy episodes: its critic's Q against the Monte-Carlo
    returns, the size and signal-to-noise of dQ/da per action group (W, theta, speed, yaw), the
    saturation of the actions and of the actor's pre-squash values, and what the episodes did
    (solvers/drl/diagnose.py explains every number)."""
    import json

    from solvers import api

    from .atomic import atomic_write

    if args.episodes < 1:
        raise ConfigError("--episodes", args.episodes, "an integer >= 1")
    if args.beam_gap < 0:
        raise ConfigError("--beam-gap", args.beam_gap, "an integer >= 0")
    if args.json:  # refused before the diagnosis is computed and printed
        from .atomic import check_writable

        check_writable(args.json)
    try:
        spec, agent = api.load_run(args.run_dir, device=args.device)
    except api.CheckpointError as e:
        print(f"moisac: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except (KeyError, TypeError, ValueError, RuntimeError) as e:  # a checkpoint that does not fit its spec.json
        msg = " ".join(str(e).split())
        print(f"moisac: error: {args.run_dir}: checkpoint does not match its spec.json ({type(e).__name__}: "
              f"{msg[:300]})", file=sys.stderr)
        return 2
    if agent is None or not api.method(spec.method).learns:
        print(f"moisac: error: {args.run_dir}: method {spec.method!r} has no networks: nothing to diagnose",
              file=sys.stderr)
        return 2
    d = {"run_dir": str(args.run_dir), **api.diagnose(spec, agent, episodes=args.episodes, beam_gap_every=args.beam_gap)}
    print(api.format_diagnosis(d))
    if args.json:
        atomic_write(args.json, json.dumps(d, indent=1, allow_nan=False).encode())
        print(f"-> {args.json}")
    return 0


def _preflight(args: argparse.Namespace, sc: Scenario, hp: dict[str, Any]) -> None:
    """The pre-flight budget of `moisac train` (`moisac.budget`): before anything is built or written,
    the run's memory is estimated from its inputs and refused (ConfigError naming the input that drives
    it) when over --max-memory or this machine's memory."""
    from solvers import api

    from . import budget

    limit = budget.parse_size(args.max_memory) if args.max_memory is not None else None
    est = api.memory_estimate(args.algo, sc, args.seeds, max(args.episodes, 1), hp,
                              names={"K": "--seeds", "episodes": "--episodes"}, set_hp=list(hp),
                              set_scenario=parse_overrides(args.set or []), eval_episodes=args.eval_episodes,
                              dtype=args.dtype)
    budget.check(est, limit)


def _check_counts(args: argparse.Namespace) -> None:
    """The flags of `moisac train` every method shares, checked before anything is written."""
    for flag, v, low in (("--seeds", args.seeds, 1), ("--seed", args.seed, 0), ("--eval-episodes", args.eval_episodes, 1),
                         ("--eval-every", args.eval_every, 0), ("--checkpoint-every", args.checkpoint_every, 1)):
        if v < low:
            raise ConfigError(flag, v, f"an integer >= {low}")


def _run_baseline(args: argparse.Namespace) -> int:
    """Methods that do not learn (the per-slot convex baselines, the sensing optimum): evaluation episodes."""
    import json
    from pathlib import Path

    from solvers import api

    from .atomic import atomic_write

    m = api.method(args.algo)
    _check_counts(args)
    api.check_device(args.device, "--device")
    sc = Scenario().with_overrides({**m.scenario, **parse_overrides(args.set or [])})
    if args.hp:
        raise ConfigError("--hp", args.hp, f"no hyperparameters: {args.algo} does not learn")
    _preflight(args, sc, {})
    seeds = tuple(range(args.seed, args.seed + args.seeds))
    # the method's options at their defaults (its own settings and the run's: an NSGA search's knowledge)
    hp = (m.options.resolve({**m.settings, **{k: getattr(args, k) for k in m.options.from_run}})
          if m.options is not None else {})
    knowledge = api.channel_knowledge(args.algo, args.knowledge)  # ao-hover-los fixes its own
    job = api.Job(args.algo, (sc,) * len(seeds), seeds, hp=hp, eval_episodes=args.eval_episodes, knowledge=knowledge)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = api.run(job, out, progress=not args.quiet)
    spec = {"method": args.algo, "seeds": list(seeds), "eval_episodes": args.eval_episodes,
            "knowledge": knowledge, "scenario": sc.to_dict()}
    atomic_write(out / "spec.json", lambda f: f.write(json.dumps(spec, indent=1).encode()))
    _write_csv(out / "eval.csv", api.EVAL_FIELDS, res.eval)
    if res.fronts is not None:  # a reference method (NSGA): every seed's front, the eval rows are its picks
        rows = [{"seed": s, "rate": f[0], "gain_db": f[1], "energy": f[2]}
                for s, F in zip(seeds, res.fronts) for f in F]
        _write_csv(out / "front.csv", ["seed", "rate", "gain_db", "energy"], rows)
        print(f"{args.algo}: {len(rows)} front points -> {out / 'front.csv'}")
    _print_eval(args.algo, f"{args.eval_episodes} evaluation episode(s) ({knowledge} channel knowledge)",
                len(seeds), str(out), res.eval)
    return 0


def _write_csv(path, fields: Sequence[str], rows: list[dict]) -> None:
    import csv
    import io

    from .atomic import atomic_write

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields))
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, lambda f: f.write(buf.getvalue().encode()))


def _print_eval(method: str, what: str, K: int, out: str, rows: list[dict]) -> None:
    print(f"{method}: {what} x {K} seed(s) -> {out}")
    print(f"{'seed':>6}{'eval return':>13}{'rate':>8}{'G dB':>9}{'energy J':>10}{'penalties':>11}")
    for r in rows:
        print(f"{r['seed']:>6}{r['return']:>13.1f}{r['rate']:>8.3f}{r['gain_db']:>9.2f}{r['energy']:>10.2f}"
              f"{r['penalties']:>11.1f}")


def _version() -> str:
    """The installed package's version (its metadata), else `moisac.__version__`."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("moisac")
    except PackageNotFoundError:
        from . import __version__

        return __version__


def _type_name(t: Any) -> str:
    import typing

    if typing.get_origin(t) is typing.Literal:
        return "|".join(map(str, typing.get_args(t)))
    return getattr(t, "__name__", str(t).replace("typing.", ""))


def hp_table(algo: str | None = None, width: int = 100) -> str:
    """The options of a method as `moisac train --list-hp` prints them: name, type, the value the
    method's preset uses (marked * where it is not the options type's own default) and the meaning.
    Without `algo`, the defaults of the DRL hyperparameters (`HParams`)."""
    import dataclasses
    import textwrap

    from solvers import api

    opts = api.HP if algo is None else api.method(algo).options
    if opts is None:
        return f"{algo}: no options (--hp): the method has no hyperparameters"
    base = dataclasses.asdict(opts.build({}))
    used = base if algo is None else opts.resolve(dict(api.method(algo).settings))
    docs = getattr(api, "hp_docs", dict)() if opts is api.HP else {}  # {name: one-line doc}
    hints = opts.hints()
    rows = [(k, _type_name(hints.get(k, type(v))), repr(used[k]) + (" *" if used[k] != base[k] else ""))
            for k, v in base.items()]
    w = [max(len(r[i]) for r in rows + [("name", "type", "default")]) for i in range(3)]
    indent = sum(w) + 6
    title = (f"hyperparameters of {algo} (--hp NAME=VALUE), at the values its preset uses" if opts is api.HP and algo
             else f"options of {algo} (a study file's [{opts.name}] table), at the values it uses" if algo else
             "hyperparameters of the DRL methods (--hp NAME=VALUE), at HParams' defaults\n(each method's preset "
             "sets some: `moisac train --algo METHOD --list-hp` shows them)")
    lines = [title, f"{'name':<{w[0]}}  {'type':<{w[1]}}  {'default':<{w[2]}}  meaning", "-" * width]
    for name, typ, default in rows:
        doc = textwrap.wrap(docs.get(name, ""), max(width - indent, 30)) or [""]
        lines.append(f"{name:<{w[0]}}  {typ:<{w[1]}}  {default:<{w[2]}}  {doc[0]}".rstrip())
        lines += [" " * indent + d for d in doc[1:]]
    changed = [f"{k}={base[k]!r}" for k in base if used[k] != base[k]]
    if changed:
        lines.append(f"* set by the {algo} preset; the default without it: {', '.join(changed)}")
    return "\n".join(lines)


def _train_epilog() -> str:
    """The methods by family, names only (`--list-methods` gives one line each)."""
    import textwrap

    from solvers import api

    fams: dict[str, list[str]] = {}
    for n, m in api.REGISTRY.items():
        fams.setdefault(m.family, []).append(n)
    short = {"drl": "DRL (trained)", "convex": "convex (evaluated)", "heuristic": "closed form",
             "reference": "NSGA reference"}
    text = "; ".join(f"{short.get(f, f)}: {', '.join(ns)}" for f, ns in fams.items())
    return ("methods: " + "\n".join(textwrap.wrap(text, 78, subsequent_indent="  ", break_on_hyphens=False)) +
            "\nmore: --list-methods (one line each), --algo METHOD --list-hp (its hyperparameters)")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose epilog may be built when the help is shown (``epilog_fn``) and whose
    usage errors are one line, ``moisac: error: moisac train: ... (moisac train --help)``, exit 2."""

    def format_help(self) -> str:
        fn = getattr(self, "epilog_fn", None)
        if fn is not None:
            self.epilog = fn()
        return super().format_help()

    def error(self, message: str):
        import difflib
        import re

        m = re.search(r"invalid choice: '(.*?)' \(choose from (.*)\)", message)  # a verb, an option's choice
        close = m and difflib.get_close_matches(m.group(1).lower(), re.findall(r"'(.*?)'", m.group(2)), n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        self.exit(2, f"moisac: error: {self.prog}: {message}{hint} (see {self.prog} --help)\n")


def _unrecognized(parser: argparse.ArgumentParser, args: argparse.Namespace, extra: list[str]) -> None:
    """Refuse arguments no parser took, in one line, with the closest flag of the verb they followed."""
    import difflib

    leaf = getattr(args, "_leaf", parser)
    flags = [f for f in leaf._option_string_actions if f.startswith("--")]
    bad = next((a for a in extra if a.startswith("-")), extra[0])
    close = difflib.get_close_matches(bad.split("=")[0], flags, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]}?" if close else ""
    leaf.error(f"unrecognized argument{'s' * (len(extra) > 1)} {' '.join(extra)}{hint}")


def _narrow(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=26)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="moisac", description="Multi-objective low-altitude IRS-assisted ISAC toolkit.")
    p.add_argument("--version", action="version", version=f"moisac {_version()}")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB", parser_class=_Parser)
    d = sub.add_parser("demo", help="one episode of a random and a sensing-optimal policy, metrics printed",
                       description=_cmd_demo.__doc__)
    d.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    d.add_argument("--episodes", type=int, default=3, help="episodes (seeds) per policy, run as one batch (default 3)")
    d.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="scenario override, repeatable: --set bs.power_dbm=35 --set uav.altitude=60")
    d.set_defaults(func=_cmd_demo)

    t = sub.add_parser("train", help="train a DRL method, or run a baseline's evaluation episodes",
                       description=inspect.cleandoc(_cmd_train.__doc__), formatter_class=_narrow,
                       usage="moisac train --algo METHOD --out DIR [--episodes N] [--seeds K] [options]")
    t.epilog_fn = _train_epilog  # built when the help is shown
    t.add_argument("--algo", metavar="METHOD", help="the method (required; listed below)")
    t.add_argument("--out", metavar="DIR", help="run directory (required; resumed if it holds a checkpoint)")
    t.add_argument("--episodes", type=int, default=200, metavar="N", help="training episodes (default 200)")
    t.add_argument("--seed", type=int, default=0, metavar="N", help="first seed (default 0)")
    t.add_argument("--seeds", type=int, default=1, metavar="K", help="agents (seeds) trained at once (default 1)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="scenario override: bs.power_dbm=35")
    t.add_argument("--hp", action="append", metavar="KEY=VALUE", help="hyperparameter override: actor_lr=1e-4")
    t.add_argument("--list-hp", action="store_true",
                   help="the hyperparameters at --algo's preset values, with their meaning; exit")
    t.add_argument("--list-methods", action="store_true", help="every method with one line; exit")
    t.add_argument("--knowledge", default="full", choices=["full", "los"],
                   help="convex/NSGA: the slot's full channel or its LoS part")
    t.add_argument("--device", default="cpu", metavar="DEV", help="torch device: cpu (default), cuda")
    t.add_argument("--dtype", default="float32", choices=["float32", "float64"], help="(default float32)")
    t.add_argument("--eval-every", type=int, default=10, metavar="N", help="episodes between evaluations (10)")
    t.add_argument("--eval-episodes", type=int, default=3, metavar="N", help="episodes per evaluation (3)")
    t.add_argument("--checkpoint-every", type=int, default=10, metavar="N",
                   help="episodes between checkpoints (10)")
    t.add_argument("--no-resume", action="store_true", help="start afresh even if --out holds a checkpoint")
    t.add_argument("--max-memory", default=None, metavar="SIZE",
                   help="refuse a run estimated to need more memory than SIZE (16GiB, 512MB; default 80%% of "
                        "this machine's)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(parser=t)
    t.set_defaults(func=_cmd_train)

    g = sub.add_parser("diagnose", help="a trained DRL run's critic, action gradients and saturation, measured",
                       description=_cmd_diagnose.__doc__)
    g.add_argument("run_dir", metavar="RUN_DIR", help="a run directory of `moisac train` (spec.json, checkpoint.pt)")
    g.add_argument("--episodes", type=int, default=3, help="held-out greedy episodes per agent (default 3)")
    g.add_argument("--beam-gap", type=int, default=0, metavar="N",
                   help="also score ao-hover's per-slot convex beam with LoS knowledge at every N-th slot of the "
                        "held-out episodes, at the agent's positions and at ao-hover's point: what the agent's beam "
                        "and its positions lose (about 1 s per sampled slot; default 0: off)")
    g.add_argument("--json", metavar="FILE", help="also write every number as JSON to FILE")
    g.add_argument("--device", default=None, help="torch device to load the run on (default: the run's own)")
    g.set_defaults(func=_cmd_diagnose)

    from .policy_cli import add_parsers as add_policy_parsers  # export and rollout
    from .runner.cli import add_parsers  # the study and reproduce verbs

    add_policy_parsers(sub)
    add_parsers(sub)
    _mark_leaves(p)
    return p


def _mark_leaves(p: argparse.ArgumentParser) -> None:
    """Every verb's parser records itself as ``args._leaf`` (what `_unrecognized` suggests flags from)."""
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in dict.fromkeys(a.choices.values()):
                sp.set_defaults(_leaf=sp)
                _mark_leaves(sp)


_FLAGS = {"eval_episodes": "--eval-episodes", "eval_every": "--eval-every", "checkpoint_every": "--checkpoint-every",
          "episodes": "--episodes", "seeds": "--seed", "device": "--device", "dtype": "--dtype"}


def _flag_message(e: ConfigError) -> str:
    """The error with a spec or job field name replaced by the flag that sets it (eval_episodes ->
    --eval-episodes); a scenario field (bs.power_dbm) or a flag name is kept."""
    if e.source is None and e.field in _FLAGS:
        return str(ConfigError(_FLAGS[e.field], e.value, e.expected))
    return str(e)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status. Bad input (ConfigError) and storage that cannot be written
    (moisac.atomic.StorageError, or any OSError naming a file: read-only, missing or full) print one line
    ``moisac: error: ...`` and return 2, without a traceback."""
    from .atomic import StorageError

    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:
            _unrecognized(parser, args, extra)
        return args.func(args)
    except BrokenPipeError:  # `moisac train --list-hp | head`: the reader left; nothing to report
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt as e:  # Ctrl-C: a training run saved its checkpoint (solvers.drl.interrupt)
        print(f"moisac: {e}" if str(e) else "moisac: interrupted; rerun the same command to resume",
              file=sys.stderr)
        return 130
    except ConfigError as e:
        print(f"moisac: error: {_flag_message(e)}", file=sys.stderr)
        return 2
    except StorageError as e:
        print(f"moisac: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.filename is None:
            raise
        print(f"moisac: error: {e.filename}: {e.strerror or type(e).__name__}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
