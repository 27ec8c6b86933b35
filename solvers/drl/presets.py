"""Named DRL methods as (hyperparameter, scenario, TrainSpec) overrides.

`PRESETS` is the data: per method, ``{"hp": HParams switches, "scenario": scenario overrides,
"spec": TrainSpec fields}``. The method table (`solvers.methods`) makes one registry record of each
(`Method.settings`, `Method.scenario`, `Method.extra`, read back by `Method.preset`); this module reads
nothing of the registry. `solvers.drl.spec.make_spec` looks a name up here unless its caller passes
the preset (the DRL adapter passes the record's, so a method registered only in the registry trains
too).

The paper's Fig. 3/5 methods and the ones beyond it:

| method         | agent    | actor     | noise perturbation | replay  | reward weights zeta | beam head |
| -------------- | -------- | --------- | ------------------ | ------- | ------------------- | --------- |
| ddpg           | GDMDDPG  | mlp       | on (as the paper)  | uniform | scenario's          | channel   |
| sac            | SAC      | gaussian  | (entropy)          | uniform | scenario's          | channel   |
| gdm-ddpg       | GDMDDPG  | diffusion | off                | uniform | scenario's          | channel   |
| gdm-ddpg+np    | GDMDDPG  | diffusion | on                 | uniform | scenario's          | channel   |
| gdmddpg        | GDMDDPG  | diffusion | on                 | rper    | scenario's          | channel   |
| comm-only      | GDMDDPG  | diffusion | on                 | rper    | (1, 0, 0)           | channel   |
| sens-only      | GDMDDPG  | diffusion | on                 | rper    | (0, 1, 0)           | channel   |
| random         | none: uniform random actions (through the training loop)                               |
| hybrid-sac     | SAC flies (speed, yaw) only; the per-slot solver sets W, theta (LoS knowledge)             |
| hybrid-gdmddpg | GDMDDPG likewise (beyond the paper: the flight-only hybrid)                                 |
| gdmddpg-cond   | GDMDDPG  | diffusion | on                 | rper    | drawn, an input (*) | channel   |
| ddpg-paper     | DDPG in the paper's configuration (**): one critic on the raw action, tanh actor        |
| gdmddpg-paper  | GDMDDPG in the paper's configuration (**): one critic on the raw action, Eq. 39's tanh  |

(*) beyond the paper: weight-conditioned, one training for every zeta; each episode draws
zeta ~ Dirichlet(hp.zeta_alpha) and the networks see it (`moisac.wrappers.ZetaConditionedVecEnv`).

(**) The paper's networks, Table I's hyperparameters and the paper's forms, with none of this
project's fixes (docs/drl.md#the-paper-configuration): `critic = mlp` (one critic), `critic_input = raw`,
`actor_out = box`, for the diffusion actor `eps_squash = tanh` (Eq. 39) and the literal chain
(`clip_denoised = false`, Eqs. 37-39 without the reference code's x_0 clip); networks 256 wide, batch 128,
buffer 100,000, learning rates 5e-4, gamma 0.99, epsilon = 0.005, one update per slot (`PAPER_HP`). These
sizes are part of the preset: `python -m moisac.bench learn` merges its default sizes (hidden = 64,
batch 64) only under what a preset does not set itself; an explicit ``--hp`` still replaces them. A
study's ``[hp]`` table replaces them too (it is the study's, for every method). The one setting the paper leaves open is
kept at the project's value and is the same for both: `learning_starts` = 1000 random slots before the
first update.

(choice) Every preset on an action with a beam (DDPG, SAC and every GDMDDPG variant) sets the split
critic's beam head to the reward's own form on learned channels (HParams.beam_head,
nets.ChannelBeamHead): measured to learn faster than the MLP head at the converge budget (docs/drl.md).
The flight-only hybrids have no beam for it to score and keep HParams' MLP head.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "PAPER_HP", "PAPER_SIZES", "preset"]

_GDMDDPG = {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"}
_CHANNEL = {"beam_head": "channel"}
_FLIGHT = {"action_mode": "flight", "knowledge": "los"}
# the paper's configuration (Section V-A's networks, Table I): its forms and its sizes
PAPER_SIZES = {"hidden": 256, "batch_size": 128}
PAPER_HP = {"critic": "mlp", "critic_input": "raw", "actor_out": "box", **PAPER_SIZES, "buffer_size": 100_000,
            "actor_lr": 5e-4, "critic_lr": 5e-4, "gamma": 0.99, "tau": 0.005, "updates_per_step": 1}


def _p(hp: dict[str, Any], scenario: dict[str, Any] | None = None, spec: dict[str, Any] | None = None):
    return {"hp": hp, "scenario": scenario or {}, "spec": spec or {}}


PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "ddpg": _p({"algo": "gdmddpg", "actor": "mlp", "exploration_noise": True, "replay": "uniform", **_CHANNEL}),
    "sac": _p({"algo": "sac", "replay": "uniform", **_CHANNEL}),
    "gdm-ddpg": _p({"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": False, "replay": "uniform",
                    **_CHANNEL}),
    "gdm-ddpg+np": _p({"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "uniform",
                       **_CHANNEL}),
    "gdmddpg": _p({**_GDMDDPG, **_CHANNEL}),
    "comm-only": _p({**_GDMDDPG, **_CHANNEL}, scenario={"reward.zeta": [1.0, 0.0, 0.0]}),
    "sens-only": _p({**_GDMDDPG, **_CHANNEL}, scenario={"reward.zeta": [0.0, 1.0, 0.0]}),
    "random": _p({}),
    "hybrid-sac": _p({"algo": "sac", "replay": "uniform"}, spec=_FLIGHT),
    "hybrid-gdmddpg": _p(dict(_GDMDDPG), spec=_FLIGHT),
    "gdmddpg-cond": _p({**_GDMDDPG, **_CHANNEL}, spec={"conditioning": "zeta"}),
    "ddpg-paper": _p({"algo": "gdmddpg", "actor": "mlp", "exploration_noise": True, "replay": "uniform", **PAPER_HP}),
    "gdmddpg-paper": _p({**_GDMDDPG, **PAPER_HP, "eps_squash": "tanh", "clip_denoised": False}),
}


def preset(name: str) -> dict[str, dict[str, Any]]:
    """{"hp": {...}, "scenario": {...}, "spec": {...}} of a named method (copies); KeyError lists the names."""
    if name not in PRESETS:
        raise KeyError(f"unknown method {name!r}: expected one of {sorted(PRESETS)}")
    return {k: dict(v) for k, v in PRESETS[name].items()}

