"""A training job: `TrainSpec` (everything that determines its numbers), `make_spec` (a preset,
`solvers.drl.presets` or the caller's, plus overrides) and `make_env` (the batched environment its K agents act in)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import numbers
import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from moisac.scenario import ConfigError, Scenario
from moisac.vec import BatchedIRSISACEnv

from .common import KEYLESS_HP, HParams
from . import presets

__all__ = ["TrainSpec", "make_spec", "make_env", "CONDITIONING", "check_device", "MAX_SEED"]

CONDITIONING = ("none", "zeta")
ACTION_MODES = ("full", "flight")
KNOWLEDGE = ("los", "full")
DTYPES = ("float32", "float64")
MAX_SEED = 2 ** 32 - 1  # seeds are non-negative and fit numpy's, torch's and the evaluation-seed arithmetic


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _int(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    """`v` as an int in [lo, hi] (an integral float is taken), else ConfigError naming `name`."""
    ok = not isinstance(v, bool) and (_is_int(v) or (isinstance(v, float) and v.is_integer()))
    expected = f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}"
    if not ok or not (lo <= v and (hi is None or v <= hi)):
        raise ConfigError(name, v, expected)
    return int(v)


def check_device(device: Any, name: str = "device") -> str:
    """`device` if torch can use it on this machine: "cpu", "cuda", "cuda:N" (N < the number of CUDA
    devices) or "mps"; else ConfigError naming `name` (the CLI passes "--device")."""
    if not isinstance(device, str) or not re.fullmatch(r"cpu|cuda(:\d+)?|mps", device):
        raise ConfigError(name, device, "a torch device: cpu, cuda, cuda:N or mps")
    if device.startswith("cuda"):
        import torch

        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ConfigError(name, device, "a device this machine has (torch sees no CUDA device)")
        if ":" in device and int(device.split(":")[1]) >= n:
            raise ConfigError(name, device, f"a device this machine has (torch sees {n} CUDA device(s): "
                                            f"cuda:0..cuda:{n - 1})")
    elif device == "mps":
        import torch

        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise ConfigError(name, device, "a device this machine has (torch sees no MPS device)")
    return device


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
    # "full": the agent sets every action entry (the paper). "flight": the flight-only hybrid, where the
    # agent only flies (speed, yaw) and the per-slot solver sets W and theta with `knowledge` of the channel.
    action_mode: str = "full"
    knowledge: str = "los"
    # "none": the paper (one agent per weight). "zeta": weight-conditioned (beyond the paper,
    # moisac.wrappers.ZetaConditionedVecEnv): each training episode draws zeta ~ Dirichlet(hp.zeta_alpha);
    # the networks see zeta, so one agent answers for every weight (`evaluate_weights`).
    conditioning: str = "none"

    def __post_init__(self):
        """Every field checked at the boundary: one ConfigError (a ValueError) naming the field."""
        _int("episodes", self.episodes, 1)
        if not isinstance(self.seeds, tuple) or not self.seeds:
            raise ConfigError("seeds", self.seeds, "at least one seed (one agent)")
        for k, s in enumerate(self.seeds):
            if not _is_int(s) or not 0 <= s <= MAX_SEED:
                raise ConfigError(f"seeds[{k}]", s, f"an integer in 0..{MAX_SEED}")
        if len(self.scenarios) != len(self.seeds) or not all(isinstance(sc, Scenario) for sc in self.scenarios):
            raise ConfigError("scenarios", f"{len(self.scenarios)} for {len(self.seeds)} seeds",
                              "one Scenario per seed")
        _int("eval_every", self.eval_every, 0)
        _int("eval_episodes", self.eval_episodes, 1)
        _int("checkpoint_every", self.checkpoint_every, 1)
        for name, v, choices in (("dtype", self.dtype, DTYPES), ("action_mode", self.action_mode, ACTION_MODES),
                                 ("knowledge", self.knowledge, KNOWLEDGE)):
            if v not in choices:
                raise ConfigError(name, v, f"one of {list(choices)}")
        if self.conditioning not in CONDITIONING:
            raise ConfigError("conditioning", self.conditioning, f"one of {list(CONDITIONING)}")
        if self.conditioning != "none" and self.action_mode != "full":
            raise ConfigError("conditioning", self.conditioning,
                              "'none' when action_mode is 'flight' (the flight-only hybrid's per-slot solver uses "
                              "the scenario's fixed zeta)")
        if self.hp.beam_weights != "learned" and not (self.conditioning == "zeta" and self.hp.critic == "split"
                                                      and self.hp.beam_head == "channel"):
            raise ConfigError("hp.beam_weights", self.hp.beam_weights,
                              "'learned' unless the agent is weight-conditioned (conditioning = 'zeta', as "
                              "gdmddpg-cond) with the split critic's channel beam head")
        if self.hp.zeta_relabel > 0 and (self.conditioning != "zeta" or self.hp.n_step != 1):
            raise ConfigError("hp.zeta_relabel", self.hp.zeta_relabel,
                              "0 unless the agent is weight-conditioned (conditioning = 'zeta', as gdmddpg-cond) "
                              "with one-step targets (n_step = 1)")
        for name, v in (("lrs", self.lrs), ("schedules", self.schedules)):
            if v is not None and len(v) != len(self.seeds):
                raise ConfigError(name, list(v), f"one entry per seed ({len(self.seeds)})")
        check_device(self.device)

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

    def key(self, legacy: bool = False) -> str:
        """Hash of everything that determines the numbers: not the device, nor how often the run is
        checkpointed (a resumed run may change ``checkpoint_every``; the numbers do not depend on it).
        ``legacy``: the key as checkpoints written before that change hold it (with checkpoint_every)."""
        d = self.to_dict()
        d.pop("device")
        if not legacy:
            d.pop("checkpoint_every")
        if self.conditioning == "none":  # fields added with conditioning: unconditioned keys stay as they were
            d.pop("conditioning")
            d["hp"].pop("zeta_alpha")
        if not self.hp.twin_critic:  # added later: runs without it keep their keys
            d["hp"].pop("twin_critic")
        if self.hp.beam_head == "mlp":  # the same
            d["hp"].pop("beam_head")
        for name in KEYLESS_HP:  # how the numbers are computed, not which (as the device)
            d["hp"].pop(name)
        if self.hp.policy_delay == 1:  # added later: runs without it keep their keys
            d["hp"].pop("policy_delay")
        if not self.hp.joint_step:  # the same
            d["hp"].pop("joint_step")
        if self.hp.beam_weights == "learned":  # the same
            d["hp"].pop("beam_weights")
        if self.hp.zeta_relabel == 0:  # the same
            d["hp"].pop("zeta_relabel")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def make_spec(method: str, episodes: int, seeds: Sequence[int], scenario: Scenario | None = None,
              scenario_overrides: dict | None = None, hp_overrides: dict | None = None,
              scenarios: Sequence[Scenario] | None = None, preset: Mapping[str, Mapping] | None = None,
              **kw) -> TrainSpec:
    """A spec from a preset plus overrides: K = len(seeds) agents (or one per scenario given). `preset`
    ({"hp", "scenario", "spec"} overrides) is the caller's (the DRL adapter passes the method's record),
    else the named one of `solvers.drl.presets`."""
    episodes = _int("episodes", episodes, 1)
    seeds = [_int(f"seeds[{k}]", s, 0, MAX_SEED) for k, s in enumerate(seeds)]
    p = {"hp": {}, "scenario": {}, "spec": {}, **preset} if preset is not None else presets.preset(method)
    hp = HParams().with_overrides({**p["hp"], **(hp_overrides or {})})
    kw = {**p["spec"], **kw}
    if scenarios is None:
        base = (scenario or Scenario()).with_overrides({**p["scenario"], **(scenario_overrides or {})})
        scenarios = [base] * len(seeds)
    else:
        scenarios = [s.with_overrides({**p["scenario"], **(scenario_overrides or {})}) for s in scenarios]
    if len(scenarios) != len(seeds):
        raise ValueError(f"{len(scenarios)} scenarios for {len(seeds)} seeds")
    return TrainSpec(method, hp, tuple(scenarios), tuple(seeds), episodes, **kw)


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
        from moisac.wrappers import ZetaConditionedVecEnv

        return ZetaConditionedVecEnv(env, mode=mode, alpha=spec.hp.zeta_alpha)
    return env
