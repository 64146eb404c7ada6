"""``pvq_nodes.results.load(run_dir)``: a run's results as pandas tables in sim time (the notebook entry point;
the tables are :mod:`pvq_nodes.report.results`')."""

from pvq_nodes.report.results import ResultsError, RunResults, load

__all__ = ["ResultsError", "RunResults", "load"]
