"""moisac: multi-objective optimisation of low-altitude IRS-assisted ISAC.

One physics core (`moisac.physics`, `moisac.scenario`), the paper's MDP as Gymnasium environments
(`moisac/IRSISAC-v0`, `moisac/IRSISAC-MO-v0`, registered on import of moisac or of any of its modules;
``gymnasium.make("moisac:moisac/IRSISAC-v0")`` imports it first) and a batched environment
(`moisac.vec.BatchedIRSISACEnv`) that steps K copies in one call.

For notebooks (`moisac.notebook`, imported on first use, so ``import moisac`` stays light):
``moisac.make_env(...)``, ``moisac.train(...)`` (a `TrainResult` with DataFrames of its curves) and
``moisac.load_results(study, profile)`` (docs/api.md).
"""

import importlib as _importlib

import gymnasium as _gym

from . import physics
from .scenario import ConfigError, Scenario

__version__ = "0.1.0"
__all__ = ["Scenario", "ConfigError", "physics", "__version__", "make_env", "train", "TrainResult", "load_results"]

# Forwarded to the notebook API on first use, by name (not an import statement: the core's code, which
# every cache key hashes, does not pull in the application layer).
_NOTEBOOK = ("make_env", "train", "TrainResult", "load_results", "NoResults")


def __getattr__(name: str):
    if name in _NOTEBOOK:
        return getattr(_importlib.import_module("moisac.notebook"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_NOTEBOOK))

# The MO variant's vector reward is not a float, which Gymnasium's passive checker would warn about
# on every step; MO-Gymnasium's own make() turns that checker off in the same way.
for _id, _entry, _vec, _mo in (
    ("moisac/IRSISAC-v0", "moisac.env:IRSISACEnv", "moisac.vec:BatchedIRSISACEnv", False),
    ("moisac/IRSISAC-MO-v0", "moisac.env:IRSISACMOEnv", "moisac.vec:BatchedIRSISACMOEnv", True),
):
    if _id not in _gym.registry:
        _gym.register(_id, entry_point=_entry, vector_entry_point=_vec, disable_env_checker=_mo)
