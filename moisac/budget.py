"""The pre-flight budget: what a run or a study will take, estimated before anything is allocated or
written, and refused in one line when it is more than the machine has.

A caller states its estimate as a function of its inputs (`Estimate`: the inputs by the name the user
typed them under, each with its default, and a function from those values to bytes by part). `check`
compares the estimate with the limit (`--max-memory`, else this machine's physical memory) and, when it
is over, raises a `ConfigError` naming the input that drives it: the one whose reset to its default
takes the most off the estimate. Studies also have a limit on their number of runs (`MAX_RUNS`,
``--max-runs``), counted from the study's lists without expanding them.

The estimates are upper-bound-minded, not exact: each part is counted where the memory is allocated
(networks and optimiser state, replay buffers, a gradient step's batches, the environment's arrays,
the rows a run keeps), so a refusal is a statement of scale ("needs about 37 PB"), not a near miss.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from .scenario import ConfigError, Scenario

__all__ = ["MAX_RUNS", "Estimate", "check", "memory_limit", "check_runs", "machine_memory", "parse_size", "format_bytes",
           "environment_bytes"]

MAX_RUNS = 100_000  # runs in one study (each is a directory of files in the cache): --max-runs
HEADROOM = 0.8  # the share of the machine's memory a run may plan to use (the OS and Python keep the rest)

_UNITS = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "m": 1e6, "mb": 1e6, "g": 1e9, "gb": 1e9, "t": 1e12, "tb": 1e12,
          "kib": 2 ** 10, "mib": 2 ** 20, "gib": 2 ** 30, "tib": 2 ** 40}


def machine_memory() -> int | None:
    """This machine's physical memory in bytes (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def parse_size(text: Any, name: str = "--max-memory") -> int:
    """"24GiB", "512M", "2e9" -> bytes; ConfigError naming `name` for anything else (or <= 0)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", str(text))
    unit = m.group(2).lower() if m else None
    if not m or unit not in _UNITS or not float(m.group(1)) > 0 or not math.isfinite(float(m.group(1))):
        raise ConfigError(name, text, "a memory size > 0 such as 16GiB, 512MB or 2e9 (bytes)")
    return int(float(m.group(1)) * _UNITS[unit])


def format_bytes(n: float) -> str:
    """2.5e10 -> '23.3 GiB' (binary units up to EiB, then powers of ten)."""
    for unit, size in (("EiB", 2 ** 60), ("PiB", 2 ** 50), ("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20),
                       ("KiB", 2 ** 10)):
        if n >= size:
            return f"{n / size:.1f} {unit}" if n < 1024 * 2 ** 60 else f"{n:.2g} B"
    return f"{int(n)} B"


def environment_bytes(scenario: Scenario, K: int) -> float:
    """The batched environment of K copies of `scenario` (`moisac.vec`): per copy, the complex channels
    g (N, M), u (N, L), B (L, M) of the LoS and the slot's draw, their products with W and Theta and the
    positions, in complex128 (16 B), with a factor of 4 for the temporaries of one step."""
    M, N, L = scenario.M, scenario.N, scenario.L
    return 4.0 * K * 16 * 2 * (N * M + N * L + L * M + M * M + N * N + 3 * (N + 2))


@dataclass(frozen=True)
class Estimate:
    """An estimate as a function of its inputs.

    inputs    {name as the user typed it ("--seeds", "hp.hidden", "scenario.bs.antennas"): its value}
    defaults  {the same names: the value a default run has}; an input without one is never the driver
    parts     values -> {part ("replay buffers", "networks and optimiser state", ...): bytes}
    what      what is estimated ("the run", "job 3 of 7 (ddpg x 16)"), for the message
    """

    inputs: Mapping[str, Any]
    defaults: Mapping[str, Any]
    parts: Callable[[Mapping[str, Any]], Mapping[str, float]]
    what: str = "the run"

    def total(self, values: Mapping[str, Any] | None = None) -> float:
        return float(sum(self.parts(dict(values if values is not None else self.inputs)).values()))

    def driver(self) -> str | None:
        """The input whose reset to its default takes the most off the total (None if none differs)."""
        total, best, name = self.total(), 0.0, None
        for k, v in self.inputs.items():
            if k in self.defaults and self.defaults[k] != v:
                cut = total - self.total({**self.inputs, k: self.defaults[k]})
                if cut > best:
                    best, name = cut, k
        return name


def memory_limit(max_memory: int | None = None) -> tuple[float | None, str]:
    """(the limit in bytes, how it was set): `max_memory`, else `HEADROOM` of this machine (None: unknown)."""
    if max_memory is not None:
        return float(max_memory), f"--max-memory {format_bytes(max_memory)}"
    have = machine_memory()
    if have is None:
        return None, ""
    return HEADROOM * have, f"{HEADROOM:.0%} of this machine's {format_bytes(have)}; --max-memory sets another limit"


def check(est: Estimate, max_memory: int | None = None) -> float:
    """The estimate's total in bytes; ConfigError naming its driver when it is over the limit."""
    total = est.total()
    limit, says = memory_limit(max_memory)
    if limit is None or total <= limit:
        return total
    parts = est.parts(dict(est.inputs))
    big = max(parts, key=parts.get)
    name = est.driver()
    need = (f"{est.what} to fit in memory: it needs about {format_bytes(total)} ({big} "
            f"{format_bytes(parts[big])}), more than {format_bytes(limit)} ({says})")
    if name is not None:
        raise ConfigError(name, est.inputs[name], need)
    if max_memory is not None:  # nothing set beyond the defaults: the limit is what is too small
        raise ConfigError("--max-memory", format_bytes(max_memory), f"at least {format_bytes(total)}, what "
                                                                    f"{est.what} needs ({big} {format_bytes(parts[big])})")
    raise ConfigError(big, format_bytes(parts[big]), need)


def check_runs(n_runs: int, factors: Mapping[str, int], max_runs: int | None = None) -> int:
    """`n_runs` (the product of `factors`: {"methods": 2, "sweep": 1, "seeds": 1000000}) against
    `max_runs` (default `MAX_RUNS`); ConfigError naming the largest factor when over."""
    limit = MAX_RUNS if max_runs is None else int(max_runs)
    if n_runs <= limit:
        return n_runs
    name = max(factors, key=factors.get)
    how = " x ".join(f"{v} {'sweep points' if k == 'sweep' else k}" for k, v in factors.items())
    raise ConfigError(name, factors[name], f"at most {limit} runs per study (--max-runs sets another limit): "
                                           f"{how} = {n_runs} runs")
