"""Pareto indicators for moisac's three objectives, built on pymoo.

Objective convention
--------------------
A result (one method, one run) is the vector ``(rate, gain_db, energy)``: average rate [bit/s/Hz] and
average beampattern gain [dB] are **maximised**, average energy [J/slot] is **minimised**.  Arrays in
this "natural" orientation are called ``F`` below (shape ``(n, 3)``).  pymoo minimises everything, so
``to_minimisation(F) = (-rate, -gain_db, energy)``.

Shared normalisation (choice)
-----------------------------
Every method is measured in the same normalised space, so that hypervolumes are comparable across
methods, studies and seeds.  ``Normalisation(ideal, nadir)`` takes the ideal (best) and nadir (worst)
value of each objective *in natural units* and maps the minimisation form affinely to [0, 1]:
0 is the ideal, 1 the nadir, for every objective.  The default bounds are fixed physical ranges, not
data-dependent ones (a data-dependent normalisation would move when a method is added):

================  =========  ========  ===============================================
objective         ideal      nadir     why (choice)
================  =========  ========  ===============================================
rate [bit/s/Hz]   12         0         0 = no service; 12 is above any rate reached
gain_db [dB]      -25        -110      range of the average beampattern gain seen
energy [J/slot]   125        360       about hover power to full-speed propulsion power
================  =========  ========  ===============================================

They are overridable: pass another ``Normalisation`` as ``norm=``.

Reference point (choice)
------------------------
``DEFAULT_REF = (1.1, 1.1, 1.1)`` in normalised space, i.e. 10 % beyond the nadir, the usual margin so
that points on the nadir boundary still contribute.  Points not strictly better than the reference in
every objective contribute nothing (pymoo's HV ignores them).  The hypervolume of the whole normalised
box is ``1.1 ** 3 = 1.331``.

Expected utility
----------------
``expected_utility(F, W)`` is the expected utility metric (EUM) of Zintgraf et al. (2015,
"Quality assessment of MORL algorithms: a utility-based approach"): for linear utilities
``u_w(f) = w . (1 - n(f))`` with ``n`` the normalised minimisation form (so each term is a utility in
[0, 1], 1 best), ``EU = mean_w max_{f in F} u_w(f)``.  With ``W = weights(p)`` the weights are the
das-dennis zeta sweep.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd
from pymoo.indicators.hv import HV
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting
from pymoo.util.ref_dirs import get_reference_directions

OBJECTIVES = ("rate", "gain_db", "energy")
SENSES = (1.0, 1.0, -1.0)  # +1 maximised, -1 minimised (natural orientation)


def weights(n_partitions: int, n_obj: int = 3) -> np.ndarray:
    """Das-dennis weight vectors on the simplex (the zeta sweep): ``C(p + m - 1, m - 1)`` rows of
    ``n_obj`` non-negative weights summing to 1 (``(p+1)(p+2)/2`` for three objectives)."""
    if n_partitions < 1:
        raise ValueError("n_partitions must be >= 1")
    return np.asarray(get_reference_directions("das-dennis", n_obj, n_partitions=n_partitions), float)


def _as2d(F) -> np.ndarray:
    F = np.asarray(F, dtype=float)
    if F.ndim == 1:
        F = F[None, :]
    if F.ndim != 2:
        raise ValueError(f"expected an (n, m) array, got shape {F.shape}")
    return F


def _senses(m: int, senses: Sequence[float] | None) -> np.ndarray:
    s = np.asarray(SENSES if senses is None else senses, float)
    if s.shape != (m,):
        raise ValueError(f"{m} objectives but {len(s)} senses")
    return s


def to_minimisation(F, senses: Sequence[float] | None = None) -> np.ndarray:
    """Natural orientation -> minimisation form: maximised objectives negated
    (default ``(rate, gain_db, energy) -> (-rate, -gain_db, energy)``)."""
    F = _as2d(F)
    return -F * _senses(F.shape[1], senses)


def non_dominated(F, senses: Sequence[float] | None = None) -> np.ndarray:
    """Boolean mask of the non-dominated rows of ``F`` (natural orientation), by pymoo's
    NonDominatedSorting on the minimisation form.  Duplicated points do not dominate each other, so
    every copy of a non-dominated point is kept.  Rows with a NaN are never non-dominated."""
    F = _as2d(F)
    mask = np.zeros(len(F), bool)
    ok = np.flatnonzero(np.isfinite(F).all(axis=1))
    if len(ok) == 0:
        return mask
    front = NonDominatedSorting().do(to_minimisation(F[ok], senses), only_non_dominated_front=True)
    mask[ok[np.asarray(front, int)]] = True
    return mask


@dataclass(frozen=True)
class Normalisation:
    """Affine map of the natural objectives to the normalised minimisation form: ``ideal -> 0``,
    ``nadir -> 1`` for each objective.  ``ideal`` and ``nadir`` are in natural units (for a maximised
    objective ideal > nadir, for a minimised one ideal < nadir)."""

    ideal: tuple[float, ...]
    nadir: tuple[float, ...]

    def __post_init__(self):
        i, n = np.asarray(self.ideal, float), np.asarray(self.nadir, float)
        if i.shape != n.shape or i.ndim != 1:
            raise ValueError("ideal and nadir must be 1-D of the same length")
        if np.any(i == n):
            raise ValueError("ideal and nadir must differ in every objective")

    def __call__(self, F) -> np.ndarray:
        """Natural orientation -> normalised minimisation form (0 ideal, 1 nadir; values outside
        [0, 1] for points outside the bounds, no clipping)."""
        F = _as2d(F)
        i, n = np.asarray(self.ideal, float), np.asarray(self.nadir, float)
        if F.shape[1] != len(i):
            raise ValueError(f"{F.shape[1]} objectives but the normalisation has {len(i)}")
        return (F - i) / (n - i)

    normalise = __call__

    def inverse(self, Z) -> np.ndarray:
        """Normalised minimisation form -> natural orientation."""
        Z = _as2d(Z)
        i, n = np.asarray(self.ideal, float), np.asarray(self.nadir, float)
        return i + Z * (n - i)


# (choice) physical bounds, see the module docstring: rate [0, 12] bit/s/Hz, gain_db [-110, -25] dB,
# energy [125, 360] J/slot.
DEFAULT_NORM = Normalisation(ideal=(12.0, -25.0, 125.0), nadir=(0.0, -110.0, 360.0))
DEFAULT_REF = (1.1, 1.1, 1.1)  # (choice) in normalised space, 10 % beyond the nadir


def hypervolume(F, norm: Normalisation | None = DEFAULT_NORM, ref: Sequence[float] | None = None) -> float:
    """Hypervolume (pymoo HV) of the points ``F`` (natural orientation) in the normalised
    minimisation form, against ``ref`` (default ``DEFAULT_REF``, in normalised space).  With
    ``norm=None`` the points are taken as already in minimisation form (no negation, no scaling) and
    ``ref`` is required.  Rows with a NaN and points not strictly better than ``ref`` are ignored; an
    empty set has volume 0."""
    F = _as2d(F)
    if norm is None:
        if ref is None:
            raise ValueError("ref is required with norm=None")
        Z = F
    else:
        Z = norm(F)
    ref = np.asarray(DEFAULT_REF[: Z.shape[1]] if ref is None else ref, float)
    Z = Z[np.isfinite(Z).all(axis=1)]
    Z = Z[(Z < ref).all(axis=1)]
    if len(Z) == 0:
        return 0.0
    return float(HV(ref_point=ref)(Z))


def expected_utility(F, weight_set, norm: Normalisation = DEFAULT_NORM) -> float:
    """Expected utility (Zintgraf et al. 2015) of the points ``F`` (natural orientation) over the
    linear utilities of ``weight_set`` (rows, e.g. ``weights(4)``):
    ``mean_w max_f  w . (1 - norm(f))``.  Rows of F with a NaN are ignored; NaN for an empty set."""
    Z = norm(F)
    Z = Z[np.isfinite(Z).all(axis=1)]
    W = _as2d(weight_set)
    if len(Z) == 0:
        return float("nan")
    if W.shape[1] != Z.shape[1]:
        raise ValueError(f"weights have {W.shape[1]} components, points {Z.shape[1]}")
    U = (1.0 - Z) @ W.T  # (points, weights)
    return float(U.max(axis=0).mean())


def best_for_weight(F, zeta, norm: Normalisation = DEFAULT_NORM) -> int:
    """Index of the row of ``F`` (natural orientation) that a decision maker with importance weights
    ``zeta`` picks: the maximiser of the linear utility ``zeta . (1 - norm(f))`` (the utility of
    `expected_utility`).  Rows with a NaN are never picked; ValueError when every row has one."""
    Z = norm(F)
    ok = np.isfinite(Z).all(axis=1)
    if not ok.any():
        raise ValueError("no finite row to pick from")
    w = np.asarray(zeta, float)
    if w.shape != (Z.shape[1],):
        raise ValueError(f"zeta has {w.size} components, points {Z.shape[1]}")
    u = np.where(ok, (1.0 - np.where(ok[:, None], Z, 0.0)) @ w, -np.inf)
    return int(np.argmax(u))


def front_table(df: pd.DataFrame, by: str = "method", norm: Normalisation = DEFAULT_NORM,
                ref: Sequence[float] | None = None, n_partitions: int = 4) -> pd.DataFrame:
    """Per group of ``by`` (default: method) of a run-level DataFrame with columns rate, gain_db,
    energy (the shape of ``moisac.runner.results.load``; one point per run, rows with a NaN metric dropped):
    n_points, n_nondominated (within the group), hypervolume and expected utility over
    ``weights(n_partitions)`` (default 4, 15 weights), all in the shared normalisation."""
    missing = [c for c in (by, *OBJECTIVES) if c not in df.columns]
    if missing:
        raise KeyError(f"missing columns: {missing}")
    W = weights(n_partitions, len(OBJECTIVES))
    rows = []
    for key, g in df.groupby(by, sort=True):
        F = g[list(OBJECTIVES)].to_numpy(float)
        F = F[np.isfinite(F).all(axis=1)]
        rows.append({by: key, "n_points": len(F), "n_nondominated": int(non_dominated(F).sum()),
                     "hypervolume": hypervolume(F, norm, ref), "expected_utility": expected_utility(F, W, norm)})
    return pd.DataFrame(rows, columns=[by, "n_points", "n_nondominated", "hypervolume", "expected_utility"])
