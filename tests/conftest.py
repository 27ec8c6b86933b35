"""Suite-wide setup: compile the numba kernels once, before pytest-xdist starts its workers.

`moisac.kernels` caches its compiled code on disk. On a fresh clone every worker would otherwise
compile the same functions at the same moment and write the same cache files; compiling them once in
the controlling process first means the workers only load them.
"""

from __future__ import annotations


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller has compiled them
        return
    import numpy as np

    from moisac import Scenario, physics
    from moisac.mdp import BatchMDP, move_uav

    sc = Scenario()
    m = BatchMDP([sc, sc], draw_ahead=True)
    m.reset()
    m.step(np.zeros((2, sc.action_dim)))
    physics.slot_objectives(sc, np.array([50.0, 60.0, 40.0]), np.random.default_rng(0), np.zeros(sc.L),
                            np.ones((sc.M, sc.N), dtype=complex))
    move_uav(np.array([10.0, 10.0, 40.0]), np.array([1.0]), np.array([0.0]), sc)
