"""Multi-objective analysis of the (rate, gain_db, energy) objective vectors (beyond the paper).

See `solvers.pareto.indicators` for the conventions (orientation, shared normalisation, reference point)
and `solvers.pareto.reference` for the NSGA-II/III reference front (imported on first use: it pulls in
the convex solvers).
"""

from .indicators import (DEFAULT_NORM, DEFAULT_REF, OBJECTIVES, SENSES, Normalisation, expected_utility,
                         front_table, hypervolume, non_dominated, to_minimisation, weights)

_REFERENCE = ("ReferenceConfig", "EpisodeProblem", "reference_front")

__all__ = ["OBJECTIVES", "SENSES", "Normalisation", "DEFAULT_NORM", "DEFAULT_REF", "weights",
           "to_minimisation", "non_dominated", "hypervolume", "expected_utility", "front_table", *_REFERENCE]


def __getattr__(name):
    if name in _REFERENCE:
        from . import reference

        return getattr(reference, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
