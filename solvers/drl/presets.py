"""Named methods: the paper's Fig. 3/5 methods as (hyperparameter, scenario) overrides.

| preset         | agent    | actor     | noise perturbation | replay  | reward weights zeta |
| -------------- | -------- | --------- | ------------------ | ------- | ------------------- |
| ddpg           | GDMDDPG  | mlp       | on (as the paper)  | uniform | scenario's          |
| sac            | SAC      | gaussian  | (entropy)          | uniform | scenario's          |
| gdm-ddpg       | GDMDDPG  | diffusion | off                | uniform | scenario's          |
| gdm-ddpg+np    | GDMDDPG  | diffusion | on                 | uniform | scenario's          |
| gdmddpg        | GDMDDPG  | diffusion | on                 | rper    | scenario's          |
| comm-only      | GDMDDPG  | diffusion | on                 | rper    | (1, 0, 0)           |
| sens-only      | GDMDDPG  | diffusion | on                 | rper    | (0, 1, 0)           |
| random         | none: uniform random actions                                               |
| hybrid-sac     | SAC flies (speed, yaw) only; the per-slot solver sets W, theta (LoS knowledge) |
| hybrid-gdmddpg | GDMDDPG likewise (beyond the paper, issue 4)                                    |
| gdmddpg-cond   | GDMDDPG  | diffusion | on                 | rper    | drawn, an input (*) |

(*) beyond the paper (issue 6): weight-conditioned, one training for every zeta; each episode draws
zeta ~ Dirichlet(hp.zeta_alpha) and the networks see it (`solvers.drl.conditioned`).
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "preset"]

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "ddpg": {"hp": {"algo": "gdmddpg", "actor": "mlp", "exploration_noise": True, "replay": "uniform"}},
    "sac": {"hp": {"algo": "sac", "replay": "uniform"}},
    "gdm-ddpg": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": False, "replay": "uniform"}},
    "gdm-ddpg+np": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "uniform"}},
    "gdmddpg": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"}},
    "comm-only": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"},
                  "scenario": {"reward.zeta": [1.0, 0.0, 0.0]}},
    "sens-only": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"},
                  "scenario": {"reward.zeta": [0.0, 1.0, 0.0]}},
    "random": {"hp": {}},
    "hybrid-sac": {"hp": {"algo": "sac", "replay": "uniform"}, "spec": {"action_mode": "flight", "knowledge": "los"}},
    "hybrid-gdmddpg": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"},
                       "spec": {"action_mode": "flight", "knowledge": "los"}},
    "gdmddpg-cond": {"hp": {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"},
                     "spec": {"conditioning": "zeta"}},
}


def preset(name: str) -> dict[str, dict[str, Any]]:
    """{"hp": {...}, "scenario": {...}, "spec": {...}} of a named method; KeyError lists the names."""
    if name not in PRESETS:
        raise KeyError(f"unknown method {name!r}: expected one of {sorted(PRESETS)}")
    p = PRESETS[name]
    return {"hp": dict(p.get("hp", {})), "scenario": dict(p.get("scenario", {})), "spec": dict(p.get("spec", {}))}
