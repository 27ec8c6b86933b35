"""The Python API for notebooks: an environment, a training run and a study's results in three calls.

    import moisac
    env = moisac.make_env({"bs.antennas": 8})               # a Gymnasium env (moisac/IRSISAC-v0)
    res = moisac.train("ddpg", episodes=20, seeds=2)         # a TrainResult: .curves, .eval DataFrames
    df = moisac.load_results("fig3_methods", "quick")        # one row per run of a study that was run

`moisac` forwards these names here on first use, so ``import moisac`` stays light (no torch, no pandas).
`train` runs any registered method (`solvers.api.REGISTRY`: DRL presets train, the baselines evaluate)
through `solvers.api.run`, exactly as ``moisac train`` does; `load_results` reads a study's cache
(`moisac.runner.results.load`) and refuses a folder that holds no run of it. docs/api.md has the example
that tests/test_notebook_api.py runs.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import gymnasium as gym
import pandas as pd

from .scenario import ConfigError, Scenario

__all__ = ["make_env", "train", "TrainResult", "load_results", "NoResults"]


def _scenario(scenario: Scenario | Mapping[str, Any] | None, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A Scenario from a Scenario, a dict of dotted overrides (``{"bs.antennas": 8}``) or None (Table I)."""
    if scenario is None or isinstance(scenario, Mapping):
        base = Scenario().with_overrides(dict(scenario or {}))
    elif isinstance(scenario, Scenario):
        base = scenario
    else:
        raise ConfigError("scenario", scenario, "a Scenario, a dict of dotted overrides or None")
    return base.with_overrides(dict(overrides)) if overrides else base


def make_env(scenario: Scenario | Mapping[str, Any] | None = None, *, vector_reward: bool = False,
             num_envs: int | None = None, **kwargs: Any):
    """An environment of `scenario` (a `Scenario`, a dict of dotted overrides, or None for Table I):
    ``gymnasium.make("moisac/IRSISAC-v0")`` (scalar reward), ``"moisac/IRSISAC-MO-v0"`` with
    `vector_reward`, or with `num_envs` a `moisac.vec.BatchedIRSISACEnv` of that many copies (one call
    steps them all). Other keywords go to `gymnasium.make`."""
    sc = _scenario(scenario)
    if num_envs is not None:
        from .vec import BatchedIRSISACEnv

        return BatchedIRSISACEnv(sc, num_envs, vector_reward=vector_reward, **kwargs)
    return gym.make("moisac/IRSISAC-MO-v0" if vector_reward else "moisac/IRSISAC-v0", scenario=sc, **kwargs)


@dataclass(frozen=True)
class TrainResult:
    """What `train` returns: the run's tables as DataFrames, and where its files are.

    ``eval``: one row per run (agent, seed) with the final evaluation metrics (`solvers.api.EVAL_FIELDS`:
    return, rate, gain_db, energy, penalties and the per-slot bounds rate_bound, gain_bound_db);
    ``curves``: the training curve, one row per (agent, training episode) (`solvers.api.EPISODE_FIELDS`),
    empty for a method that does not train; ``eval_curve``: the evaluations during training (every
    `eval_every` episodes); ``trajectories``: per run the UAV path (T + 1, 3) of evaluation episode 0
    when asked for; ``out``: the run folder (DRL: spec.json, episodes.csv, eval.csv, checkpoint.pt)."""

    method: str
    out: Path
    eval: pd.DataFrame
    curves: pd.DataFrame
    eval_curve: pd.DataFrame
    trajectories: list | None = None
    fronts: list | None = None
    result: Any = field(default=None, repr=False)  # the validated `solvers.api.Result`


def train(method: str = "gdmddpg", *, episodes: int = 10, seeds: int | Sequence[int] = 1,
          scenario: Scenario | Mapping[str, Any] | None = None, hp: Mapping[str, Any] | None = None,
          eval_episodes: int = 3, eval_every: int = 0, knowledge: str = "los", out: str | Path | None = None,
          device: str = "cpu", trajectory: bool = False, progress: bool = False) -> TrainResult:
    """Train (a DRL preset) or evaluate (a baseline) `method` on `scenario`, one agent per seed (`seeds`:
    a count, seeds 0..n-1, or the seeds themselves), in one batched job; as ``moisac train``.

    `hp`: the method's options over its preset (DRL: `HParams` fields; NSGA: `ReferenceConfig` fields),
    each checked (ConfigError naming ``hp.<field>``). `knowledge`: the channel knowledge of a convex
    baseline or an NSGA search ("full" or "los"; a method that fixes its own keeps it). `out`: the run
    folder (a new temporary folder if None); a folder of an earlier run of the same job resumes it."""
    from solvers import api

    m = api.method(method)
    seed_list = tuple(range(seeds)) if isinstance(seeds, int) and not isinstance(seeds, bool) else tuple(seeds)
    if not seed_list:
        raise ConfigError("seeds", seeds, "at least one seed")
    sc = _scenario(scenario, m.scenario)  # the method's own overrides (comm-only's zeta) over the caller's
    know = api.channel_knowledge(method, knowledge)
    if m.options is not None:
        opts = m.options.for_run(m.settings, m.options.check(dict(hp or {})), {}, {"knowledge": know})
    elif hp:
        raise ConfigError("hp", dict(hp), f"no options: {method} has none")
    else:
        opts = {}
    kw: dict[str, Any] = {"episodes": episodes, "eval_every": eval_every} if m.trains else {}
    job = api.Job(method, (sc,) * len(seed_list), seed_list, hp=opts, eval_episodes=eval_episodes, knowledge=know,
                  device=api.check_device(device), trajectory=trajectory and m.trajectory, **kw)
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"moisac-{method}-"))
    folder.mkdir(parents=True, exist_ok=True)
    res = api.run(job, folder, progress=progress)

    def frame(rows: list[dict], cols: Sequence[str]) -> pd.DataFrame:
        df = pd.DataFrame(rows, columns=list(dict.fromkeys([*cols, *(k for r in rows for k in r)])))
        df.insert(0, "method", method)
        return df

    return TrainResult(method, folder, frame(res.eval, api.EVAL_FIELDS), frame(res.episodes, api.EPISODE_FIELDS),
                       frame(res.eval_curve, api.EVAL_FIELDS), res.trajectories, res.fronts, res)


def load_results(study: str | Path, profile: str = "quick", cache: str | Path | None = None, *,
                 stale: bool = False) -> pd.DataFrame:
    """One row per run of a study that was run (`moisac.runner.results.load`): method, family, the sweep
    values, seed, key, stale, done, episodes and the final metrics. `study`: a name in studies/ or a
    path; `cache`: the folder that holds its runs (default ``results/<study>`` under the working
    directory). A folder that holds no run is refused (`NoResults`, naming it) rather than read as an
    empty table; `stale` takes results of an older version of the code for the same configs."""
    from .runner import results

    spec = results.resolve_spec(study, profile)
    results.require_results(spec, cache)
    return results.load(spec, cache=cache, stale=stale)


def __getattr__(name: str) -> Any:
    if name == "NoResults":
        from .runner.results import NoResults

        return NoResults
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
