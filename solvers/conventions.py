"""Conventions every solver family shares: the one home of the evaluation seeds and the metric names.

Nothing here computes anything; it names what the families agree on, so that a number from one
family can be put beside a number from another. `solvers.api` re-exports these for the study runner.
"""

from __future__ import annotations

__all__ = ["EVAL_SEED_BASE", "eval_seed", "METRICS", "EVAL_FIELDS", "EPISODE_FIELDS"]

EVAL_SEED_BASE = 1_000_003  # a prime, far from the training seeds 0, 1, 2, ...


def eval_seed(seed: int, e: int) -> int:
    """Environment seed of evaluation episode ``e`` of the agent (or run) with seed ``seed``.

    Every method is evaluated on the same fresh episodes: ``1_000_003 + 1000 seed + e``."""
    return EVAL_SEED_BASE + 1000 * int(seed) + int(e)


# The metrics of one evaluation row (means over its evaluation episodes; penalties: per episode).
METRICS: tuple[str, ...] = ("return", "rate", "gain_db", "energy", "penalties", "rate_bound", "gain_bound_db")
# The columns of an evaluation row and of a training-episode row (eval.csv, episodes.csv).
EVAL_FIELDS: tuple[str, ...] = ("episode", "agent", "seed") + METRICS
EPISODE_FIELDS: tuple[str, ...] = ("episode", "agent", "seed", "return", "rate", "gain_db", "energy", "penalties",
                                   "critic_loss", "actor_loss")
