"""A training job: `TrainSpec` (everything that determines its numbers), `make_spec` (a named method,
`solvers.drl.presets`, plus overrides) and `make_env` (the batched environment its K agents act in)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any, Sequence

from moisac.scenario import Scenario
from moisac.vec import BatchedIRSISACEnv

from .common import HParams
from .presets import preset

__all__ = ["TrainSpec", "make_spec", "make_env", "CONDITIONING"]

CONDITIONING = ("none", "zeta")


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

    @classmethod
    def from_dict(cls, d: dict[str, Any], device: str | None = None) -> "TrainSpec":
        """The inverse of `to_dict` (a run's spec.json); fields added later take their defaults."""
        return cls(method=d["method"], hp=HParams(**d["hp"]),
                   scenarios=tuple(Scenario.from_dict(s) for s in d["scenarios"]),
                   seeds=tuple(d["seeds"]), episodes=d["episodes"],
                   lrs=tuple(map(tuple, d["lrs"])) if d["lrs"] else None,
                   schedules=tuple(d["schedules"]) if d.get("schedules") else None,
                   eval_every=d["eval_every"], eval_episodes=d["eval_episodes"],
                   checkpoint_every=d["checkpoint_every"], device=device or d["device"], dtype=d["dtype"],
                   action_mode=d.get("action_mode", "full"), knowledge=d.get("knowledge", "los"),
                   conditioning=d.get("conditioning", "none"))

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
