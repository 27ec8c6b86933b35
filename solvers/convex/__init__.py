"""Per-slot convex baselines (beyond the paper): SDR and alternating optimisation with cvxpy and Clarabel.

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

from .ao import TradeOff, ao_gain, ao_sum_rate, ao_weighted, tradeoff
from .bounds import episode_bounds, episode_draws, sensing_bound, sum_rate_bound, sum_rate_bound_slot
from .bs_step import BSResult, bs_sdr
from .closed_forms import mrt, sensing_closed_form, water_filling, wmmse, zero_forcing
from .irs_step import IRSResult, irs_elementwise_gain, irs_elementwise_weighted, irs_sdr
from .slot import Slot, SlotWeights, slot_from_scenario
from .trajectories import FLIGHTS, EpisodeConfig, run_episode

__all__ = [
    "Slot", "SlotWeights", "slot_from_scenario",
    "BSResult", "bs_sdr", "IRSResult", "irs_sdr", "irs_elementwise_gain", "irs_elementwise_weighted",
    "sensing_closed_form", "mrt", "zero_forcing", "wmmse", "water_filling",
    "ao_gain", "ao_sum_rate", "ao_weighted", "tradeoff", "TradeOff",
    "sensing_bound", "sum_rate_bound", "sum_rate_bound_slot", "episode_draws", "episode_bounds",
    "FLIGHTS", "EpisodeConfig", "run_episode",
]
