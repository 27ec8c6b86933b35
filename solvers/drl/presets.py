"""Named DRL methods as (hyperparameter, scenario, TrainSpec) overrides: a view of the method registry.

Every DRL method is one record in `solvers.api.REGISTRY` (its table of presets is there): its
`Method.settings` are the HParams switches, `Method.scenario` the scenario overrides (comm-only's
zeta) and `Method.extra` the TrainSpec fields (the hybrids' action_mode, gdmddpg-cond's conditioning).
`preset(name)` reads them, so a method registered there (a test's toy preset too) is a preset here.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "preset"]


def _drl() -> dict[str, Any]:
    from solvers import api

    return {n: m for n, m in api.REGISTRY.items() if m.trains and m.options is api.HP}


def preset(name: str) -> dict[str, dict[str, Any]]:
    """{"hp": {...}, "scenario": {...}, "spec": {...}} of a named method; KeyError lists the names."""
    drl = _drl()
    if name not in drl:
        raise KeyError(f"unknown method {name!r}: expected one of {sorted(drl)}")
    return drl[name].preset()


def __getattr__(name: str) -> Any:
    if name == "PRESETS":  # {name: preset}, as registered now
        return {n: m.preset() for n, m in _drl().items()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
