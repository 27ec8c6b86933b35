"""The MO environment carries the boundary penalty: the linear scalarisation of its vector reward
[R^U, G', E', -violation] with [zeta1 eta1, zeta2 eta2, zeta3 eta3, PV] is the scalar reward of Eq. 24.

MO-Gymnasium's `LinearReward` is used (mo-gymnasium is in the test extra); without it
the test applies the same scalarisation by hand: ``np.dot(vector_reward, weights)``, which is all
``mo_gymnasium.wrappers.LinearReward.step`` does.
"""

from __future__ import annotations

import numpy as np
import pytest

from moisac import Scenario
from moisac.env import REWARD_DIM, IRSISACEnv, IRSISACMOEnv, scalar_weights
from moisac.vec import BatchedIRSISACEnv, BatchedIRSISACMOEnv

try:  # pragma: no cover - not in the project's venv
    from mo_gymnasium.wrappers import LinearReward
except ImportError:  # pragma: no cover
    LinearReward = None

F32 = np.finfo(np.float32).eps


def _linear(env, weights):
    """step(a) -> (scalarised reward, vector reward) as MO-Gymnasium's LinearReward would give it."""
    if LinearReward is not None:
        wrapped = LinearReward(env, weight=np.asarray(weights, dtype=float))

        def step(a):
            _, r, _, _, info = wrapped.step(a)
            return r, info["vector_reward"] if "vector_reward" in info else None
        return step

    def step(a):
        _, v, _, _, _ = env.step(a)
        return float(np.dot(v, weights)), v
    return step


def _tol(v, w):  # the float32 rounding of the vector's entries, scaled by their weights
    return 4 * F32 * float(np.abs(np.asarray(v, float) * w).sum()) + 1e-12


@pytest.mark.parametrize("over", [
    {},
    {"reward.zeta": [0.2, 0.5, 0.3], "reward.penalty": 20.0, "uav.start": [0, 0]},
    {"reward.eta": [2.0, 0.3, 1.0], "reward.penalty": 0.0, "users.mobility": "random_walk"},
])
def test_linear_reward_equals_the_scalar_reward_with_crossings(over):
    sc = Scenario().with_overrides({"horizon.slots": 40, **over})
    w = scalar_weights(sc)
    assert w.shape == (REWARD_DIM,) and w[3] == sc.reward.penalty
    crossings = 0
    for seed in range(3):
        mo, scalar = IRSISACMOEnv(sc), IRSISACEnv(sc)
        mo.reset(seed=seed)
        scalar.reset(seed=seed)
        step = _linear(mo, w)
        rs = np.random.default_rng(seed)
        for t in range(sc.horizon.slots):
            a = rs.uniform(-1, 1, sc.action_dim).astype(np.float32)
            a[-2] = 1.0  # full speed: from a corner, random yaws cross the boundary often
            r_lin, v = step(a)
            _, r, term, _, info = scalar.step(a)
            if v is not None:
                assert v.dtype == np.float32 and v.shape == (REWARD_DIM,)
                assert mo.reward_space.contains(v)
                assert v[3] == (-1.0 if info["violation"] else 0.0)
                np.testing.assert_array_equal(v[:3], info["vector_reward"].astype(np.float32))
                assert abs(r_lin - r) <= _tol(v, w), (t, r_lin, r)
            else:
                assert abs(r_lin - r) <= 1e-4 * (1 + abs(r))
            assert np.sum(info["reward_terms"]) == pytest.approx(r, rel=1e-12, abs=1e-12)
            crossings += bool(info["violation"])
            assert term == (t == sc.horizon.slots - 1)
    assert crossings >= 3  # the penalty term is exercised


def test_batched_mo_rows_dot_their_weights_are_the_scalar_rewards():
    base = Scenario().with_overrides({"horizon.slots": 30})
    scs = [base, base.with_overrides({"reward.zeta": [0.6, 0.1, 0.3], "reward.penalty": 80.0}),
           base.with_overrides({"reward.penalty": 5.0, "uav.start": [300, 0]})]
    W = np.stack([scalar_weights(s) for s in scs])
    mo, scalar = BatchedIRSISACMOEnv(scs), BatchedIRSISACEnv(scs)
    assert mo.single_reward_space.shape == (REWARD_DIM,) and mo.reward_dim == REWARD_DIM
    mo.reset(seed=[0, 1, 2])
    scalar.reset(seed=[0, 1, 2])
    rs = np.random.default_rng(7)
    crossings = 0
    for t in range(2 * base.horizon.slots + 1):  # two episodes and the NEXT_STEP autoreset between them
        a = rs.uniform(-1, 1, (3, base.action_dim))
        _, v, _, _, info = mo.step(a)
        _, r, _, _, _ = scalar.step(a)
        assert v.shape == (3, REWARD_DIM) and v.dtype == np.float32
        for k in range(3):
            assert abs(float(np.dot(v[k], W[k])) - r[k]) <= _tol(v[k], W[k])
        if "violation" in info:
            crossings += int(np.sum(info["violation"]))
            np.testing.assert_array_equal(v[:, 3], np.where(info["violation"], -1.0, 0.0))
    assert crossings >= 3
