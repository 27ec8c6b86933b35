"""Names given on the command line or in a study file (a method, a study, a flag): matched without regard
to case, a misspelt one answered with the closest name (`pick_name`, `UnknownName`). Below both CLI
modules (`moisac.cli`, `moisac.runner.cli`), so neither imports the other back."""

from __future__ import annotations

from typing import Sequence

from .scenario import ConfigError, UnknownName  # UnknownName lives beside ConfigError (no import cycle)

__all__ = ["UnknownName", "pick_name"]


def pick_name(field: str, value: str, names: Sequence[str], what: str, more: str = "") -> str:
    """`value` as one of `names`, matched without regard to case (``DDPG`` -> ``ddpg``); else UnknownName."""
    if value in names:
        return value
    folded = [n for n in names if n.lower() == str(value).lower()]
    if len(folded) == 1:
        return folded[0]
    raise UnknownName(field, value, names, what, more)
