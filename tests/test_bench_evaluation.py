"""Smoke test of benchmarks/bench_evaluation.py: one Merge episode per row (no timing checked)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_evaluation_benchmark_prints_its_rows(capsys):
    spec = importlib.util.spec_from_file_location("rift_bench_evaluation", ROOT / "benchmarks" / "bench_evaluation.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bench
    spec.loader.exec_module(bench)
    bench.main(["--episodes", "1", "--scenarios", "merge", "--workers", "1", "--threads", "1", "--resamples", "0",
                "--concurrency", "2", "--traffic-backend", "python"])
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| scenarios at once |")
    assert [r.split("|")[1].strip() for r in rows[1:]] == ["per scenario (previous)", "2 at once"]
    assert rows[1].split("|")[5].strip() == "1.00"  # the baseline against itself
