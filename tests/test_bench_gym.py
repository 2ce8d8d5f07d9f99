"""Smoke test of benchmarks/bench_gym.py: it runs at HEAD, with this tree as its own baseline (a few
steps; no timing checked)."""

from __future__ import annotations

import pytest
from example_loader import ROOT, load_example


@pytest.mark.slow  # slow: a benchmark run (its command line: tests/test_benchmark_clis.py)
def test_the_gym_benchmark_prints_every_column(capsys):
    bench = load_example("bench_gym", folder="benchmarks")
    args = bench.parse_args(["--steps", "3", "--resets", "1", "--repeats", "1", "--baseline-tree", str(ROOT)])
    assert bench.main(args) == 0
    out = capsys.readouterr().out
    names = [line.split("|")[1].strip() for line in out.splitlines() if line.startswith("| ")]
    for name in ("highway-env", "RIFT python", "RIFT compiled", "baseline python", "baseline compiled"):
        assert name in names
    rows = {line.split("|")[1].strip(): line for line in out.splitlines() if line.startswith("| highway-env")}
    assert "| 1.00 |" in rows["highway-env"]  # highway-env against itself
