"""The method table: one `register(Method(...))` per method, and the CLI's description of them.

Importing this module fills `solvers.registry.REGISTRY` (`solvers.api` imports it). It is not in
`solvers.registry.CORE_CODE`: a method's cache key hashes its own record and its own `code` modules
(`moisac.runner.expand.code_version`), so adding or changing one method here changes no other
method's key. The DRL presets' settings are the DRL package's data (`solvers.drl.presets.PRESETS`);
what the table adds is how each method is drawn and described, and which adapter runs it.

Adding a method is one solver function and one `register(Method(...))` (docs/methods.md).
"""

from __future__ import annotations

import textwrap

from .adapters import convex as _convex
from .adapters import drl as _drl_adapter
from .adapters import heuristic as _heuristic
from .adapters import reference as _reference
from .drl.presets import PRESETS
from .registry import HP, REFERENCE_OPTIONS, REGISTRY, Method, register

__all__ = ["FAMILY_HELP", "describe_methods"]

# the DRL adapter and the training loop with everything it imports (agents, replay, hybrids, presets)
_DRL_CODE = ("solvers.adapters.drl", "solvers.drl.train")
_CONVEX_CODE = ("solvers.adapters.convex", "solvers.convex.trajectories", "solvers.convex.bounds")
_HEURISTIC_CODE = ("solvers.adapters.heuristic", "solvers.heuristic", "solvers.convex.bounds")
_REFERENCE_CODE = ("solvers.adapters.reference", "solvers.pareto.reference", "solvers.pareto.indicators")


def _drl(name: str, label: str, color: str, help: str, learns: bool = True, marker: str = "o",
         policy=None) -> Method:
    """A DRL preset's record: its settings from `PRESETS[name]`."""
    p = PRESETS[name]
    cond = p["spec"].get("conditioning", "none") != "none"
    return Method(name, "drl", label, color, _drl_adapter.solve, marker=marker, linestyle="-", help=help,
                  learns=learns, trains=True, answers_all_weights=cond, options=HP, settings=dict(p["hp"]),
                  scenario=dict(p["scenario"]), extra=dict(p["spec"]), batching="agents", code=_DRL_CODE,
                  policy=policy, trajectory=not cond)


for _m in [
    _drl("ddpg", "DDPG", "#1f77b4", "DDPG: MLP actor, noise perturbation, uniform replay"),
    _drl("sac", "SAC", "#2ca02c", "SAC: Gaussian actor, entropy bonus, uniform replay"),
    _drl("gdm-ddpg", "GDM-DDPG", "#9467bd", "diffusion actor, no noise perturbation, uniform replay"),
    _drl("gdm-ddpg+np", "GDM-DDPG+NP", "#ff7f0e", "diffusion actor with noise perturbation, uniform replay"),
    _drl("gdmddpg", "GDMDDPG", "#d62728", "the paper's GDMDDPG: diffusion actor, noise perturbation, RPER"),
    _drl("comm-only", "Comm.-only", "#8c564b", "GDMDDPG with zeta = (1, 0, 0): communication only"),
    _drl("sens-only", "Sens.-only", "#e377c2", "GDMDDPG with zeta = (0, 1, 0): sensing only"),
    _drl("random", "Random", "#7f7f7f", "uniform random actions (no networks; run through the training loop)",
         learns=False, policy=_heuristic.random_policy),
    _drl("hybrid-sac", "Hybrid-SAC", "#6b8e23", "SAC flies (speed, yaw); the per-slot solver sets W, theta "
         "with LoS knowledge"),
    _drl("hybrid-gdmddpg", "Hybrid-GDMDDPG", "#b8860b", "GDMDDPG flies (speed, yaw); the per-slot solver sets "
         "W, theta with LoS knowledge"),
    _drl("gdmddpg-cond", "GDMDDPG-cond.", "#ff1493", "weight-conditioned GDMDDPG: one agent per seed answers "
         "every zeta"),
    _drl("ddpg-paper", "DDPG (paper cfg.)", "#6baed6", "DDPG in the paper's configuration: one critic on the raw "
         "action, tanh actor, 256 wide, batch 128 (none of the project's fixes)", marker="s"),
    _drl("gdmddpg-paper", "GDMDDPG (paper cfg.)", "#fc9272", "GDMDDPG in the paper's configuration: one critic on "
         "the raw action, Eq. 39's tanh(eps), the literal chain, 256 wide, batch 128", marker="s"),
    Method("ao-hover", "convex", "AO-hover", "#17becf", _convex.solve, marker="^", linestyle="--",
           help="per-slot AO beamforming, flying to the best hover point", knowledge=True, extra={"flight": "hover"},
           code=_CONVEX_CODE),
    Method("ao-hover-los", "convex", "AO-hover (LoS)", "#0e6f7a", _convex.solve, marker="v",
           linestyle="--", help="ao-hover that knows only the LoS part of the channels, what the DRL state implies "
           "(the like-for-like reference for DRL)", knowledge=True, extra={"flight": "hover", "knowledge": "los"},
           code=_CONVEX_CODE),
    Method("ao-greedy", "convex", "AO-greedy", "#bcbd22", _convex.solve, marker="^", linestyle="--",
           help="per-slot AO beamforming, greedy (speed, yaw) each slot", knowledge=True, extra={"flight": "greedy"},
           code=_CONVEX_CODE),
    Method("sensing-optimal", "heuristic", "Sensing-opt.", "#000000", _heuristic.solve, marker="o",
           linestyle=":", help="closed-form sensing optimum, hovering above the BS", policy=_heuristic.sensing_policy,
           code=_HEURISTIC_CODE),
    Method("nsga2", "reference", "NSGA-II ref.", "#4d4d4d", _reference.solve, marker="s", linestyle="-.",
           help="NSGA-II reference front over a parametrised episode (one search per seed)",
           answers_all_weights=True, options=REFERENCE_OPTIONS, settings={"algorithm": "nsga2"}, knowledge=True,
           batching="seed", code=_REFERENCE_CODE, trajectory=False),
    Method("nsga3", "reference", "NSGA-III ref.", "#4d4d4d", _reference.solve, marker="s", linestyle="-.",
           help="NSGA-III reference front (das-dennis directions; one search per seed)",
           answers_all_weights=True, options=REFERENCE_OPTIONS, settings={"algorithm": "nsga3"}, knowledge=True,
           batching="seed", code=_REFERENCE_CODE, trajectory=False),
]:
    register(_m)
del _m

FAMILY_HELP = {"drl": "DRL, trained for --episodes", "convex": "per-slot convex baselines (no training: evaluation "
               "episodes only)", "heuristic": "closed form (no training)", "reference": "NSGA reference fronts "
               "(no training: one search per seed)"}


def describe_methods(width: int = 100) -> str:
    """Every registered method, grouped by family, one line each (the CLI help)."""
    lines = []
    fams = list(dict.fromkeys(m.family for m in REGISTRY.values()))
    w = max(len(n) for n in REGISTRY) + 2
    for f in fams:
        lines.append(f"{FAMILY_HELP.get(f, f)}:")
        for n, m in REGISTRY.items():
            if m.family == f:
                doc = textwrap.wrap(m.help or m.label, max(width - w - 2, 30)) or [""]
                lines.append(f"  {n:<{w}}{doc[0]}")
                lines += [" " * (w + 2) + d for d in doc[1:]]
    return "\n".join(lines)
