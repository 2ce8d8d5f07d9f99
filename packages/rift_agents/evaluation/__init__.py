"""Evaluation: one evaluator for every caller, metrics with bootstrap confidence intervals over
scenario instances, paired comparisons, and the method-comparison report.

* :mod:`~rift_agents.evaluation.evaluator`: :func:`evaluate` (a planner or any callable policy on
  held-out episodes) and :func:`evaluate_routes` (an AV over a route benchmark);
* :mod:`~rift_agents.evaluation.reports`: :class:`EvaluationReport`, :class:`Estimate` and the
  bootstrap (:class:`BootstrapConfig`);
* :mod:`~rift_agents.evaluation.paired`: :func:`paired_difference` of two reports on the same
  episodes, :class:`EpisodeTotals` (the small per-episode record), the table and verdict sentence;
* :mod:`~rift_agents.evaluation.method_comparison` and :mod:`~rift_agents.evaluation.comparison_report`:
  the comparison of the fine-tuning methods over recorded runs, with a verdict per claim of the paper;
* :mod:`~rift_agents.evaluation.plots`: figures of recorded episodes.
"""

from rift_agents.evaluation.evaluator import (
    EVAL_SEED_OFFSET,
    evaluate,
    evaluate_routes,
    evaluation_seeds,
    policy_name,
    route_episodes,
    route_mismatches,
)
from rift_agents.evaluation.paired import (
    EpisodeTotals,
    PairedDifference,
    comparison_table,
    paired_comparison,
    paired_difference,
    totals_difference,
    verdict_sentence,
)
from rift_agents.evaluation.reports import (
    DEFAULT_BOOTSTRAP,
    BootstrapConfig,
    Episode,
    Estimate,
    EvaluationReport,
    episodes_for,
    report_of,
)

__all__ = ["DEFAULT_BOOTSTRAP", "EVAL_SEED_OFFSET", "BootstrapConfig", "Episode", "EpisodeTotals", "Estimate",
           "EvaluationReport", "PairedDifference", "comparison_table", "episodes_for", "evaluate", "evaluate_routes",
           "evaluation_seeds", "paired_comparison", "paired_difference", "policy_name", "report_of",
           "route_episodes", "route_mismatches", "totals_difference", "verdict_sentence"]
