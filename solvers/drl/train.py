"""The training loop: K agents, each on its own copy of the batched environment, in lockstep.

One run directory holds everything of a training job (K agents):

    spec.json       the resolved job (method, hyperparameters, scenarios, seeds, episodes)
    episodes.csv    per episode and agent: return, mean rate, mean G (dB), mean energy, penalties, losses
    eval.csv        periodic evaluation without exploration noise on fresh channel draws (fixed seeds)
    checkpoint.pt   networks, optimiser states, replay buffers, every random state; written atomically

`train(spec, out)` resumes from `checkpoint.pt` when the spec matches, so a killed job loses at most
`checkpoint_every` episodes and ends with exactly the numbers of an uninterrupted one.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from moisac.atomic import atomic_write
from moisac.scenario import Scenario
from moisac.vec import BatchedIRSISACEnv

from .common import HParams, make_generators, resolve_dtype
from .gdmddpg import GDMDDPG
from .presets import preset
from .replay import ReplayBuffer, ReplayConfig
from .sac import SAC

__all__ = ["TrainSpec", "train", "make_spec", "make_env", "load_agent", "rollout", "evaluate", "evaluate_weights",
           "TrainingDiverged", "CheckpointError", "CONDITIONING"]

EPISODE_FIELDS = ["episode", "agent", "seed", "return", "rate", "gain_db", "energy", "penalties",
                  "critic_loss", "actor_loss"]
EVAL_FIELDS = ["episode", "agent", "seed", "return", "rate", "gain_db", "energy", "penalties", "rate_bound",
               "gain_bound_db"]


CONDITIONING = ("none", "zeta")


class TrainingDiverged(RuntimeError):
    """A loss became NaN or inf; the last good checkpoint is kept."""


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read or does not belong to this job."""


@dataclass(frozen=True)
class TrainSpec:
    """A resolved training job of K agents of one method."""

    method: str
    hp: HParams
    scenarios: tuple[Scenario, ...]
    seeds: tuple[int, ...]
    episodes: int
    lrs: tuple[tuple[float, float], ...] | None = None  # per-agent (actor, critic) learning rates
    schedules: tuple[str, ...] | None = None  # per-agent diffusion noise schedules
    eval_every: int = 10  # episodes between evaluations (0: only at the end)
    eval_episodes: int = 3
    checkpoint_every: int = 10
    device: str = "cpu"
    dtype: str = "float32"
    # "full": the agent sets every action entry (the paper). "flight": the hybrid of issue 4, where the
    # agent only flies (speed, yaw) and the per-slot solver sets W and theta with `knowledge` of the channel.
    action_mode: str = "full"
    knowledge: str = "los"
    # "none": the paper (one agent per weight). "zeta": weight-conditioned (solvers.drl.conditioned, beyond the
    # paper): each training episode draws zeta ~ Dirichlet(hp.zeta_alpha); the networks see zeta, so one agent
    # answers for every weight (`evaluate_weights`).
    conditioning: str = "none"

    def __post_init__(self):
        if self.conditioning not in CONDITIONING:
            raise ValueError(f"conditioning must be one of {CONDITIONING}, got {self.conditioning!r}")
        if self.conditioning != "none" and self.action_mode != "full":
            raise ValueError(f"conditioning={self.conditioning!r} needs action_mode='full' (the flight-only "
                             "hybrid's per-slot solver uses the scenario's fixed zeta)")

    @property
    def K(self) -> int:
        return len(self.seeds)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hp"] = dataclasses.asdict(self.hp)
        d["scenarios"] = [s.to_dict() for s in self.scenarios]
        return d

    def key(self) -> str:
        """Hash of everything that determines the numbers (the device is left out)."""
        d = self.to_dict()
        d.pop("device")
        if self.conditioning == "none":  # fields added with conditioning: unconditioned keys stay as they were
            d.pop("conditioning")
            d["hp"].pop("zeta_alpha")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def make_spec(method: str, episodes: int, seeds: Sequence[int], scenario: Scenario | None = None,
              scenario_overrides: dict | None = None, hp_overrides: dict | None = None,
              scenarios: Sequence[Scenario] | None = None, **kw) -> TrainSpec:
    """A spec from a preset name plus overrides: K = len(seeds) agents (or one per scenario given)."""
    p = preset(method)
    hp = HParams().with_overrides({**p["hp"], **(hp_overrides or {})})
    kw = {**p["spec"], **kw}
    if scenarios is None:
        base = (scenario or Scenario()).with_overrides({**p["scenario"], **(scenario_overrides or {})})
        scenarios = [base] * len(seeds)
    else:
        scenarios = [s.with_overrides({**p["scenario"], **(scenario_overrides or {})}) for s in scenarios]
    if len(scenarios) != len(seeds):
        raise ValueError(f"{len(scenarios)} scenarios for {len(seeds)} seeds")
    return TrainSpec(method, hp, tuple(scenarios), tuple(int(s) for s in seeds), int(episodes), **kw)


def make_env(spec: TrainSpec, scenarios: Sequence[Scenario] | None = None, mode: str = "fixed"):
    """The batched environment the agents of `spec` act in (one copy per agent).

    With ``spec.conditioning == "zeta"`` it is wrapped in `ZetaConditionedVecEnv`: ``mode="draw"`` (what
    `train` uses) draws a weight per copy and episode, ``mode="fixed"`` (evaluation, rollouts) uses each
    scenario's reward.zeta. Without conditioning ``mode`` changes nothing."""
    scs = list(scenarios or spec.scenarios)
    if spec.action_mode == "flight":
        from solvers.convex.hybrid import FlightOnlyVecEnv

        return FlightOnlyVecEnv(scs, knowledge=spec.knowledge)
    env = BatchedIRSISACEnv(scs)
    if spec.conditioning == "zeta":
        from .conditioned import ZetaConditionedVecEnv

        return ZetaConditionedVecEnv(env, mode=mode, alpha=spec.hp.zeta_alpha)
    return env


def _make_agent(spec: TrainSpec, obs_dim: int, act_dim: int):
    if spec.method == "random":
        return None
    cls = SAC if spec.hp.algo == "sac" else GDMDDPG
    s0 = spec.scenarios[0]
    layout = (s0.M, s0.N, s0.L) if spec.action_mode == "full" else (0, 0, 0)  # the flight-only action: (v, yaw)
    return cls(obs_dim, act_dim, spec.hp, spec.seeds, lrs=spec.lrs, device=spec.device,
               dtype=resolve_dtype(spec.dtype), schedules=spec.schedules, layout=layout)


def _write_csv(path: Path, fields: list[str], rows: list[dict]) -> None:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, lambda f: f.write(buf.getvalue().encode()))


class _Episode:
    """Accumulates one episode's per-slot metrics for K agents."""

    def __init__(self, K: int):
        self.ret = np.zeros(K)
        self.sums = {k: np.zeros(K) for k in ("rate", "gain_db", "energy")}
        self.pen = np.zeros(K)
        self.n = 0

    def add(self, r: np.ndarray, info: dict) -> None:
        self.ret += r
        for k in self.sums:
            self.sums[k] += info[k]
        self.pen += info["violation"]
        self.n += 1

    def rows(self, episode: int, seeds: Sequence[int]) -> list[dict]:
        return [{"episode": int(episode), "agent": k, "seed": int(s), "return": float(self.ret[k]),
                 **{m: float(v[k] / self.n) for m, v in self.sums.items()}, "penalties": float(self.pen[k])}
                for k, s in enumerate(seeds)]


def _to_torch(x: np.ndarray, spec: TrainSpec) -> torch.Tensor:
    return torch.as_tensor(x, dtype=resolve_dtype(spec.dtype), device=spec.device)


def evaluate(agent, spec: TrainSpec, episodes: int, gens=None) -> list[dict]:
    """Mean metrics over `episodes` fresh episodes per agent without exploration noise (fixed seeds),
    with the per-slot bounds at the positions the agent flew (`solvers.convex.bounds.episode_bounds`):
    rate_bound (interference-free, best-phase, water-filled sum rate on the realised channel) and
    gain_bound_db (the sensing optimum beta_br L^2 M P_max), each averaged over the slots."""
    from solvers.convex.bounds import episode_bounds

    env = make_env(spec, mode="fixed")
    T = spec.scenarios[0].horizon.slots
    rows = []
    rng = np.random.default_rng(0)
    for e in range(episodes):
        seeds = [1_000_003 + 1000 * s + e for s in spec.seeds]
        obs, _ = env.reset(seed=seeds)
        acc = _Episode(spec.K)
        pos = []
        for _ in range(T):
            if agent is None:
                a = rng.uniform(-1, 1, size=(spec.K, env.single_action_space.shape[0]))
            else:
                a = agent.act(_to_torch(obs, spec), explore=False, gens=gens).cpu().numpy()
            obs, r, _, _, info = env.step(a)
            acc.add(r, info)
            pos.append(info["position"])
        ep_rows = acc.rows(e, spec.seeds)
        for k, row in enumerate(ep_rows):
            b = episode_bounds(spec.scenarios[k], seeds[k], np.array(pos)[:, k])
            row["rate_bound"], row["gain_bound_db"] = float(b["rate_bound"].mean()), float(b["gain_bound_db"].mean())
        rows += ep_rows
    return rows


def _eval_gens(spec: TrainSpec, done: int) -> list[torch.Generator]:
    """The actors' noise streams of the evaluation after `done` training episodes."""
    return make_generators([s + 49979687 + done for s in spec.seeds], spec.device)


def evaluate_weights(agent, spec: TrainSpec, zetas: Sequence[Sequence[float]], episodes: int,
                     gens=None) -> list[dict]:
    """Every agent of `spec` at every weight in `zetas`: one row per (weight, agent), weights in the
    order given, with the mean over `episodes` evaluation episodes (environment seeds 1_000_003 +
    1000 seed_k + e, as `evaluate`) of return (under that zeta), rate, gain_db, energy, penalties,
    rate_bound and gain_bound_db, plus "zeta" (a tuple), "agent" and "seed".

    Weight j is one batched evaluation of the K agents on their scenarios with reward.zeta = zetas[j]
    (for a conditioned agent, the weight it is shown). Every weight starts from the same actor noise:
    the states of `gens`, by default the streams of the final evaluation of `train` (so a weight equal
    to the training scenarios' zeta reproduces the last eval.csv rows)."""
    if gens is None:
        gens = _eval_gens(spec, spec.episodes)
    start = [g.get_state() for g in gens]
    out = []
    for z in zetas:
        z = tuple(float(v) for v in z)
        if len(z) != 3:
            raise ValueError(f"a weight has three entries (zeta1, zeta2, zeta3), got {z}")
        for g, st in zip(gens, start):
            g.set_state(st)
        scs = tuple(s.with_overrides({"reward.zeta": list(z)}) for s in spec.scenarios)
        rows = evaluate(agent, dataclasses.replace(spec, scenarios=scs), episodes, gens)
        out += [{**r, "zeta": z} for r in _mean_rows(rows, spec.episodes, spec.K, spec.seeds)]
    return [{k: v for k, v in r.items() if k != "episode"} for r in out]


def _mean_rows(rows: list[dict], episode: int, K: int, seeds) -> list[dict]:
    out = []
    for k in range(K):
        mine = [r for r in rows if r["agent"] == k]
        out.append({"episode": episode, "agent": k, "seed": seeds[k],
                    **{f: float(np.mean([r[f] for r in mine])) for f in EVAL_FIELDS[3:]}})
    return out


def train(spec: TrainSpec, out: str | Path, progress: bool = True, resume: bool = True,
          on_episode=None) -> dict[str, Any]:
    """Train (or resume) the job; returns {"episodes": rows, "eval": rows, "out": path}.

    ``on_episode(done)`` is called after each finished episode (and its checkpoint, if one is due)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec_path, ckpt_path = out / "spec.json", out / "checkpoint.pt"
    K, T = spec.K, spec.scenarios[0].horizon.slots
    env = make_env(spec, mode="draw")
    obs_dim, act_dim = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    agent = _make_agent(spec, obs_dim, act_dim)
    dt = resolve_dtype(spec.dtype)
    buffer = None
    if agent is not None:
        hp = spec.hp
        buffer = ReplayBuffer(K, obs_dim, act_dim, ReplayConfig(
            scheme=hp.replay, capacity=hp.buffer_size, f_min=hp.f_min, rho=hp.rho, beta1=hp.beta1,
            beta2_start=hp.beta2_start, beta2_end=hp.beta2_end), device=spec.device, dtype=dt)
    sample_gens = make_generators([s + 15485863 for s in spec.seeds], spec.device)
    warm_gens = make_generators([s + 32452843 for s in spec.seeds], spec.device)
    ep_rows: list[dict] = []
    eval_rows: list[dict] = []
    start, steps = 0, 0
    obs, _ = env.reset(seed=[s for s in spec.seeds])

    if resume and ckpt_path.exists():
        try:
            ck = torch.load(ckpt_path, map_location=spec.device, weights_only=True)
            if ck.get("key") != spec.key():
                raise CheckpointError(f"{ckpt_path}: belongs to another job (spec key {ck.get('key')} != "
                                      f"{spec.key()}); use another --out or delete it")
            if agent is not None:
                agent.load_state_dict(ck["agent"])
                buffer.load_state_dict(ck["buffer"])
            for g, st in zip(sample_gens + warm_gens, ck["sample_gens"] + ck["warm_gens"]):
                g.set_state(st.cpu() if st.device.type != "cpu" else st)
            for r, st in zip(env._rngs, ck["env_rngs"]):
                r.bit_generator.state = json.loads(st)
            start, steps = int(ck["episode"]), int(ck["steps"])
            ep_rows, eval_rows = ck["episodes"], ck["eval"]
        except CheckpointError:
            raise
        except Exception as e:  # a truncated or foreign file
            raise CheckpointError(f"{ckpt_path}: cannot be read as a moisac checkpoint ({type(e).__name__}: {e})") from None
    atomic_write(spec_path, lambda f: f.write(json.dumps(spec.to_dict(), indent=1).encode()))

    def save(episode: int) -> None:
        ck = {"key": spec.key(), "episode": episode, "steps": steps, "episodes": ep_rows, "eval": eval_rows,
              "sample_gens": [g.get_state() for g in sample_gens], "warm_gens": [g.get_state() for g in warm_gens],
              "env_rngs": [json.dumps(r.bit_generator.state) for r in env._rngs]}
        if agent is not None:
            ck["agent"] = agent.state_dict()
            ck["buffer"] = buffer.state_dict()
        atomic_write(ckpt_path, lambda f: torch.save(ck, f))
        _write_csv(out / "episodes.csv", EPISODE_FIELDS, ep_rows)
        _write_csv(out / "eval.csv", EVAL_FIELDS, eval_rows)

    total = spec.episodes * T
    bar = tqdm(total=spec.episodes, initial=start, desc=f"{spec.method} x{K}", unit="ep", disable=not progress,
               leave=False)
    for ep in range(start, spec.episodes):
        if ep > start or start > 0:
            obs, _ = env.reset()
        acc = _Episode(K)
        losses = {"critic_loss": torch.zeros(K, dtype=dt, device=spec.device),
                  "actor_loss": torch.zeros(K, dtype=dt, device=spec.device)}
        n_upd = 0
        for t in range(T):
            if agent is None or steps < spec.hp.learning_starts:
                a = torch.stack([torch.rand(act_dim, generator=g, dtype=dt, device=spec.device) for g in warm_gens])
                a = 2 * a - 1
            else:
                a = agent.act(_to_torch(obs, spec), explore=True)
            a_np = a.cpu().numpy().astype(float)
            obs2, r, term, _, info = env.step(a_np)
            acc.add(r, info)
            if agent is not None:
                terms = info["reward_terms"]  # [zeta1 eta1 R^U, zeta2 eta2 G', zeta3 eta3 E', -PV violation]
                buffer.add(obs, a_np, r, obs2, term.astype(float), rew_beam=terms[:, 0] + terms[:, 1])
                if steps >= spec.hp.learning_starts and buffer.size >= spec.hp.batch_size:
                    for _ in range(spec.hp.updates_per_step):
                        batch = buffer.sample(spec.hp.batch_size, sample_gens, u=t + 1, U=T, progress=steps / total,
                                              n_step=spec.hp.n_step, gamma=spec.hp.gamma)
                        res = agent.update(batch)
                        buffer.update_priorities(batch.idx, res["td"])
                        losses["critic_loss"] += res["critic_loss"]
                        losses["actor_loss"] += res["actor_loss"]
                        n_upd += 1
            obs = obs2
            steps += 1
        rows = acc.rows(ep, spec.seeds)
        cl = (losses["critic_loss"] / max(n_upd, 1)).cpu().numpy()
        al = (losses["actor_loss"] / max(n_upd, 1)).cpu().numpy()
        bad = [k for k in range(K) if not (math.isfinite(cl[k]) and math.isfinite(al[k]))]
        if bad:
            bar.close()
            raise TrainingDiverged(f"{spec.method}: loss is not finite for agent(s) {bad} (seeds "
                                   f"{[spec.seeds[k] for k in bad]}) in episode {ep}; the last good "
                                   f"checkpoint is {ckpt_path if ckpt_path.exists() else 'none'}")
        for k, row in enumerate(rows):
            row["critic_loss"], row["actor_loss"] = float(cl[k]), float(al[k])
        ep_rows += rows
        done = ep + 1
        if (spec.eval_every and done % spec.eval_every == 0) or done == spec.episodes:
            eg = _eval_gens(spec, done)
            eval_rows += _mean_rows(evaluate(agent, spec, spec.eval_episodes, eg), done, K, spec.seeds)
        bar.set_postfix(ret=f"{np.mean(acc.ret):.1f}")
        bar.update(1)
        if done % spec.checkpoint_every == 0 or done == spec.episodes:
            save(done)
        if on_episode is not None:
            on_episode(done)
    bar.close()
    if start >= spec.episodes and not (out / "episodes.csv").exists():
        save(spec.episodes)
    return {"episodes": ep_rows, "eval": eval_rows, "out": str(out)}


def load_agent(out: str | Path, device: str | None = None):
    """(spec, agent) of a trained run directory, ready for `rollout`."""
    out = Path(out)
    try:
        d = json.loads((out / "spec.json").read_text())
        ck = torch.load(out / "checkpoint.pt", map_location=device or d["device"], weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{out}: not a readable run directory ({type(e).__name__}: {e})") from None
    spec = TrainSpec(method=d["method"], hp=HParams(**d["hp"]),
                     scenarios=tuple(Scenario.from_dict(s) for s in d["scenarios"]),
                     seeds=tuple(d["seeds"]), episodes=d["episodes"],
                     lrs=tuple(map(tuple, d["lrs"])) if d["lrs"] else None,
                     schedules=tuple(d["schedules"]) if d.get("schedules") else None,
                     eval_every=d["eval_every"], eval_episodes=d["eval_episodes"],
                     checkpoint_every=d["checkpoint_every"], device=device or d["device"], dtype=d["dtype"],
                     action_mode=d.get("action_mode", "full"), knowledge=d.get("knowledge", "los"),
                     conditioning=d.get("conditioning", "none"))
    env = make_env(spec)
    agent = _make_agent(spec, env.single_observation_space.shape[0], env.single_action_space.shape[0])
    if agent is not None:
        agent.load_state_dict(ck["agent"])
    return spec, agent


def rollout(agent, spec: TrainSpec, seeds: Sequence[int] | None = None, scenarios: Sequence[Scenario] | None = None,
            explore: bool = False) -> dict[str, np.ndarray]:
    """One episode per agent; per-slot arrays (T, K, ...) of positions, rate, gain_db, energy, reward."""
    scs = list(scenarios or spec.scenarios)
    env = make_env(spec, scs, mode="fixed")
    obs, info0 = env.reset(seed=list(seeds or [1_000_003 + 1000 * s for s in spec.seeds]))
    keys = ("position", "rate", "gain", "gain_db", "energy", "violation")
    out = {k: [] for k in keys}
    out["reward"] = []
    gens = make_generators([s + 7 for s in spec.seeds], spec.device)
    rng = np.random.default_rng(0)
    for _ in range(scs[0].horizon.slots):
        if agent is None:
            a = rng.uniform(-1, 1, size=(len(scs), env.single_action_space.shape[0]))
        else:
            a = agent.act(_to_torch(obs, spec), explore=explore, gens=gens).cpu().numpy()
        obs, r, _, _, info = env.step(a)
        for k in keys:
            out[k].append(info[k])
        out["reward"].append(r)
    res = {k: np.array(v) for k, v in out.items()}
    res["start"] = info0["position"]
    return res
