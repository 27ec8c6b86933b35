"""The `moisac study ...` and `moisac reproduce` verbs (registered by moisac.cli)."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from moisac.scenario import ConfigError

__all__ = ["add_parsers", "gradient_steps_note", "NoGradientStep"]

STUDY_HELP = """Run, inspect and plot a study file (studies/<name>.toml; FILE may also be a study name).

  moisac study list                          every study in studies/: its name, title and figure
  moisac study run FILE --profile quick      compute every run not done yet (resumable: kill it, run it again)
  moisac study run FILE --dry-run            check the file and list the runs and batched jobs, start nothing
  moisac study status FILE                   how many runs are done, per method
  moisac study plot FILE                     draw the figure into paper_figs/<name>.png and .pdf
  moisac study table FILE [--csv PATH]       mean and 95% CI over seeds per method and sweep point
  moisac study archive CACHE OUT             a cache's runs as two compact tables (what paper_figs/results holds)
  moisac study unpack ARCHIVE CACHE          an archive's runs into a cache that `study run` extends

Results are cached under results/<name>/runs/<hash>/ (--cache DIR to move them), keyed by a hash of each
run's resolved configuration and the solver code's version, so a run is never computed twice."""

REPRO_HELP = """Every study in studies/: check them all, run each (resumable), plot each into paper_figs/.
The cache of study <name> is DIR/<name> (--cache DIR, default results), the folder `moisac study run
<name>` uses by default."""


_FILE = "a study file (.toml), or the name of one in studies/ (fig6_power)"
_STALE = ("also use results of an older code version for runs not done under the current one (the solver "
          "or physics code changed since); they are marked stale")
_PARTIAL = ("go on when a method has fewer seeds than the study asks for (runs missing, broken or stale; else "
            "exit 2): use the runs there are, with a warning")


_MAXMEM = ("refuse a job (or --workers jobs side by side) estimated to need more memory than SIZE (16GiB, 512MB; "
           "default 80%% of this machine's)")


def _common(p: argparse.ArgumentParser, cache: bool = True) -> None:
    p.add_argument("--profile", default="quick",
                   help="profile of the study file: quick (default), paper, converge (studies/profiles.toml) or its own")
    p.add_argument("--max-runs", type=int, default=None, metavar="N",
                   help="refuse a study of more than N runs (default 100000), counted before any is made")
    if cache:
        p.add_argument("--cache", default=None, metavar="DIR",
                       help="cache folder of this study (default results/<study name>)")


class _Deprecated(argparse.Action):
    """A flag's old name, hidden from the help: it still works, with a one-line warning naming the new one."""

    def __init__(self, option_strings, dest, new: str = "", **kw):
        self.new = new
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"moisac: warning: {option_string} is deprecated, use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


@dataclass(frozen=True)
class NoGradientStep:
    """A training budget that ends before the first gradient step (`gradient_steps_note`)."""

    method: str
    episodes: int
    slots: int  # per episode
    learning_starts: int
    batch_size: int

    @property
    def total(self) -> int:
        return self.episodes * self.slots

    @property
    def first(self) -> int:
        """The 0-based slot of the first gradient step: learning has started and the replay holds a batch."""
        return max(self.learning_starts, self.batch_size - 1)

    @property
    def min_episodes(self) -> int:
        return self.first // self.slots + 1

    @property
    def binding(self) -> str:
        """The hyperparameter settings that would let this budget take gradient steps."""
        fix = [f"learning_starts=N with N < {self.total}"] if self.learning_starts >= self.total else []
        fix += [f"batch_size=N with N <= {self.total}"] if self.batch_size > self.total else []
        return " and --hp ".join(fix)

    def __str__(self) -> str:
        bound = (f"not more than hp.learning_starts = {self.learning_starts}" if self.learning_starts >= self.batch_size - 1
                 else f"fewer than hp.batch_size = {self.batch_size}")
        return (f"{self.method}: {self.episodes} episodes x {self.slots} slots = {self.total} slots, {bound}: "
                "no gradient step will be taken (the agents stay untrained)")


def gradient_steps_note(job) -> NoGradientStep | None:
    """A note if the DRL job (a `solvers.api.Job`) ends before its first gradient step, else None.

    The training loop acts at random for hp.learning_starts slots and steps once the replay holds a
    batch (solvers.drl.train), so it trains nothing unless episodes x slots > max(learning_starts,
    batch_size - 1). `moisac train` warns (and runs as asked: a test or a smoke profile may want
    exactly that), `study run` warns once per study, `study run --dry-run` marks the jobs."""
    from solvers import api

    m = api.method(job.method)
    if not (m.learns and m.trains and m.options is not None):
        return None
    hp = m.options.resolve({**m.settings, **dict(job.hp or {})})
    if "learning_starts" not in hp or "batch_size" not in hp:
        return None
    slots = job.scenarios[0].horizon.slots
    note = NoGradientStep(job.method, int(job.episodes), int(slots), int(hp["learning_starts"]), int(hp["batch_size"]))
    return note if note.total <= note.first else None


def _exec(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=1, help="parallel jobs (processes or Ray tasks; default 1)")
    p.add_argument("--backend", default="local", choices=["local", "ray"],
                   help="local process pool (default) or a Ray cluster (pip install 'moisac[ray]')")
    p.add_argument("--address", default=None, help="Ray: cluster address for ray.init (default: a local instance)")
    p.add_argument("--device", default="cpu", help="torch device of the DRL jobs (cpu or cuda)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_parsers(sub) -> None:
    s = sub.add_parser("study", help="run, inspect or plot one study file (one paper figure)",
                       description=STUDY_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    ss = s.add_subparsers(dest="study_verb", required=True, metavar="ACTION")
    ls = ss.add_parser("list", help="every study in studies/: its name, title and figure",
                       description="Every study file in the studies folder: its name (what FILE may be), title, "
                                   "plot kind and figure file.")
    ls.add_argument("--studies", default=None, metavar="DIR", help="folder of study files (default studies/)")
    ls.add_argument("--out", default="paper_figs", help="figure folder (default paper_figs)")
    ls.set_defaults(func=_cmd_list)
    r = ss.add_parser("run", help="compute the runs of a study that are not done yet",
                      description="Validate FILE, expand it into runs, group them into batched jobs and compute "
                                  "those not in the cache. Safe to kill and rerun: nothing done is recomputed.")
    r.add_argument("file", metavar="FILE", help=_FILE)
    _common(r)
    _exec(r)
    r.add_argument("--dry-run", action="store_true", help="validate and list the runs and jobs; start nothing")
    r.add_argument("--max-memory", default=None, metavar="SIZE", help=_MAXMEM)
    r.add_argument("--methods", default=None, metavar="NAME[,NAME]",
                   help="compute only these of the profile's methods (comma-separated); the run keys do not "
                        "change, so a later run of the whole profile reuses what this one computed")
    r.add_argument("--jobs", default=None, metavar="KEY[,KEY]",
                   help="compute only these batched jobs (comma-separated job keys, as `--dry-run` lists them "
                        "with the same --workers, --methods and --max-agents): a long study in pieces that each fit a session "
                        "or a machine; the run keys do not change (the keys of a method that does not learn are re-cut over "
                        "its pending runs, so take them from a fresh --dry-run)")
    r.add_argument("--max-agents", type=int, default=None, metavar="N",
                   help="at most N agents per batched DRL job, overriding the profile's run.max_agents (which is "
                        "not part of a run's key, so the runs and their keys do not change, only how they are cut "
                        "into jobs): smaller jobs to fit a session; --jobs takes the keys --dry-run lists with the "
                        "same --max-agents")
    r.set_defaults(func=_cmd_run)
    st = ss.add_parser("status", help="done and pending runs of a study", description="Done / pending runs per method.")
    st.add_argument("file", metavar="FILE", help=_FILE)
    _common(st)
    st.set_defaults(func=_cmd_status)
    pl = ss.add_parser("plot", help="draw the study's figure (PNG and PDF)",
                       description="Draw the figure of FILE from its done runs into --out (PNG and PDF).")
    pl.add_argument("file", metavar="FILE", help=_FILE)
    _common(pl)
    pl.add_argument("--out", default="paper_figs", help="figure folder (default paper_figs)")
    pl.add_argument("--stale", action="store_true", help=_STALE)
    pl.add_argument("--allow-partial", action="store_true", help=_PARTIAL)
    pl.set_defaults(func=_cmd_plot)
    tb = ss.add_parser("table", help="mean and 95%% CI over seeds, optionally as CSV",  # help: %-formatted
                       description="Print the mean and Student-t 95% CI over seeds per method and sweep point.")
    tb.add_argument("file", metavar="FILE", help=_FILE)
    _common(tb)
    tb.add_argument("--csv", default=None, metavar="PATH", help="also write the table as CSV")
    tb.add_argument("--runs", action="store_true", help="one row per run instead of the summary")
    tb.add_argument("--eval-curve", action="store_true",
                    help="the learning curve instead of the final evaluation: the greedy evaluations during training "
                         "(every run.eval_every episodes), mean and 95%% CI over seeds per method, sweep point and "
                         "episode, with the training slots (episode x T) beside them")
    tb.add_argument("--stale", action="store_true", help=_STALE)
    tb.add_argument("--allow-partial", action="store_true", help=_PARTIAL)
    tb.set_defaults(func=_cmd_table)
    ar = ss.add_parser("archive", help="write a study cache's runs as two compact tables (the committed form)",
                       description="Write every done run of the study cache CACHE into folder OUT as runs.csv "
                                   "(one row per run) and series.csv.gz (the curves), which pandas reads and "
                                   "`study table` / `study plot` / `study status` read with --cache OUT "
                                   "(moisac.runner.archive). Lossless except the training curves, kept to 7 "
                                   "significant digits.")
    ar.add_argument("cache", metavar="CACHE", help="a study cache folder (it holds runs/)")
    ar.add_argument("out", metavar="OUT", help="the archive folder to write")
    ar.set_defaults(func=_cmd_archive)
    up = ss.add_parser("unpack", help="copy an archive's runs into a study cache, so `study run` extends it",
                       description="Write the runs of archive ARCHIVE into the study cache CACHE (runs there "
                                   "already are kept); `moisac study run FILE --cache CACHE` then computes only "
                                   "what the archive lacks.")
    up.add_argument("archive", metavar="ARCHIVE", help="an archive folder (it holds runs.csv)")
    up.add_argument("cache", metavar="CACHE", help="the study cache folder to write into")
    up.set_defaults(func=_cmd_unpack)

    rp = sub.add_parser("reproduce", help="run and plot every study in studies/ (the paper's figures)",
                        description=REPRO_HELP)
    _common(rp, cache=False)
    _exec(rp)
    rp.add_argument("--studies", default=None, metavar="DIR", help="folder of study files (default studies/)")
    rp.add_argument("--only", action="append", metavar="NAME", help="only these studies (repeatable)")
    rp.add_argument("--cache", default="results", metavar="DIR",
                    help="cache root: study <name> in DIR/<name> (default results)")
    rp.add_argument("--results", dest="cache", action=_Deprecated, new="--cache", metavar="DIR",
                    help=argparse.SUPPRESS)  # the old name of --cache
    rp.add_argument("--out", default="paper_figs", help="figure folder (default paper_figs)")
    rp.add_argument("--dry-run", action="store_true", help="validate every study and count the runs; start nothing")
    rp.add_argument("--max-memory", default=None, metavar="SIZE", help=_MAXMEM)
    rp.set_defaults(func=_cmd_reproduce)


def _spec(args):
    from .schema import load_study

    return load_study(_study_file(args.file)).spec(args.profile, max_runs=_max_runs(args))


def _max_runs(args) -> int | None:
    n = getattr(args, "max_runs", None)
    if n is not None and n < 1:
        raise ConfigError("--max-runs", n, "an integer >= 1")
    return n


def _max_memory(args) -> int | None:
    from moisac.budget import parse_size

    v = getattr(args, "max_memory", None)
    return parse_size(v) if v is not None else None


def preflight(spec, plans, workers: int, max_memory: int | None = None) -> float:
    """The pre-flight budget of a study (`moisac.budget`), before anything is written: every job's memory
    estimated from its inputs (`solvers.api.memory_estimate`) and the `workers` largest together against
    --max-memory or this machine's memory. A job over the limit is refused naming the study key that
    drives it (``hp.hidden``, ``scenario.bs.antennas``, ``seeds``, ``run.episodes``); jobs that each fit
    but not side by side name --workers. Returns the planned peak in bytes."""
    from moisac import budget
    from solvers import api

    src = f"{spec.path} [profile {spec.profile}]"
    sweep = spec.sweep_keys
    hp_keys = set(spec.hp) | {k[3:] for k in sweep if k.startswith("hp.")}
    totals = []
    for jp in plans:
        job = jp.job()
        sc = job.scenarios[0]
        est = api.memory_estimate(
            job.method, sc, job.K, max(int(job.episodes), 1), dict(job.hp or {}),
            names={"K": "seeds", "episodes": "run.episodes"}, set_hp=sorted(hp_keys),
            set_scenario={**{f"scenario.{k}": v for k, v in spec.scenario.items()},
                          **{k: v for k, v in jp.runs[0].point if k.startswith("scenario.")}}, eval_episodes=job.eval_episodes, dtype=job.dtype,
            what=f"job {jp.key} ({jp.method}, {job.K} agent(s); run.max_agents caps that)")
        try:
            totals.append(budget.check(est, max_memory))
        except ConfigError as e:
            raise e.with_source(src) from None
    peak = sum(sorted(totals, reverse=True)[:workers])
    limit = budget.memory_limit(max_memory)[0]
    if limit is not None and peak > limit and workers > 1:
        raise ConfigError("--workers", workers, f"as many jobs side by side as fit in memory: the {workers} largest "
                                                f"of {spec.name} need about {budget.format_bytes(peak)} together, "
                                                f"more than {budget.format_bytes(limit)}", source=src)
    return peak


_LIST = "all of them: moisac study list"


def _study_file(name: str) -> str:
    """FILE of a study verb: a path as given, or a study name looked up in ./studies and the repository's
    studies/ without regard to case (Fig6_Power); an unknown name is refused with the closest one."""
    from moisac.names import pick_name

    from .schema import find_study, studies_dir, study_files

    try:
        return str(find_study(name))
    except ConfigError:
        p = Path(name)
        if p.suffix == ".toml" or p.exists() or len(p.parts) != 1:
            raise
    names = list(dict.fromkeys(f.stem for d in (Path("studies"), studies_dir()) if d.is_dir()
                               for f in study_files(d)))
    return str(find_study(pick_name("FILE", name, names, "study", _LIST)))


def _cmd_list(args) -> int:
    """Every study file of the folder, read as TOML only (a broken file is listed, not fatal)."""
    import tomllib

    from .schema import studies_dir, study_files

    folder = Path(args.studies) if args.studies else (Path("studies") if Path("studies").is_dir() else studies_dir())
    files = study_files(folder)
    if not files:
        raise ConfigError("--studies", str(folder), "a folder holding study files (*.toml)")
    rows = []
    for f in files:
        try:
            raw = tomllib.loads(f.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            rows.append((f.stem, "?", f"(unreadable: {type(e).__name__})", ""))
            continue
        name = str(raw.get("name", f.stem))
        title = str(raw.get("title", raw.get("description", ""))).splitlines()[0] if raw.get(
            "title", raw.get("description")) else ""
        kind = str(raw.get("plot", {}).get("kind", "?")) if isinstance(raw.get("plot"), dict) else "?"
        fig = Path(args.out) / f"{name}.png"
        rows.append((name, kind, title, f"{fig}" + ("" if fig.is_file() else " (not drawn yet)")))
    w = max(len(r[0]) for r in rows)
    k = max(len(r[1]) for r in rows)
    print(f"{len(rows)} studies in {folder} (`moisac study run NAME --profile quick|paper`):")
    for name, kind, title, fig in rows:
        print(f"  {name:<{w}}  {kind:<{k}}  {title}")
        if fig:
            print(f"  {'':<{w}}  {'':<{k}}  -> {fig}")
    return 0


def _check_exec(args) -> None:
    if args.workers < 1:
        raise ConfigError("--workers", args.workers, "an integer >= 1")
    if args.device != "cpu":
        from solvers import api

        api.check_device(args.device, "--device")
    if args.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("--backend", "ray", "an installed Ray (pip install 'moisac[ray]')") from None


def _describe(spec, cache_root=None, workers: int = 1) -> tuple[object, list]:
    from .expand import group
    from .study import plan_study

    p = plan_study(spec, cache_root)
    return p, group(p.pending, spec.run["max_agents"], workers)


def _only_methods(spec, methods: str | None):
    """The spec restricted to the comma-separated ``methods`` (`study run --methods`)."""
    if methods is None:
        return spec
    import dataclasses

    from moisac.names import pick_name

    names = tuple(dict.fromkeys(m.strip() for m in methods.split(",") if m.strip()))
    if not names:
        raise ConfigError("--methods", methods,
                          f"methods of {spec.path} [{spec.profile}]: {', '.join(spec.methods)}")
    names = tuple(pick_name("--methods", m, list(spec.methods), "method",
                            f"the methods of study {spec.name} [{spec.profile}]") for m in names)
    return dataclasses.replace(spec, methods=tuple(m for m in spec.methods if m in names))


def _max_agents(spec, n: int | None):
    """The spec with run.max_agents set to ``n`` (`study run --max-agents`); the run keys do not change."""
    if n is None:
        return spec
    if n < 1:
        raise ConfigError("--max-agents", n, "an integer >= 1")
    import dataclasses

    return dataclasses.replace(spec, run={**spec.run, "max_agents": n})


def _only_jobs(spec, args) -> frozenset[str] | None:
    """The job keys of `study run --jobs`, each checked against the pending jobs of `spec`."""
    if args.jobs is None:
        return None
    keys = frozenset(k.strip() for k in args.jobs.split(",") if k.strip())
    pending = [jp.key for jp in _describe(spec, args.cache, args.workers)[1]]
    unknown = sorted(keys - set(pending))
    if not keys or unknown:
        listed = ", ".join(pending) if pending else "none: every run is done"
        # how the jobs were cut, naming only what the user set (a flag given, a profile's run.max_agents)
        cut = [f"--methods {args.methods}"] if args.methods is not None else []
        cut += [f"--workers {args.workers}"] if args.workers != 1 else []
        if args.max_agents is not None:
            cut.append(f"--max-agents {args.max_agents}")
        elif spec.run["max_agents"]:
            cut.append(f"the profile's run.max_agents = {spec.run['max_agents']}")
        cut_by = f" with {' and '.join(cut)}" if cut else ""
        raise ConfigError("--jobs", args.jobs,
                          f"keys of the jobs still to compute in {spec.path} [{spec.profile}]{cut_by} "
                          f"(`study run --dry-run` with the same flags lists them): {listed}")
    return keys


def _cmd_run(args) -> int:
    _check_exec(args)
    spec = _max_agents(_only_methods(_spec(args), args.methods), args.max_agents)
    peak = preflight(spec, _describe(spec, args.cache, args.workers)[1], args.workers, _max_memory(args))
    jobs = _only_jobs(spec, args)
    if args.dry_run:
        from moisac.budget import format_bytes

        p, plans = _describe(spec, args.cache, args.workers)
        if jobs is not None:
            plans = [jp for jp in plans if jp.key in jobs]
        print(f"{spec.name} [{spec.profile}]: {len(p.runs)} runs ({len(p.unique)} distinct), {len(p.done)} done, "
              f"{len(p.pending)} to compute in {len(plans)} batched job(s); cache {p.cache.root}; memory planned "
              f"about {format_bytes(peak)} with --workers {args.workers}; {_agent_slots(plans):,} training agent-slots")
        from solvers import api

        for jp in plans:
            extra = ""
            m = api.method(jp.method)
            if m.answers_all_weights:  # one agent / search serves every weight
                units = len(api.units(jp.job())[0])
                extra = f"  ({units} {'trained agent' if m.trains else 'search'}{'s' * (units > 1)} "\
                        "for every weight)"
            if gradient_steps_note(jp.job()):
                extra += "  (no gradient step: episodes x T <= learning_starts)"
            print(f"  job {jp.key}  {jp.method:<16} K={len(jp.runs):<3} episodes={jp.runs[0].episodes:<5} "
                  f"T={jp.runs[0].scenario.horizon.slots}{extra}")
            for r in jp.runs:
                pt = ", ".join(f"{k}={v}" for k, v in r.point)
                print(f"      run {r.key}  seed={r.seed}" + (f"  {pt}" if pt else ""))
        return 0
    return _run_one(spec, args.cache, args, jobs)


def _agent_slots(plans) -> int:
    """The training slots of the jobs, summed over their agents (K x episodes x T; 0 for a baseline)."""
    return sum(len(jp.runs) * int(jp.runs[0].episodes or 0) * jp.runs[0].scenario.horizon.slots for jp in plans)


def _warn_no_learning(spec, cache, workers: int) -> None:
    """One line if some pending DRL jobs of the study end before their first gradient step."""
    plans = _describe(spec, cache, workers)[1]
    notes = [n for n in (gradient_steps_note(jp.job()) for jp in plans) if n]
    if notes:
        print(f"moisac: warning: {spec.name} [{spec.profile}]: {len(notes)} of {len(plans)} job(s) to run do no "
              f"gradient step ({notes[0]})", file=sys.stderr)


def _run_one(spec, cache, args, jobs=None) -> int:
    import time

    from .study import run_study

    _warn_no_learning(spec, cache, args.workers)
    t0 = time.time()
    s = run_study(spec, cache, workers=args.workers, backend=args.backend, address=args.address,
                  device=args.device, progress=not args.quiet, jobs=jobs)
    other = f", {s.elsewhere} computed by another runner" if s.elsewhere else ""
    print(f"{spec.name} [{spec.profile}]: {s.total} runs: {s.cached} cached, {s.recovered} recovered, "
          f"{s.computed} computed in {s.jobs} job(s){other}, {len(s.failed)} job(s) failed "
          f"({time.time() - t0:.0f} s)")
    for key, err in s.failed:
        print(f"  job {key} failed: {err}", file=sys.stderr)
    return 1 if s.failed else 0


def _cmd_status(args) -> int:
    from .study import plan_study, stale_index

    spec = _spec(args)
    p = plan_study(spec, args.cache)
    done, total = Counter(r.method for r in p.done), Counter(r.method for r in p.unique)
    # runs not done under the current code whose config an older code version computed (a committed cache
    # after a code change): `study table/plot --stale` use them; `study run` and `reproduce` remake them
    idx = stale_index(p.cache) if p.pending else {}
    stale = Counter(r.method for r in p.pending if r.base_key in idx)
    print(f"{spec.name} [{spec.profile}]: {len(p.done)}/{len(p.unique)} distinct runs done; cache {p.cache.root}")
    for m in spec.methods:
        print(f"  {m:<16} {done[m]:>4}/{total[m]:<4}" + (f" {stale[m]:>4} stale" if stale[m] else ""))
    if stale:
        root = p.cache.root
        if getattr(p.cache, "read_only", False):  # an archive: remade in a cache seeded from it
            repro = (f"`moisac study unpack {root} results/{spec.name}` and then `moisac study run {args.file} "
                     f"--profile {spec.profile}`")
        else:
            repro = (f"`moisac reproduce --profile {spec.profile}"
                 + ("" if root.parent == Path("results") else f" --cache {root.parent}") + f" --only {spec.name}`"
                     if root.name == spec.name else
                     f"`moisac study run {args.file} --profile {spec.profile} --cache {root}`")
        print(f"  {sum(stale.values())} run(s) stale: done by an older version of the code; {repro} remakes them "
              "(`study table --stale` and `study plot --stale` use them meanwhile)")
    for b in p.cache.broken.values():
        print(f"moisac: warning: {b.path} {b.why}: a done run that is not intact (`moisac study run` computes it "
              "again)", file=sys.stderr)
    started = p.cache.started_jobs()
    if started:
        ck = sum((d / "checkpoint.pt").is_file() for d in started)
        how = ("they resume from their checkpoints" if ck == len(started) else
               "none has a checkpoint: they start over" if ck == 0 else
               f"{ck} resume from their checkpoints, the others start over")
        print(f"  {len(started)} job(s) started and not finished ({how})")
    return 0


def _refuse_partial(args, spec, p, have: set[str]) -> bool:
    """True, after one line ``moisac: error: ...``, if a method of the study has fewer seeds at some sweep
    point than the study asks for among the run keys `have` (those with a result to show) and
    --allow-partial is not given (`study table`, `study plot`)."""
    if args.allow_partial:
        return False
    seeds: dict[str, dict[tuple, set[int]]] = {}
    for r in p.runs:
        got = seeds.setdefault(r.method, {}).setdefault(r.point, set())
        if r.key in have:
            got.add(r.seed)
    n = len(spec.seeds)
    short = []  # (method, its sweep point with the fewest seeds, how many)
    for m, pts in seeds.items():
        pt, got = min(pts.items(), key=lambda i: len(i[1]))
        if len(got) < n:
            short.append((m, pt, len(got)))
    if not short:
        return False
    m, pt, k = short[0]
    at = f" at {', '.join(f'{a}={v}' for a, v in pt)}" if pt else ""
    more = f" (and {len(short) - 1} more method(s))" if len(short) > 1 else ""
    missing = [r for r in p.unique if r.key not in have]
    broken = sum(r.key in p.cache.broken for r in missing)
    why = f"{len(missing)} of {len(p.unique)} runs missing" + (f", {broken} of them broken" if broken else "")
    if not args.stale:
        from .study import stale_index

        idx = stale_index(p.cache)
        old = sum(r.base_key in idx for r in missing)
        why += f", {old} of them computed by an older code version (--stale uses them)" if old else ""
    print(f"moisac: error: {spec.path} [profile {spec.profile}]: method {m} has {k} of the study's {n} seeds{at}"
          f"{more} ({why}): run `moisac study run {args.file} --profile {spec.profile}"
          f"{f' --cache {args.cache}' if args.cache else ''}`, or pass --allow-partial to use the runs there are",
          file=sys.stderr)
    return True


def _cmd_plot(args) -> int:
    from .plots import plot_study
    from .study import plan_study, stale_index

    spec = _spec(args)
    p = plan_study(spec, args.cache)
    idx = stale_index(p.cache) if p.pending else {}
    old = sum(r.base_key in idx for r in p.pending)
    usable = len(p.done) + (old if args.stale else 0)
    hint = (f"; {old} of the others were computed by an older version of the code (--stale uses them)"
            if old and not args.stale else "")
    if not usable:
        print(f"moisac: {spec.name} [{spec.profile}]: no run is done yet{hint}; run `moisac study run {args.file}`",
              file=sys.stderr)
        return 1
    if _refuse_partial(args, spec, p, {r.key for r in p.done} | {r.key for r in p.pending if args.stale and
                                                                   r.base_key in idx}):
        return 2
    if usable < len(p.unique) or hint:
        print(f"moisac: warning: {len(p.unique) - len(p.done)} of {len(p.unique)} runs not done under the current "
              f"code{hint or (f', {old} taken from an older version' if old else '')}; plotting what there is",
              file=sys.stderr)
    for path in plot_study(spec, args.cache, args.out, stale=args.stale):
        print(path)
    return 0


def _cmd_archive(args) -> int:
    from .archive import write_archive

    out, n = write_archive(args.cache, args.out)
    print(f"{out}: {n} runs ({out / 'runs.csv'}, {out / 'series.csv.gz'})")
    return 0


def _cmd_unpack(args) -> int:
    from .archive import unpack

    n = unpack(args.archive, args.cache)
    print(f"{args.cache}: {n} runs written from {args.archive}")
    return 0


def _cmd_table(args) -> int:
    import pandas as pd

    from .results import NoResults, load, summarize

    from .study import plan_study

    spec = _spec(args)
    if args.csv:  # a --csv that cannot be written is refused before the table is printed
        from moisac.atomic import check_writable

        check_writable(args.csv)
    p = plan_study(spec, args.cache)
    if args.eval_curve and not spec.run.get("eval_every"):
        raise ConfigError("run.eval_every", spec.run.get("eval_every"), "an integer > 0 for --eval-curve (this "
                          "profile evaluates only after training)", source=f"{args.file} [profile {spec.profile}]")
    try:
        df = load(spec, cache=args.cache, stale=args.stale)
    except NoResults:  # an empty cache: said below as "n of n runs missing", with the command that fills it
        df = pd.DataFrame()
    n, have = len(p.unique), len(set(df["key"])) if len(df) else 0
    if have and _refuse_partial(args, spec, p, set(df["key"])):
        return 2
    for b in p.cache.broken.values():
        print(f"moisac: warning: {b.path} {b.why}: a done run that is not intact; left out", file=sys.stderr)
    if have < n:
        print(f"moisac: {n - have} of {n} runs missing: run `moisac study run {args.file} --profile {spec.profile}"
              f"{f' --cache {args.cache}' if args.cache else ''}`", file=sys.stderr)
    if not have:
        return 1  # nothing to tabulate (as `study plot`): no empty table, no header-only CSV
    if args.eval_curve:
        from .results import eval_table

        table = eval_table(spec, cache=args.cache, stale=args.stale, runs=args.runs)
    else:
        table = df if args.runs else summarize(df, metrics=spec.metrics)
    with pd.option_context("display.width", 200, "display.max_columns", 50, "display.max_rows", 500):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        if spec.plot["kind"] == "pareto" and not args.runs and not args.eval_curve:
            from .results import pareto_table

            print("\nPareto analysis (solvers.pareto: shared normalisation, reference point 1.1 of the nadir; "
                  "HV and EU per seed, mean and 95% CI; wall_s: the jobs' whole wall-clock seconds, "
                  "resumed attempts included):")
            print(pareto_table(spec, cache=args.cache, stale=args.stale).to_string(
                index=False, float_format=lambda v: f"{v:.4g}"))
    if args.csv:
        from moisac.atomic import atomic_write_text

        atomic_write_text(args.csv, table.to_csv(index=False))
        print(args.csv)
    return 0


def _cmd_reproduce(args) -> int:
    from tqdm.auto import tqdm

    from .plots import plot_study
    from .schema import load_study, studies_dir, study_files

    _check_exec(args)
    folder = Path(args.studies) if args.studies else (Path("studies") if Path("studies").is_dir() else studies_dir())
    files = study_files(folder)
    if args.only:  # names without regard to case; an unknown one refused with the closest name
        from moisac.names import pick_name

        only = {pick_name("--only", n, [f.stem for f in files], "study", _LIST) for n in args.only}
        files = [f for f in files if f.stem in only]
    if not files:
        raise ConfigError("--studies", str(folder), "a folder holding study files (*.toml)")
    specs = [load_study(f).spec(args.profile, max_runs=_max_runs(args)) for f in files]  # all checked first
    for spec in specs:  # and every study's budget, before anything runs
        preflight(spec, _describe(spec, Path(args.cache) / spec.name, args.workers)[1], args.workers,
                  _max_memory(args))
    if args.dry_run:
        for spec in specs:
            p, plans = _describe(spec, Path(args.cache) / spec.name, args.workers)
            print(f"{spec.name:<22} {len(p.unique):>4} runs, {len(p.done):>4} done, {len(plans):>3} job(s) to run")
        return 0
    rc = 0
    outer = tqdm(specs, desc="studies", unit="study", disable=args.quiet, file=sys.stderr, position=0)
    for spec in outer:
        outer.set_postfix_str(spec.name)
        one = _run_one(spec, Path(args.cache) / spec.name, args)
        rc = max(rc, one)
        if one:  # a job failed: no partial figure (as `study plot` without --allow-partial)
            print(f"moisac: {spec.name} [{spec.profile}]: not drawn, a job failed; rerun `moisac reproduce` to "
                  f"compute what is missing", file=sys.stderr)
            continue
        try:
            for path in plot_study(spec, Path(args.cache) / spec.name, args.out):
                print(path)
        except RuntimeError as e:
            print(f"moisac: {e}", file=sys.stderr)
            rc = 1
    return rc
