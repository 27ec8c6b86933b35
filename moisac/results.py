"""Study results as pandas DataFrames: ``moisac.results.load("fig6_power", profile="quick")``.

See `moisac.runner.results` for the columns; `summarize` gives the mean and the Student-t 95%
confidence interval over seeds; `fronts` and `pareto_table` are the multi-objective view (objective
vectors, hypervolume and expected utility per method, with what each method cost).
"""

from .runner.results import (ci95, costs, curves, eval_curves, eval_table, fronts, load, pareto_table, summarize,
                             to_csv, trajectories)

__all__ = ["load", "curves", "eval_curves", "eval_table", "trajectories", "fronts", "pareto_table", "costs",
           "summarize", "ci95", "to_csv"]
