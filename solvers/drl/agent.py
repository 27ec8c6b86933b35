"""What the training loop, the evaluation and the rollouts ask of an agent (`Agent`), and the agents
that meet it: the learners (`GDMDDPG`, `SAC`) and `RandomAgent`, the paper's random method.

Every agent acts for a batch of K (one row per agent of a job) and owns its random streams, so the
loop and the evaluation treat the random method as any other agent: it simply does not learn.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, Sequence, runtime_checkable

import torch
from torch import Tensor

from solvers.heuristic import RandomPolicy

from .common import COMPILE_MIN_UPDATES, make_generators, resolve_dtype
from .gdmddpg import GDMDDPG
from .replay import Batch
from .sac import SAC

if TYPE_CHECKING:
    from .spec import TrainSpec

__all__ = ["Agent", "RandomAgent", "make_agent", "compiles", "WARMUP_STREAM", "EVAL_STREAM_SEED"]

WARMUP_STREAM = 32452843  # agent k's training actions before learning starts: generators seeded seed_k + this
EVAL_STREAM_SEED = 0  # the random method's evaluation actions: RandomPolicy(seed 0), restarted per evaluation


@runtime_checkable
class Agent(Protocol):
    """K agents acting in lockstep, one row each."""

    learns: bool
    """False for an agent without networks (the random method): the loop keeps no replay buffer for
    it, never calls `update`, and its checkpoint holds no agent state."""

    def act(self, obs: Tensor, explore: bool, gens: Sequence[torch.Generator] | None = None) -> Tensor:
        """Actions (K, A) in [-1, 1] for observations (K, S). ``explore``: training actions (with the
        exploration noise); otherwise the evaluation's. ``gens``: the actor's noise streams to use
        instead of the agent's own (evaluation passes separate ones so that it does not shift training)."""

    def begin_evaluation(self) -> None:
        """Called at the start of every `evaluate` and `rollout`: an agent whose evaluation actions draw
        on a stream of its own restarts it here."""

    def update(self, batch: Batch) -> dict[str, Tensor]:
        """One gradient step per agent: {"critic_loss": (K,), "actor_loss": (K,), "td": (K, B), ...}."""

    def state_dict(self) -> dict:
        """Everything `load_state_dict` needs to continue exactly (networks, optimisers, streams)."""

    def load_state_dict(self, d: dict) -> None:
        ...


class RandomAgent:
    """Uniform random actions in [-1, 1]^A for K agents: the paper's random method, and the actions
    every learner takes before learning starts (``hp.learning_starts``).

    Training (``explore=True``): agent k draws its row from its own torch generator (`gens`, seeded
    seed_k + WARMUP_STREAM) as ``2 U(0, 1) - 1`` in `dtype`. Evaluation (``explore=False``): one
    `solvers.heuristic.RandomPolicy` with seed 0, restarted by `begin_evaluation`, draws the whole batch
    (K, A) in float64. The ``gens`` argument of `act` is ignored: the random method has no actor noise.
    """

    learns = False

    def __init__(self, seeds: Sequence[int], act_dim: int, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32):
        self.act_dim, self.device, self.dtype = int(act_dim), device, dtype
        self.gens = make_generators([s + WARMUP_STREAM for s in seeds], device)
        self.begin_evaluation()

    def begin_evaluation(self) -> None:
        self.policy = RandomPolicy(self.act_dim, seed=EVAL_STREAM_SEED)

    def act(self, obs: Tensor, explore: bool = True, gens=None) -> Tensor:
        if explore:
            u = torch.stack([torch.rand(self.act_dim, generator=g, dtype=self.dtype, device=self.device)
                             for g in self.gens])
            return 2 * u - 1
        return torch.from_numpy(self.policy.sample(obs.shape[0])).to(self.device)

    def update(self, batch: Batch) -> dict[str, Tensor]:
        raise TypeError("the random agent does not learn (learns = False): it has nothing to update")

    def state_dict(self) -> dict:
        return {"gens": [g.get_state() for g in self.gens]}

    def load_state_dict(self, d: dict) -> None:
        for g, st in zip(self.gens, d["gens"]):
            g.set_state(st.cpu())


def make_agent(spec: "TrainSpec", obs_dim: int, act_dim: int, compiled: bool | None = None) -> Agent:
    """The K agents of `spec`: the random method's `RandomAgent`, or a fresh SAC or GDMDDPG.
    ``compiled``: whether its steps and actions run compiled (None: `compiles(spec)`)."""
    dtype = resolve_dtype(spec.dtype)
    if spec.method == "random":
        return RandomAgent(spec.seeds, act_dim, spec.device, dtype)
    cls = SAC if spec.hp.algo == "sac" else GDMDDPG
    s0 = spec.scenarios[0]
    layout = (s0.M, s0.N, s0.L) if spec.action_mode == "full" else (0, 0, 0)  # the flight-only action: (v, yaw)
    return cls(obs_dim, act_dim, spec.hp, spec.seeds, lrs=spec.lrs, device=spec.device, dtype=dtype,
               schedules=spec.schedules, layout=layout,
               compiled=compiles(spec) if compiled is None else compiled)


def compiles(spec: "TrainSpec") -> bool:
    """Whether the job's gradient steps run compiled (``HParams.update``; "auto": from
    `COMPILE_MIN_UPDATES` planned steps, where the compile's one-off cost pays)."""
    hp = spec.hp
    if hp.update != "auto":
        return hp.update == "compiled"
    steps = (spec.episodes * spec.scenarios[0].horizon.slots - hp.learning_starts) * hp.updates_per_step
    return steps >= COMPILE_MIN_UPDATES
