"""The training loop: K agents, each on its own copy of the batched environment, in lockstep.

`train(spec, out)` reads as Stable-Baselines3's ``learn()``: every slot first collects (the agents
act, the environment steps, the transition is stored), then trains (gradient steps on replay
samples); after every episode the callbacks run in order: the evaluation (every ``eval_every``
episodes and at the end), the checkpoint (every ``checkpoint_every`` episodes and at the end) and
the caller's ``on_episode``. Until ``hp.learning_starts`` slots have passed (for the random method,
always) the actions come from `RandomAgent`.

A run resumes from its checkpoint when the spec matches, so a killed job loses at most
``checkpoint_every`` episodes and ends with exactly the numbers and files of an uninterrupted one
(a save writes the CSVs first and the checkpoint last; a start rewrites the CSVs from the checkpoint:
`solvers.drl.checkpoint`; it also carries the training time so far, over every resume). Ctrl-C finishes the episode it is in, saves there and raises `Interrupted`
(a KeyboardInterrupt naming the episode); a second Ctrl-C stops at once. The rows `train` returns are
the checkpoint's, equal to eval.csv and episodes.csv once it returns: read the eval curve from them.

The pieces: `solvers.drl.spec` (the job and its environment), `solvers.drl.agent` (what an agent
offers the loop), `solvers.drl.evaluation`, `solvers.drl.checkpoint` (the run directory's files).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from solvers import conventions

from .agent import RandomAgent, make_agent
from .checkpoint import CheckpointError, RunDir, RunState, load_agent, write_csv
from .common import make_generators, resolve_dtype
from .evaluation import EpisodeLosses, EpisodeStats, eval_gens, evaluate, evaluate_weights, mean_rows, rollout, to_torch
from .interrupt import Interrupted, deferred_interrupt
from .relabel import relabel_zeta
from .replay import ReplayBuffer, ReplayConfig
from .spec import CONDITIONING, TrainSpec, make_env, make_spec

__all__ = ["TrainSpec", "train", "make_spec", "make_env", "load_agent", "rollout", "evaluate", "evaluate_weights",
           "TrainingDiverged", "Interrupted", "CheckpointError", "CONDITIONING"]

EPISODE_FIELDS = list(conventions.EPISODE_FIELDS)  # the columns of episodes.csv
EVAL_FIELDS = list(conventions.EVAL_FIELDS)  # the columns of eval.csv
_write_csv = write_csv  # the name callers know

SAMPLE_STREAM = 15485863  # agent k's replay sampling: generators seeded seed_k + this

Callback = Callable[[RunState], None]


class TrainingDiverged(RuntimeError):
    """A loss became NaN or inf; the last good checkpoint is kept."""


def train(spec: TrainSpec, out: str | Path, progress: bool = True, resume: bool = True,
          on_episode: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Train (or resume) the job; returns {"episodes": rows, "eval": rows, "out": path, "elapsed_s",
    "elapsed_before_s"}: the training seconds of this call and of the calls it resumed (the job's whole
    cost), and of those alone (0 on a fresh start or from a checkpoint that predates the field).

    ``on_episode(done)`` is called after each finished episode (and its checkpoint, if one is due)."""
    started = time.perf_counter()  # this process's part of the run's cost starts here
    run_dir = RunDir(out, spec)
    run_dir.clean()  # the temporary files of killed writes
    run = _start(spec)
    run.started = started
    if resume:
        run_dir.restore(run)
    run_dir.write_spec()
    run_dir.write_tables(run)  # the CSVs are the checkpoint's rows, whatever a kill left (solvers.drl.checkpoint)
    callbacks = [_evaluation(spec), _checkpoints(spec, run_dir)]
    if on_episode is not None:
        callbacks.append(lambda state: on_episode(state.episode))
    T = spec.scenarios[0].horizon.slots
    with deferred_interrupt() as stop, tqdm(total=spec.episodes, initial=run.episode, unit="ep",
                                             desc=f"{spec.method} x{spec.K}", disable=not progress,
                                             leave=False) as bar:
        for ep in range(run.episode, spec.episodes):
            if ep > 0:  # the first episode starts from the seeded reset of `_start`
                run.obs, _ = run.env.reset()
            stats, losses = EpisodeStats(spec.K), EpisodeLosses(spec)
            for t in range(T):
                _collect(spec, run, stats)
                _learn(spec, run, losses, u=t + 1, U=T)
                run.steps += 1
            run.episodes += _episode_rows(spec, run_dir, ep, stats, losses)
            run.episode = ep + 1
            bar.set_postfix(ret=f"{np.mean(stats.ret):.1f}")
            bar.update(1)
            for callback in callbacks:
                callback(run)
            if stop and run.episode < spec.episodes:  # Ctrl-C: save here (unless just saved), then stop
                if run.episode % spec.checkpoint_every:
                    run_dir.save(run)
                raise Interrupted(run.episode, run_dir.out)
    return {"episodes": run.episodes, "eval": run.eval, "out": str(run_dir.out), "elapsed_s": run.elapsed(),
            "elapsed_before_s": run.elapsed_before}


def _start(spec: TrainSpec) -> RunState:
    """A fresh run: the environment reset with the agents' seeds, the agents, their streams."""
    env = make_env(spec, mode="draw")
    obs_dim, act_dim = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    agent = make_agent(spec, obs_dim, act_dim)
    buffer = _make_buffer(spec, obs_dim, act_dim) if agent.learns else None
    sample_gens = make_generators([s + SAMPLE_STREAM for s in spec.seeds], spec.device)
    warmup = RandomAgent(spec.seeds, act_dim, spec.device, resolve_dtype(spec.dtype))
    obs, _ = env.reset(seed=list(spec.seeds))
    return RunState(env=env, agent=agent, warmup=warmup, buffer=buffer, sample_gens=sample_gens, obs=obs)


def _make_buffer(spec: TrainSpec, obs_dim: int, act_dim: int) -> ReplayBuffer:
    hp = spec.hp
    cfg = ReplayConfig(scheme=hp.replay, capacity=hp.buffer_size, f_min=hp.f_min, rho=hp.rho, beta1=hp.beta1,
                       beta2_start=hp.beta2_start, beta2_end=hp.beta2_end)
    return ReplayBuffer(spec.K, obs_dim, act_dim, cfg, device=spec.device, dtype=resolve_dtype(spec.dtype),
                        n_basis=4 if hp.zeta_relabel > 0 else 0)  # the reward's terms, for solvers.drl.relabel


# -- one slot: collect, then train -------------------------------------------------------------------
def _learning(spec: TrainSpec, run: RunState) -> bool:
    return run.agent.learns and run.steps >= spec.hp.learning_starts


def _collect(spec: TrainSpec, run: RunState, stats: EpisodeStats) -> None:
    """Every agent acts once (with exploration), the environment steps, the transition is stored."""
    actor = run.agent if _learning(spec, run) else run.warmup
    a = actor.act(to_torch(run.obs, spec), explore=True).cpu().numpy().astype(float)
    obs2, r, term, _, info = run.env.step(a)
    stats.add(r, info)
    if run.agent.learns:
        terms = info["reward_terms"]  # [zeta1 eta1 R^U, zeta2 eta2 G', zeta3 eta3 E', -PV violation]
        run.buffer.add(run.obs, a, r, obs2, term.astype(float), rew_beam=terms[:, 0] + terms[:, 1],
                       basis=info.get("reward_basis"))
    run.obs = obs2


def _learn(spec: TrainSpec, run: RunState, losses: EpisodeLosses, u: int, U: int) -> None:
    """``hp.updates_per_step`` gradient steps, once learning has started and the buffer holds a batch.
    `u` of `U` is the slot within the episode (RPER's window), steps / total the training progress."""
    hp = spec.hp
    if not (_learning(spec, run) and run.buffer.size >= hp.batch_size):
        return
    total = spec.episodes * U
    for _ in range(hp.updates_per_step):
        batch = run.buffer.sample(hp.batch_size, run.sample_gens, u=u, U=U, progress=run.steps / total,
                                  n_step=hp.n_step, gamma=hp.gamma)
        batch = relabel_zeta(batch, hp.zeta_relabel, hp.zeta_alpha, run.sample_gens)  # 0: batch as it is
        res = run.agent.update(batch)
        run.buffer.update_priorities(batch.idx, res["td"])
        losses.add(res)


def _episode_rows(spec: TrainSpec, run_dir: RunDir, ep: int, stats: EpisodeStats, losses: EpisodeLosses) -> list[dict]:
    """The episodes.csv rows of episode `ep`; TrainingDiverged if an agent's loss is not finite."""
    m = losses.means()
    cl, al = m["critic_loss"], m["actor_loss"]
    bad = [k for k in range(spec.K) if not (math.isfinite(cl[k]) and math.isfinite(al[k]))]
    if bad:
        ckpt = run_dir.ckpt_path
        raise TrainingDiverged(f"{spec.method}: loss is not finite for agent(s) {bad} (seeds "
                               f"{[spec.seeds[k] for k in bad]}) in episode {ep}; the last good "
                               f"checkpoint is {ckpt if ckpt.exists() else 'none'}")
    rows = stats.rows(ep, spec.seeds)
    for k, row in enumerate(rows):
        row["critic_loss"], row["actor_loss"] = float(cl[k]), float(al[k])
    return rows


# -- callbacks after each episode --------------------------------------------------------------------
def _evaluation(spec: TrainSpec) -> Callback:
    """Evaluate every ``eval_every`` episodes and after the last (eval.csv's rows)."""
    def callback(run: RunState) -> None:
        done = run.episode
        if (spec.eval_every and done % spec.eval_every == 0) or done == spec.episodes:
            rows = evaluate(run.agent, spec, spec.eval_episodes, eval_gens(spec, done))
            run.eval += mean_rows(rows, done, spec.K, spec.seeds)
    return callback


def _checkpoints(spec: TrainSpec, run_dir: RunDir) -> Callback:
    """Save the run every ``checkpoint_every`` episodes and after the last."""
    def callback(run: RunState) -> None:
        if run.episode % spec.checkpoint_every == 0 or run.episode == spec.episodes:
            run_dir.save(run)
    return callback
