"""Paired comparison of two CBV policies evaluated on the same seeds.

Reads two reports written by ``examples/evaluate.py --report PATH`` (the per-episode records of every
episode), and prints, for each metric, both policies' means with their 95 % bootstrap intervals and the
paired difference ``a - b`` (:func:`rift_agents.evaluation.paired.paired_difference`: each resample draws the
same episodes for both, stratified by scenario), marked ``*`` where its interval excludes 0; then the
same per scenario. ``--output`` writes everything as JSON (small: no records); ``--common`` compares
on the episodes that both reports hold.

    python examples/evaluate.py --scenario mixed --episodes 40 --policy rift_agents.agent:ScenariosAgent \\
        --workers 1 --threads 1 --quiet --report outputs/a.json
    python examples/evaluate.py --scenario mixed --episodes 40 --policy rift_agents.agent:IntersectionAgent \\
        --workers 1 --threads 1 --quiet --report outputs/b.json
    python examples/compare_reports.py outputs/a.json outputs/b.json --labels five-scenario intersection \\
        --output docs/data/planner_scenarios_200.json
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

KEYS = ("ORR", "CPK", "HA", "A-Lim", "2D-TTC", "ACT", "S-WD", "S-SW", "A-SW", "RP", "UCR", "Collisions", "BR", "DS")
"""The metrics compared, where both reports have them."""


@dataclass(frozen=True)
class Args:
    """Paired comparison of two CBV policies evaluated on the same seeds."""

    a: tyro.conf.Positional[str]
    """report of the first policy (evaluate.py --report)"""
    b: tyro.conf.Positional[str]
    """report of the second policy, on the same seeds"""
    labels: tuple[str, str] = ("a", "b")
    """the two policies' names in the tables and the JSON"""
    output: str | None = None
    """JSON file for the comparison"""
    common: bool = False
    """compare on the episodes both reports hold (e.g. the first 40 seeds of a 50-seed run)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv, config=(tyro.conf.PositionalMetavarFromFieldName,))


def command_line(args: Args) -> str:
    """The command that reproduces ``args``: the script, both reports and every flag."""
    words = ["examples/compare_reports.py", args.a, args.b, "--labels", *args.labels]
    if args.output:
        words += ["--output", args.output]
    if args.common:
        words.append("--common")
    return " ".join(words)


def compare(path_a: str | Path, path_b: str | Path, labels: tuple[str, str] = ("a", "b"),
            keys: tuple[str, ...] = KEYS, common: bool = False) -> dict[str, Any]:
    """The comparison of the module docstring as plain values (and printed as markdown tables);
    ``common``: on the episodes both reports hold (:meth:`EvaluationReport.restricted_to`)."""
    from rift_agents.evaluation import EvaluationReport, comparison_table, paired_difference, verdict_sentence

    a, b = EvaluationReport.load(path_a), EvaluationReport.load(path_b)
    if common:
        shared = set(a.episodes) & set(b.episodes)
        if not shared:
            raise SystemExit(f"{path_a} and {path_b} share no episode")
        a, b = a.restricted_to(shared), b.restricted_to(shared)
    keys = tuple(k for k in keys if k in a.metrics and k in b.metrics)
    diff = paired_difference(a, b, keys)
    la, lb = labels
    print(f"{len(diff.episodes)} paired episodes over {sorted({e.scenario for e in diff.episodes})}\n")
    print("\n".join(comparison_table(a, b, diff, labels, keys)))
    print("\n" + verdict_sentence(diff, la))
    for scenario in sorted(diff.per_scenario):
        print(f"\n{scenario}:\n")
        print("\n".join(comparison_table(a, b, diff, labels, keys, scenario)))
    return {"labels": list(labels), "reports": [str(path_a), str(path_b)], "episodes": len(diff.episodes),
            "scenarios": sorted({e.scenario for e in diff.episodes}),
            "metrics": {k: {la: a.metrics[k].to_dict(), lb: b.metrics[k].to_dict(),
                            "difference": diff.metrics[k].to_dict()} for k in keys},
            "per_scenario": {s: {k: {la: a.per_scenario[s][k].to_dict(), lb: b.per_scenario[s][k].to_dict(),
                                     "difference": diff.per_scenario[s][k].to_dict()} for k in keys}
                             for s in sorted(diff.per_scenario)},
            "significant": diff.significant(), "verdicts": diff.verdicts()}


def main(args: Args) -> dict[str, Any]:
    out = compare(args.a, args.b, tuple(args.labels), common=args.common)
    if args.output:
        from rift_env.io import atomic_write_json

        atomic_write_json(args.output, {"command": command_line(args), **out}, indent=1)
    return out


if __name__ == "__main__":
    main(parse_args())
