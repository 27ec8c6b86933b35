"""Study results as pandas DataFrames: ``moisac.results.load("fig6_power", profile="quick")``.

See `moisac.runner.results` for the columns; `summarize` gives the mean and the Student-t 95%
confidence interval over seeds.
"""

from .runner.results import ci95, curves, eval_curves, load, summarize, to_csv, trajectories

__all__ = ["load", "curves", "eval_curves", "trajectories", "summarize", "ci95", "to_csv"]
