"""A run directory's files and the run state a checkpoint saves and restores.

    spec.json       the resolved job (`TrainSpec.to_dict`)
    episodes.csv    per episode and agent: return, mean rate, mean G (dB), mean energy, penalties, losses
    eval.csv        the periodic evaluations (`solvers.drl.evaluation`), one row per agent each
    checkpoint.pt   the `RunState`: networks, optimiser states, replay buffer, every random state and the
                    rows so far, under the job's key; written atomically

checkpoint.pt is a dict of tensors, lists and strings (``torch.load(weights_only=True)``):
"key", "episode" (finished), "steps" (slots so far), "episodes" and "eval" (the CSV rows),
"sample_gens" and "warm_gens" (torch generator states), "env_rngs" (each copy's numpy bit-generator
state as JSON) and, for an agent that learns, "agent" and "buffer" (their state dicts).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from moisac.atomic import atomic_write
from solvers.conventions import EPISODE_FIELDS, EVAL_FIELDS

from .agent import Agent, RandomAgent, make_agent
from .replay import ReplayBuffer
from .spec import TrainSpec, make_env

__all__ = ["RunState", "RunDir", "CheckpointError", "load_agent", "write_csv"]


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
        self.out.mkdir(parents=True, exist_ok=True)
        self.spec_path, self.ckpt_path = self.out / "spec.json", self.out / "checkpoint.pt"

    def has_tables(self) -> bool:
        return (self.out / "episodes.csv").exists()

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
            if ck.get("key") != key:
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
        except CheckpointError:
            raise
        except Exception as e:  # a truncated or foreign file
            raise CheckpointError(f"{self.ckpt_path}: cannot be read as a moisac checkpoint "
                                  f"({type(e).__name__}: {e})") from None
        return True

    def save(self, run: RunState) -> None:
        """checkpoint.pt of `run`, then episodes.csv and eval.csv."""
        ck = {"key": self.spec.key(), "episode": run.episode, "steps": run.steps, "episodes": run.episodes,
              "eval": run.eval, "sample_gens": [g.get_state() for g in run.sample_gens],
              "warm_gens": [g.get_state() for g in run.warmup.gens],
              "env_rngs": [json.dumps(st) for st in run.env.rng_states()]}
        if run.agent.learns:
            ck["agent"] = run.agent.state_dict()
            ck["buffer"] = run.buffer.state_dict()
        atomic_write(self.ckpt_path, lambda f: torch.save(ck, f))
        write_csv(self.out / "episodes.csv", EPISODE_FIELDS, run.episodes)
        write_csv(self.out / "eval.csv", EVAL_FIELDS, run.eval)


def load_agent(out: str | Path, device: str | None = None) -> tuple[TrainSpec, Agent]:
    """(spec, agent) of a trained run directory, ready for `rollout` and `evaluate`."""
    out = Path(out)
    try:
        d = json.loads((out / "spec.json").read_text())
        ck = torch.load(out / "checkpoint.pt", map_location=device or d["device"], weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{out}: not a readable run directory ({type(e).__name__}: {e})") from None
    spec = TrainSpec.from_dict(d, device)
    env = make_env(spec)
    agent = make_agent(spec, env.single_observation_space.shape[0], env.single_action_space.shape[0])
    if agent.learns:
        agent.load_state_dict(ck["agent"])
    return spec, agent
