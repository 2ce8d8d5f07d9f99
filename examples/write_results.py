"""Write docs/results.md from the recorded runs of the method comparison (no run is repeated).

Usage::

    python examples/write_results.py                                   # docs/data/protocol -> docs/results.md
    python examples/write_results.py --record-dir outputs/compare/record --output outputs/results.md

The record folder holds the pre-trained planner's evaluation and one small result file per finished
fine-tuning run (written by ``examples/compare_methods.py --record-dir``); the report
(:mod:`rift_agents.evaluation.comparison_report`) has the method tables with 95 % intervals, each method's
difference to the pre-trained planner on the same scenarios, the clip fractions per round, and a verdict
on each claim of the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from rift_agents.evaluation import DEFAULT_BOOTSTRAP, BootstrapConfig
from rift_agents.evaluation.comparison_report import write_results


@dataclass(frozen=True)
class Args:
    record_dir: str = "docs/data/protocol"
    """the recorded runs"""
    av_record_dir: str = "docs/data/av_testing"
    """the recorded AV evaluations of Table 2 (``examples/evaluate_av.py --record-dir``; none yet is fine)"""
    output: str = "docs/results.md"
    """the report"""
    resamples: int = DEFAULT_BOOTSTRAP.resamples
    """bootstrap resamples over scenarios"""


def main(args: Args) -> str:
    bootstrap = BootstrapConfig(resamples=args.resamples)
    results = write_results(args.record_dir, args.output, bootstrap, args.av_record_dir)
    for result in results:
        print(f"{result.verdict:>15}: {result.claim.statement}")
    print(f"wrote {args.output}")
    return Path(args.output).read_text()


if __name__ == "__main__":
    main(tyro.cli(Args))
