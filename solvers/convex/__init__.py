"""Per-slot convex baselines (issue 4): SDR and alternating optimisation with cvxpy and Clarabel.

Modules (each problem stated once, in its module docstring):

* `slot`: one slot's channels and the slot objective f = zeta1 eta1 R^U + zeta2 eta2 10 log10 G.
* `bs_step`: SDR over R_n = w_n w_n^H for fixed theta (max G s.t. SINR and power), rank-one extraction.
* `irs_step`: SDR over V = [v; 1][v; 1]^H (for checking) and the fast element-wise updates of theta.
* `closed_forms`: the sensing optimum, MRT, zero-forcing, WMMSE, water-filling.
* `ao`: AO for the epsilon-constraint problems, the sum-rate AO, the trade-off sweep of a slot.
* `bounds`: per-slot sensing optimum and sum-rate upper bound over an episode.
* `trajectories`: the `ao-hover` and `ao-greedy` episodes on the real environment (`run_episode`).
* `bench`: ``run()`` prints milliseconds per slot of each step.
"""

from .slot import Slot, SlotWeights, slot_from_scenario

__all__ = ["Slot", "SlotWeights", "slot_from_scenario"]
