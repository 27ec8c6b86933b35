"""Multi-objective analysis of the (rate, gain_db, energy) objective vectors (issue 6).

See `solvers.pareto.indicators` for the conventions (orientation, shared normalisation, reference point).
"""

from .indicators import (DEFAULT_NORM, DEFAULT_REF, OBJECTIVES, SENSES, Normalisation, expected_utility,
                         front_table, hypervolume, non_dominated, to_minimisation, weights)

__all__ = ["OBJECTIVES", "SENSES", "Normalisation", "DEFAULT_NORM", "DEFAULT_REF", "weights",
           "to_minimisation", "non_dominated", "hypervolume", "expected_utility", "front_table"]
