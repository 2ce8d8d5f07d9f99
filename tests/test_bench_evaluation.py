"""Smoke test of benchmarks/bench_evaluation.py: one Merge episode per row (no timing checked)."""

from __future__ import annotations

import pytest
from example_loader import load_example


@pytest.mark.slow  # slow: a benchmark run (its command line: tests/test_benchmark_clis.py)
def test_the_evaluation_benchmark_prints_its_rows(capsys):
    bench = load_example("bench_evaluation", folder="benchmarks")
    bench.main(bench.parse_args(["--episodes", "1", "--scenarios", "merge", "--workers", "1", "--threads", "1",
                                 "--resamples", "0", "--concurrency", "2", "--traffic-backend", "python"]))
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| scenarios at once |")
    assert [r.split("|")[1].strip() for r in rows[1:]] == ["per scenario (previous)", "2 at once"]
    assert rows[1].split("|")[5].strip() == "1.00"  # the baseline against itself


@pytest.mark.slow  # slow: two benchmark rows in subprocesses
def test_the_evaluation_benchmark_compares_against_a_baseline_tree(capsys):
    """With this tree as its own baseline (horizon 5, forward simulation on): both rows drive the same
    episodes to the same metrics and CBV steps."""
    from example_loader import ROOT

    bench = load_example("bench_evaluation", folder="benchmarks")
    argv = ["--episodes", "1", "--scenarios", "merge", "--workers", "1", "--threads", "1", "--resamples", "0",
            "--concurrency", "2", "--traffic-backend", "python", "--horizon", "5", "--baseline-tree", str(ROOT)]
    bench.main(bench.parse_args(argv), argv)
    rows = [line.split("|") for line in capsys.readouterr().out.splitlines() if line.startswith("| 2 |")]
    assert [r[2].strip() for r in rows] == ["baseline", "this"]
    assert rows[0][4] == rows[1][4] and rows[0][7:] == rows[1][7:]  # CBV steps and every metric cell
