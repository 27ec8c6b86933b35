"""Pareto indicators (solvers.pareto): hand-computed hypervolumes, dominance filter, das-dennis counts,
normalisation, expected utility, front_table."""

import math

import numpy as np
import pandas as pd
import pytest

from solvers.pareto import (DEFAULT_NORM, DEFAULT_REF, Normalisation, expected_utility, front_table,
                            hypervolume, non_dominated, to_minimisation, weights)

MIN2 = (-1.0, -1.0)  # 2-D senses: both minimised (the arrays are already in minimisation form)
MIN3 = (-1.0, -1.0, -1.0)


# --- hypervolume, hand-computed (norm=None: points already in minimisation form) -------------------

def test_hv_single_point_2d_and_3d():
    assert hypervolume([[0.2, 0.5]], norm=None, ref=(1, 1)) == pytest.approx(0.8 * 0.5)
    assert hypervolume([[0.1, 0.2, 0.3]], norm=None, ref=(1, 1, 1)) == pytest.approx(0.9 * 0.8 * 0.7)


def test_hv_two_points_2d():
    # boxes [0.2,1]x[0.6,1] = 0.32 and [0.5,1]x[0.3,1] = 0.35, overlap [0.5,1]x[0.6,1] = 0.2 -> 0.47
    assert hypervolume([[0.2, 0.6], [0.5, 0.3]], norm=None, ref=(1, 1)) == pytest.approx(0.47)


def test_hv_three_points_3d_inclusion_exclusion():
    P = np.array([[0.0, 0.5, 0.5], [0.5, 0.0, 0.5], [0.5, 0.5, 0.0]])
    # each box is 1*0.5*0.5 = 0.25; each pairwise intersection (max coords) e.g. (0.5,0.5,0.5) -> 0.125;
    # the triple intersection is also (0.5,0.5,0.5) -> 0.125: 3*0.25 - 3*0.125 + 0.125 = 0.5
    assert hypervolume(P, norm=None, ref=(1, 1, 1)) == pytest.approx(0.5)
    # a dominated point and a duplicate add nothing
    P2 = np.vstack([P, [[0.6, 0.6, 0.6]], P[:1]])
    assert hypervolume(P2, norm=None, ref=(1, 1, 1)) == pytest.approx(0.5)


def test_hv_points_beyond_reference_and_empty():
    assert hypervolume([[1.2, 0.0]], norm=None, ref=(1, 1)) == 0.0
    assert hypervolume([[1.0, 0.0]], norm=None, ref=(1, 1)) == 0.0  # on the boundary: zero volume
    assert hypervolume([[1.2, 0.0], [0.5, 0.5]], norm=None, ref=(1, 1)) == pytest.approx(0.25)
    assert hypervolume(np.empty((0, 3))) == 0.0


def test_hv_default_normalisation_natural_units():
    # the midpoint of every default bound is 0.5 normalised -> (1.1 - 0.5)^3
    mid = [[6.0, -67.5, 242.5]]
    assert hypervolume(mid) == pytest.approx(0.6 ** 3)
    # the ideal point fills the whole box up to the reference
    assert hypervolume([DEFAULT_NORM.ideal]) == pytest.approx(math.prod(DEFAULT_REF))
    # more rate, more gain or less energy -> larger hypervolume (orientation)
    assert hypervolume([[7.0, -67.5, 242.5]]) > hypervolume(mid)
    assert hypervolume([[6.0, -60.0, 242.5]]) > hypervolume(mid)
    assert hypervolume([[6.0, -67.5, 200.0]]) > hypervolume(mid)


# --- dominance filter ---------------------------------------------------------------------------

def test_non_dominated_dominated_point_natural_orientation():
    # (rate, gain, energy): B has less rate, less gain, more energy than A -> dominated
    F = [[5.0, -50.0, 200.0], [4.0, -60.0, 210.0], [6.0, -70.0, 200.0]]
    assert non_dominated(F).tolist() == [True, False, True]


def test_non_dominated_duplicates_all_kept():
    F = [[5.0, -50.0, 200.0], [5.0, -50.0, 200.0], [1.0, -90.0, 300.0]]
    assert non_dominated(F).tolist() == [True, True, False]


def test_non_dominated_mutually_non_dominated():
    F = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.5, 0.5, -0.5]]
    assert non_dominated(F).all()
    # weakly dominated (equal in two, worse in one) is dominated
    assert non_dominated([[1.0, 1.0, 1.0], [1.0, 1.0, 2.0]]).tolist() == [True, False]
    # 2-D, explicit senses
    assert non_dominated([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0]], senses=MIN2).tolist() == [True, True, False]


def test_non_dominated_nan_rows_excluded():
    assert non_dominated([[1.0, 1.0, 1.0], [np.nan, 9.0, 0.0]]).tolist() == [True, False]


def test_to_minimisation():
    assert to_minimisation([[3.0, -40.0, 200.0]]).tolist() == [[-3.0, 40.0, 200.0]]


# --- das-dennis -----------------------------------------------------------------------------------

@pytest.mark.parametrize("p", [1, 2, 4, 6, 12])
def test_das_dennis_counts(p):
    W = weights(p)
    assert W.shape == ((p + 1) * (p + 2) // 2, 3)
    assert np.allclose(W.sum(axis=1), 1.0) and (W >= 0).all()
    assert np.allclose(W * p, np.round(W * p))  # grid of step 1/p
    assert len(np.unique(np.round(W * p).astype(int), axis=0)) == len(W)
    assert weights(p, 2).shape == (p + 1, 2)


# --- normalisation --------------------------------------------------------------------------------

def test_normalisation_round_trip_and_orientation():
    rng = np.random.default_rng(0)
    F = np.column_stack([rng.uniform(0, 12, 20), rng.uniform(-110, -25, 20), rng.uniform(125, 360, 20)])
    Z = DEFAULT_NORM(F)
    assert np.allclose(DEFAULT_NORM.inverse(Z), F)
    assert (Z >= 0).all() and (Z <= 1).all()
    assert np.allclose(DEFAULT_NORM([DEFAULT_NORM.ideal]), 0) and np.allclose(DEFAULT_NORM([DEFAULT_NORM.nadir]), 1)
    lo, hi = DEFAULT_NORM([[2.0, -80.0, 300.0], [8.0, -40.0, 150.0]])
    assert (hi < lo).all()  # higher rate, higher gain, lower energy -> lower normalised value
    assert DEFAULT_NORM([[12.0, -25.0, 125.0]]).tolist() == [[0.0, 0.0, 0.0]]
    with pytest.raises(ValueError):
        Normalisation((1.0, 2.0), (1.0, 3.0))


def test_custom_normalisation_changes_hv():
    norm = Normalisation(ideal=(10.0, -30.0, 100.0), nadir=(0.0, -100.0, 400.0))
    assert hypervolume([[5.0, -65.0, 250.0]], norm=norm) == pytest.approx(0.6 ** 3)


# --- expected utility -----------------------------------------------------------------------------

def test_expected_utility_hand_example():
    norm = Normalisation(ideal=(1.0, 1.0), nadir=(0.0, 0.0))  # two maximised objectives in [0, 1]
    F = [[1.0, 0.0], [0.0, 1.0], [0.4, 0.4]]  # utilities 1 - Z = F
    W = [[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]]
    # w=(1,0): max(1, 0, .4) = 1; w=(.5,.5): max(.5, .5, .4) = .5; w=(0,1): 1 -> mean 2.5/3
    assert expected_utility(F, W, norm) == pytest.approx(2.5 / 3)
    # adding (0.6, 0.6) raises the middle weight to 0.6
    assert expected_utility(F + [[0.6, 0.6]], W, norm) == pytest.approx(2.6 / 3)
    assert expected_utility([DEFAULT_NORM.ideal], weights(4)) == pytest.approx(1.0)
    assert expected_utility([DEFAULT_NORM.nadir], weights(4)) == pytest.approx(0.0)


# --- front_table ----------------------------------------------------------------------------------

def test_front_table_toy():
    df = pd.DataFrame({
        "method": ["a", "a", "a", "b", "b"],
        "seed": [0, 1, 2, 0, 1],
        "rate": [6.0, 6.0, 3.0, 6.0, np.nan],
        "gain_db": [-67.5, -67.5, -90.0, -67.5, -30.0],
        "energy": [242.5, 242.5, 300.0, 242.5, 130.0],
    })
    t = front_table(df).set_index("method")
    assert list(t.columns) == ["n_points", "n_nondominated", "hypervolume", "expected_utility"]
    assert t.loc["a", "n_points"] == 3 and t.loc["a", "n_nondominated"] == 2  # duplicate kept, (3,...) dominated
    assert t.loc["b", "n_points"] == 1 and t.loc["b", "n_nondominated"] == 1  # NaN row dropped
    assert t.loc["a", "hypervolume"] == pytest.approx(0.6 ** 3)
    assert t.loc["b", "hypervolume"] == pytest.approx(0.6 ** 3)
    assert t.loc["a", "expected_utility"] == pytest.approx(0.5)
    with pytest.raises(KeyError):
        front_table(df.drop(columns="energy"))


def test_best_for_weight_picks_the_linear_utility_maximiser():
    from solvers.pareto.indicators import best_for_weight

    # normalised points: A best in rate, B best in gain, C best in energy, D in the middle
    Z = np.array([[0.0, 0.9, 0.9], [0.9, 0.0, 0.9], [0.9, 0.9, 0.0], [0.4, 0.4, 0.4]])
    F = DEFAULT_NORM.inverse(Z)
    assert best_for_weight(F, (1, 0, 0)) == 0
    assert best_for_weight(F, (0, 1, 0)) == 1
    assert best_for_weight(F, (0, 0, 1)) == 2
    assert best_for_weight(F, (1 / 3, 1 / 3, 1 / 3)) == 3  # utility 0.6 against 0.4
    F[3, 0] = np.nan
    assert best_for_weight(F, (1 / 3, 1 / 3, 1 / 3)) in (0, 1, 2)
    with pytest.raises(ValueError):
        best_for_weight(np.full((2, 3), np.nan), (1, 0, 0))
