"""A run directory's files and the run state a checkpoint saves and restores.

    spec.json       the resolved job (`TrainSpec.to_dict`)
    episodes.csv    per episode and agent: return, mean rate, mean G (dB), mean energy, penalties, losses
    eval.csv        the periodic evaluations (`solvers.drl.evaluation`), one row per agent each
    checkpoint.pt   the `RunState`: networks, optimiser states, replay buffer, every random state and the
                    rows so far, under the job's key; written atomically

One consistent state, whatever moment the process is killed at (docs/reliability.md). Every file is
written atomically (`moisac.atomic.atomic_write`); a save writes episodes.csv, then eval.csv, then checkpoint.pt, the commit point: a kill before it leaves the
previous checkpoint, which the next run resumes from. The CSVs are always rewritten from the run state
when a run starts (from the checkpoint's rows on a resume, header-only on a fresh start), so whatever a
kill left, the directory after any later run is what an uninterrupted run leaves. The rows to read back
(the eval curve of a study) are the checkpoint's, which `train` returns; after `train` returns, eval.csv
and episodes.csv hold exactly them. The kill points of a save are listed at `moisac.atomic.fault_point`.

checkpoint.pt is a dict of tensors, lists and strings (``torch.load(weights_only=True)``):
"key", "episode" (finished), "steps" (slots so far), "episodes" and "eval" (the CSV rows),
"sample_gens" and "warm_gens" (torch generator states), "env_rngs" (each copy's numpy bit-generator
state as JSON), "elapsed_s" (the training wall-clock seconds so far, over every process that resumed the
run: `RunState.elapsed`) and, for an agent that learns, "agent" and "buffer" (their state dicts).
"elapsed_s" is bookkeeping: it enters neither the key nor any number of the run, and a checkpoint
written before it was recorded loads with 0 for it (the total then leaves out the time before it).
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from moisac.atomic import StorageError, atomic_write, clean_orphans, fault_point
from solvers.conventions import EPISODE_FIELDS, EVAL_FIELDS

from .agent import Agent, RandomAgent, make_agent
from .common import load_error
from .replay import ReplayBuffer
from .spec import TrainSpec, make_env

__all__ = ["RunState", "RunDir", "CheckpointError", "read_run", "agent_for", "load_agent", "write_csv"]


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read or does not belong to this job."""


@dataclass
class RunState:
    """Everything of a training run that changes while it trains, beside the spec."""

    env: Any  # the batched environment (its numpy generators are saved)
    agent: Agent
    warmup: RandomAgent  # the actions before learning starts (its streams are saved as "warm_gens")
    buffer: ReplayBuffer | None  # None for an agent that does not learn
    sample_gens: list[torch.Generator]  # the replay sampling streams
    obs: Any = None  # the observations the next slot acts on
    episode: int = 0  # finished episodes
    steps: int = 0  # slots so far, over all episodes
    episodes: list[dict] = field(default_factory=list)  # the rows of episodes.csv
    eval: list[dict] = field(default_factory=list)  # the rows of eval.csv
    elapsed_before: float = 0.0  # training seconds of the processes before this one (the checkpoint's)
    started: float = field(default_factory=time.perf_counter)  # when this process began the run

    def elapsed(self) -> float:
        """Training wall-clock seconds so far: this process's since it began the run (`started`) plus
        those of the earlier processes that the restored checkpoint held."""
        return self.elapsed_before + time.perf_counter() - self.started


def write_csv(path: Path, fields, rows: list[dict]) -> None:
    """`rows` as a CSV with the columns `fields`, written atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields))
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, lambda f: f.write(buf.getvalue().encode()))


class RunDir:
    """The files of one training job's directory (module docstring)."""

    def __init__(self, out: str | Path, spec: TrainSpec):
        self.out, self.spec = Path(out), spec
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StorageError(self.out, e, "create the run directory") from None
        self.spec_path, self.ckpt_path = self.out / "spec.json", self.out / "checkpoint.pt"
        self.episodes_path, self.eval_path = self.out / "episodes.csv", self.out / "eval.csv"

    def has_tables(self) -> bool:
        return self.episodes_path.exists()

    def clean(self) -> list[Path]:
        """Remove the temporary files killed writes left here (`moisac.atomic.clean_orphans`)."""
        return clean_orphans(self.out)

    def write_spec(self) -> None:
        atomic_write(self.spec_path, lambda f: f.write(json.dumps(self.spec.to_dict(), indent=1).encode()))

    def restore(self, run: RunState) -> bool:
        """Load checkpoint.pt into `run` if there is one (False if not); CheckpointError if it is
        unreadable or belongs to another job."""
        if not self.ckpt_path.exists():
            return False
        key = self.spec.key()
        try:
            ck = torch.load(self.ckpt_path, map_location=self.spec.device, weights_only=True)
            if ck.get("key") not in (key, self.spec.key(legacy=True)):
                raise CheckpointError(f"{self.ckpt_path}: belongs to another job (spec key {ck.get('key')} != "
                                      f"{key}); use another --out or delete it")
            if run.agent.learns:
                run.agent.load_state_dict(ck["agent"])
                run.buffer.load_state_dict(ck["buffer"])
            for g, st in zip(run.sample_gens + run.warmup.gens, ck["sample_gens"] + ck["warm_gens"]):
                g.set_state(st.cpu() if st.device.type != "cpu" else st)
            run.env.set_rng_states([json.loads(st) for st in ck["env_rngs"]])
            run.episode, run.steps = int(ck["episode"]), int(ck["steps"])
            run.episodes, run.eval = ck["episodes"], ck["eval"]
            before = float(ck.get("elapsed_s", 0.0))  # absent from checkpoints older than it: 0
            run.elapsed_before = before if math.isfinite(before) and before >= 0 else 0.0
        except CheckpointError:
            raise
        except Exception as e:  # a truncated or foreign file: one line, and the way out
            cause = " ".join(str(e).split()).split(". ")[0][:160]  # torch's text runs to paragraphs
            raise CheckpointError(f"{self.ckpt_path}: cannot be read as a moisac checkpoint "
                                  f"({type(e).__name__}: {cause}); rerun with --no-resume (resume=False) to "
                                  f"start afresh over it, or use another --out") from None
        return True

    def write_tables(self, run: RunState, points: bool = False) -> None:
        """episodes.csv and eval.csv from the rows of `run` (with the save's kill points if `points`)."""
        for name, path, fields, rows in (("episodes", self.episodes_path, EPISODE_FIELDS, run.episodes),
                                         ("eval", self.eval_path, EVAL_FIELDS, run.eval)):
            if points:
                fault_point(f"train.before_csv.{name}")
            write_csv(path, fields, rows)
            if points:
                fault_point(f"train.after_csv.{name}")

    def save(self, run: RunState) -> None:
        """episodes.csv and eval.csv of `run`, then checkpoint.pt (the commit point; module docstring)."""
        ck = {"key": self.spec.key(), "episode": run.episode, "steps": run.steps, "episodes": run.episodes,
              "eval": run.eval, "sample_gens": [g.get_state() for g in run.sample_gens],
              "warm_gens": [g.get_state() for g in run.warmup.gens],
              "env_rngs": [json.dumps(st) for st in run.env.rng_states()]}
        if run.agent.learns:
            ck["agent"] = run.agent.state_dict()
            ck["buffer"] = run.buffer.state_dict()
        self.write_tables(run, points=True)
        fault_point("train.before_checkpoint")
        ck["elapsed_s"] = run.elapsed()  # up to this save (its checkpoint's own write is not counted)
        atomic_write(self.ckpt_path, lambda f: torch.save(ck, f))
        fault_point("train.after_checkpoint")


def read_run(out: str | Path, device: str | None = None) -> tuple[TrainSpec, dict]:
    """(spec, checkpoint dict) of a run directory; CheckpointError (the file, one short line) if either
    cannot be read."""
    out = Path(out)
    if not out.is_dir():
        raise CheckpointError(f"{out}: not a readable run directory (no such folder)")
    try:
        d = json.loads((out / "spec.json").read_text())
        dev = device or d["device"]
    except Exception as e:
        raise CheckpointError(f"{out / 'spec.json'}: not a readable run directory ({load_error(e, False)})") from None
    try:
        ck = torch.load(out / "checkpoint.pt", map_location=dev, weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{out / 'checkpoint.pt'}: not a readable checkpoint ({load_error(e)})") from None
    return TrainSpec.from_dict(d, device), ck


def agent_for(spec: TrainSpec, compiled: bool | None) -> Agent:
    """A freshly built agent of `spec` (its environment's sizes), to load trained weights into."""
    env = make_env(spec)
    return make_agent(spec, env.single_observation_space.shape[0], env.single_action_space.shape[0],
                      compiled=compiled)


def load_agent(out: str | Path, device: str | None = None, training_path: bool = False) -> tuple[TrainSpec, Agent]:
    """(spec, agent) of a trained run directory, ready for `rollout` and `evaluate`. ``training_path``:
    act on the path the training ran (compiled for a long "auto" run, `agent.compiles`), so that its
    evaluation comes back to the last bit; by default eager unless the run asked for "compiled" (a
    rollout or an evaluation of a few episodes does not pay for a compile; the same numbers to float
    rounding)."""
    spec, ck = read_run(out, device)
    agent = agent_for(spec, None if training_path else spec.hp.update == "compiled")
    if agent.learns:
        agent.load_state_dict(ck["agent"])
    return spec, agent
