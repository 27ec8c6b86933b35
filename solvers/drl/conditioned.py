"""Weight-conditioned environment: one training covers every reward weight zeta (beyond the paper).

The environment logic lives in `moisac.wrappers` (`ZetaConditionedVecEnv`: the per-copy weight in the
observation, the reward of Eq. 24 with that weight, the "draw" and "fixed" modes, the zeta generators
and their stream); this module keeps the names where the DRL code has always imported them.
"""

from __future__ import annotations

from moisac.wrappers import MODES, ZETA_STREAM, ZetaConditionedVecEnv

__all__ = ["ZetaConditionedVecEnv", "MODES", "ZETA_STREAM"]
