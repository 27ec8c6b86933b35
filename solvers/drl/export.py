"""Policy-only exports of trained DRL runs: the actors' weights and the job's spec, nothing else.

A run directory's ``checkpoint.pt`` holds everything training needs to continue exactly: every network
and its target, the optimiser states, the replay buffers and the random streams (a 64-wide DDPG run of
K = 5 agents: tens of MB, most of it the buffer). Acting needs only the actors: ``act(obs, explore=False)``
of `solvers.drl.gdmddpg.GDMDDPG` and `solvers.drl.sac.SAC` reads ``self.actor`` and nothing else. An
export keeps that, in one file small enough to commit (`FORMAT`):

    {"format": "moisac-policy/1", "spec": TrainSpec.to_dict(), "actor": actor.state_dict(),
     "checkpoint_episode": the training episode it was exported at}

`load_policy` rebuilds the agent from the spec (its critics freshly initialised and never used) and
loads the actors, acting on the path the training ran (compiled for a long run: `agent.compiles`; the
first actions pay the compile, seconds), so `solvers.drl.evaluation.evaluate` on the loaded policy
gives the run's own evaluation rows exactly, on the same evaluation episodes and noise streams
(tested). On the other path the numbers agree to float rounding only, which a policy at a boundary
can turn into a different penalty slot.
"""

from __future__ import annotations

from pathlib import Path

import torch

from moisac.atomic import atomic_write

from .agent import Agent
from .checkpoint import CheckpointError, agent_for, load_agent, read_run
from .common import load_error
from .spec import TrainSpec

__all__ = ["FORMAT", "export_policy", "load_policy", "load_any"]

FORMAT = "moisac-policy/1"


def export_policy(run_dir: str | Path, out: str | Path) -> dict:
    """Write the policy of the trained run in `run_dir` to `out` (atomically); returns its header
    (format, method, K, seeds, episodes, bytes). CheckpointError if the run cannot be read or has no
    networks (the random method)."""
    run_dir, out = Path(run_dir), Path(out)
    spec, ck = read_run(run_dir, device="cpu")  # the checkpoint read once: it is mostly replay buffer
    agent = agent_for(spec, compiled=False)
    if not agent.learns:
        raise CheckpointError(f"{run_dir}: method {spec.method!r} has no networks: no policy to export")
    agent.load_state_dict(ck["agent"])
    payload = {"format": FORMAT, "spec": spec.to_dict(), "actor": agent.actor.state_dict(),
               "checkpoint_episode": int(ck.get("episode", spec.episodes))}
    atomic_write(out, lambda f: torch.save(payload, f))
    return {"format": FORMAT, "method": spec.method, "K": spec.K, "seeds": list(spec.seeds),
            "episodes": payload["checkpoint_episode"], "bytes": out.stat().st_size}


def load_policy(path: str | Path, device: str | None = None) -> tuple[TrainSpec, Agent]:
    """(spec, agent) of an exported policy, ready for `evaluate`, `evaluate_weights` and `rollout`.
    CheckpointError (naming the file and what is wrong) for a file that is not one."""
    path = Path(path)
    try:
        d = torch.load(path, map_location=device or "cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable policy file ({load_error(e)})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise CheckpointError(f"{path}: format: expected {FORMAT!r} (a file of `moisac export`), got {got!r}")
    try:
        spec = TrainSpec.from_dict(d["spec"], device)
        agent = agent_for(spec, compiled=None)  # the training's path (compiled for a long run): the same bits
        agent.actor.load_state_dict(d["actor"])
    except Exception as e:
        raise CheckpointError(f"{path}: the policy does not match its own spec ({type(e).__name__}: "
                              f"{' '.join(str(e).split())[:200]})") from None
    return spec, agent


def load_any(path: str | Path, device: str | None = None) -> tuple[TrainSpec, Agent]:
    """A run directory (`load_agent`) or an exported policy file (`load_policy`)."""
    return load_agent(path, device=device, training_path=True) if Path(path).is_dir() else load_policy(path, device=device)
