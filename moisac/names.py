"""Names given on the command line or in a study file (a method, a study, a flag): matched without regard
to case, a misspelt one answered with the closest name (`pick_name`, `UnknownName`). Below both CLI
modules (`moisac.cli`, `moisac.runner.cli`), so neither imports the other back."""

from __future__ import annotations

from typing import Sequence

from .scenario import ConfigError

__all__ = ["UnknownName", "pick_name"]


class UnknownName(ConfigError):
    """A name that is not one of `names` (a method, a study): one line with the closest name first,
    ``--algo: unknown method 'ddgp'; did you mean ddpg?; ...`` (else the names it expects)."""

    def __init__(self, field: str, value: str, names: Sequence[str], what: str, more: str = "",
                 source: str | None = None):
        import difflib

        self.names, self.what, self.more = list(names), what, more
        lower = {n.lower(): n for n in self.names}
        close = difflib.get_close_matches(str(value).lower(), list(lower), n=1, cutoff=0.6)
        self.close = lower[close[0]] if close else None
        super().__init__(field, value, f"a {what}: {', '.join(self.names)}", source)

    def _text(self) -> str:
        where = f"{self.source}: " if self.source else ""
        tail = f"did you mean {self.close}?" if self.close else f"expected one of: {', '.join(self.names)}"
        return f"{where}{self.field}: unknown {self.what} {self.value!r}; {tail}" + (f" ({self.more})" if self.more else "")

    def with_source(self, source: str) -> "UnknownName":
        return UnknownName(self.field, self.value, self.names, self.what, self.more, source)


def pick_name(field: str, value: str, names: Sequence[str], what: str, more: str = "") -> str:
    """`value` as one of `names`, matched without regard to case (``DDPG`` -> ``ddpg``); else UnknownName."""
    if value in names:
        return value
    folded = [n for n in names if n.lower() == str(value).lower()]
    if len(folded) == 1:
        return folded[0]
    raise UnknownName(field, value, names, what, more)
