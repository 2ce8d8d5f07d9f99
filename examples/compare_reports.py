"""Paired comparison of two CBV policies evaluated on the same seeds.

Reads two reports written by ``examples/evaluate.py --report PATH`` (the per-episode records of every
episode), and prints, for each metric, both policies' means with their 95 % bootstrap intervals and the
paired difference ``a - b`` (:func:`rift_agents.evaluation.paired_difference`: each resample draws the
same episodes for both, stratified by scenario), marked ``*`` where its interval excludes 0; then the
same per scenario. ``--output`` writes everything as JSON (small: no records).

    python examples/evaluate.py --scenario mixed --episodes 40 --policy rift_agents.agent:ScenariosAgent \\
        --workers 1 --threads 1 --quiet --report outputs/a.json
    python examples/evaluate.py --scenario mixed --episodes 40 --policy rift_agents.agent:PlannerAgent \\
        --workers 1 --threads 1 --quiet --report outputs/b.json
    python examples/compare_reports.py outputs/a.json outputs/b.json --labels five-scenario default \\
        --output docs/data/planner_scenarios_200.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

KEYS = ("ORR", "CPK", "HA", "A-Lim", "2D-TTC", "ACT", "S-WD", "S-SW", "A-SW", "RP", "UCR", "Collisions", "BR", "DS")
"""The metrics compared, where both reports have them."""


def _cell(estimate) -> str:
    return f"{estimate.mean:.3g} [{estimate.ci_low:.3g}, {estimate.ci_high:.3g}]"


def compare(path_a: str | Path, path_b: str | Path, labels: tuple[str, str] = ("a", "b"),
            keys: tuple[str, ...] = KEYS) -> dict[str, Any]:
    """The comparison of the module docstring as plain values (and printed as markdown tables)."""
    from rift_agents.evaluation import EvaluationReport, paired_difference

    a, b = EvaluationReport.load(path_a), EvaluationReport.load(path_b)
    keys = tuple(k for k in keys if k in a.metrics and k in b.metrics)
    diff = paired_difference(a, b, keys)
    la, lb = labels
    print(f"{len(diff.episodes)} paired episodes over {sorted({e.scenario for e in diff.episodes})}\n")
    print(f"| metric | {la} | {lb} | {la} - {lb} |")
    print("|---|---|---|---|")
    for k in keys:
        mark = " *" if diff.metrics[k].excludes_zero else ""
        print(f"| {k} | {_cell(a.metrics[k])} | {_cell(b.metrics[k])} | {_cell(diff.metrics[k])}{mark} |")
    for scenario in sorted(diff.per_scenario):
        print(f"\n{scenario}:\n")
        print(f"| metric | {la} | {lb} | {la} - {lb} |")
        print("|---|---|---|---|")
        for k in keys:
            d = diff.per_scenario[scenario][k]
            print(f"| {k} | {_cell(a.per_scenario[scenario][k])} | {_cell(b.per_scenario[scenario][k])} "
                  f"| {_cell(d)}{' *' if d.excludes_zero else ''} |")
    return {"labels": list(labels), "reports": [str(path_a), str(path_b)], "episodes": len(diff.episodes),
            "scenarios": sorted({e.scenario for e in diff.episodes}),
            "metrics": {k: {la: a.metrics[k].to_dict(), lb: b.metrics[k].to_dict(),
                            "difference": diff.metrics[k].to_dict()} for k in keys},
            "per_scenario": {s: {k: {la: a.per_scenario[s][k].to_dict(), lb: b.per_scenario[s][k].to_dict(),
                                     "difference": diff.per_scenario[s][k].to_dict()} for k in keys}
                             for s in sorted(diff.per_scenario)},
            "significant": diff.significant()}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="report of the first policy (evaluate.py --report)")
    parser.add_argument("b", help="report of the second policy, on the same seeds")
    parser.add_argument("--labels", nargs=2, default=("a", "b"))
    parser.add_argument("--output", default=None, help="JSON file for the comparison")
    args = parser.parse_args(argv)
    out = compare(args.a, args.b, tuple(args.labels))
    if args.output:
        from rift_env.io import atomic_write_json

        atomic_write_json(args.output, {"command": " ".join(["examples/compare_reports.py", *(argv or sys.argv[1:])]),
                                        **out}, indent=1)
    return out


if __name__ == "__main__":
    main()
