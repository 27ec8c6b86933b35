"""moisac: multi-objective optimisation of low-altitude IRS-assisted ISAC.

One physics core (`moisac.physics`, `moisac.scenario`), the paper's MDP as Gymnasium environments
(`moisac/IRSISAC-v0`, `moisac/IRSISAC-MO-v0`, registered on import) and a batched environment
(`moisac.vec.BatchedIRSISACEnv`) that steps K copies in one call.
"""

import gymnasium as _gym

from . import physics
from .scenario import ConfigError, Scenario

__version__ = "0.1.0"
__all__ = ["Scenario", "ConfigError", "physics", "__version__"]

# The MO variant's vector reward is not a float, which Gymnasium's passive checker would warn about
# on every step; MO-Gymnasium's own make() turns that checker off in the same way.
for _id, _entry, _vec, _mo in (
    ("moisac/IRSISAC-v0", "moisac.env:IRSISACEnv", "moisac.vec:BatchedIRSISACEnv", False),
    ("moisac/IRSISAC-MO-v0", "moisac.env:IRSISACMOEnv", "moisac.vec:BatchedIRSISACMOEnv", True),
):
    if _id not in _gym.registry:
        _gym.register(_id, entry_point=_entry, vector_entry_point=_vec, disable_env_checker=_mo)
