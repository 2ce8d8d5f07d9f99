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
